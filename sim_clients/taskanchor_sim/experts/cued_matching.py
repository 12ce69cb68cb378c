"""Expert for CuedMatching: hold still through the cue, then the matching object to the tray."""

from __future__ import annotations

from taskanchor_sim.experts import targets as tg
from taskanchor_sim.experts.motions import pick_up, put_down
from taskanchor_sim.experts.program import ProgramBuilder, ScriptedExpert, Segment
from taskanchor_sim.tasks.cued_matching import CuedMatchingEnv


class CuedMatchingExpert(ScriptedExpert):
    env: CuedMatchingEnv

    def program(self) -> list[Segment]:
        b = ProgramBuilder()
        b.wait(lambda env: env.cue_over)
        b.decision("cue over")
        pick_up(b, self.env.target)
        put_down(b, self.env.target, tg.marker("tray"))
        b.home()
        return b.segments
