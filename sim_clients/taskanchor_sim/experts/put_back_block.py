"""Expert for PutBackBlock: centre, home, press, home, re-grasp, home, back to the mat."""

from __future__ import annotations

from taskanchor_sim.experts import targets as tg
from taskanchor_sim.experts.motions import pick_up, press_button, put_down
from taskanchor_sim.experts.program import CLOSED, ProgramBuilder, ScriptedExpert, Segment


class PutBackBlockExpert(ScriptedExpert):
    def program(self) -> list[Segment]:
        b = ProgramBuilder()
        pick_up(b, "block")
        put_down(b, "block", tg.marker("centre"))
        b.home().decision("before press")
        press_button(b, "button")
        b.home().decision("after press")
        pick_up(b, "block")
        b.home(CLOSED, carrying="block").decision("carrying back")
        put_down(b, "block", tg.marker(f"mat{self.env.hidden}"))
        b.home()
        return b.segments
