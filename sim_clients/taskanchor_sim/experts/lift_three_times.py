"""Expert for LiftThreeTimes: three lift-and-return cycles from home, then rest at home."""

from __future__ import annotations

from taskanchor_sim.experts import targets as tg
from taskanchor_sim.experts.motions import pick_up
from taskanchor_sim.experts.program import OPEN, ProgramBuilder, ScriptedExpert, Segment
from taskanchor_sim.tasks.lift_three_times import LIFTS

LIFT_Z = 0.17  # TCP height at the top of a lift: the block rises 14.5 cm


class LiftThreeTimesExpert(ScriptedExpert):
    def program(self) -> list[Segment]:
        pad = tg.marker(f"pad{self.env.hidden}")
        b = ProgramBuilder()
        b.decision("before lift 1")
        for lift in range(1, LIFTS + 1):
            pick_up(b, "block", carry_z=LIFT_Z)
            b.carry("block", tg.set_down("block", pad))
            b.release()
            b.move(tg.lift_to(tg.APPROACH_Z), OPEN)
            b.home()
            b.decision(f"after lift {lift}" if lift < LIFTS else "done lifting")
        b.wait(lambda env: False)  # rest at home until the episode ends in success
        return b.segments
