"""Expert for ObserveAndPick: hold still at home through the cue, then pick the target."""

from __future__ import annotations

from taskanchor_sim.experts.motions import pick_up
from taskanchor_sim.experts.program import ProgramBuilder, ScriptedExpert, Segment
from taskanchor_sim.tasks.observe_and_pick import ObserveAndPickEnv

LIFT_Z = 0.17


class ObserveAndPickExpert(ScriptedExpert):
    env: ObserveAndPickEnv

    def program(self) -> list[Segment]:
        b = ProgramBuilder()
        b.wait(lambda env: env.cue_over)
        b.decision("cue hidden")
        pick_up(b, self.env.target, carry_z=LIFT_Z)
        return b.segments
