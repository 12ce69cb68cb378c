"""Expert for SwapT: park red, home with blue, blue to red's pose, home with red, red to blue's."""

from __future__ import annotations

from taskanchor_sim.experts import targets as tg
from taskanchor_sim.experts.motions import pick_up, put_down
from taskanchor_sim.experts.program import CLOSED, ProgramBuilder, ScriptedExpert, Segment
from taskanchor_sim.tasks.swap_t import FIRST, SECOND, SwapTEnv


class SwapTExpert(ScriptedExpert):
    env: SwapTEnv

    def program(self) -> list[Segment]:
        first_xy, first_yaw = self.env.start_poses[FIRST]
        second_xy, second_yaw = self.env.start_poses[SECOND]
        b = ProgramBuilder()
        pick_up(b, FIRST)
        put_down(b, FIRST, tg.marker("parking"))
        b.home()
        pick_up(b, SECOND)
        b.home(CLOSED, carrying=SECOND).decision("holding blue T")
        put_down(b, SECOND, tg.point(first_xy), first_yaw)
        b.home()
        pick_up(b, FIRST)
        b.home(CLOSED, carrying=FIRST).decision("holding red T")
        put_down(b, FIRST, tg.point(second_xy), second_yaw)
        b.home()
        return b.segments
