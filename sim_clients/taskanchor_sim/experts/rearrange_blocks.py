"""Expert for RearrangeBlocks: middle block to the empty mat, press, mat block to the middle."""

from __future__ import annotations

from taskanchor_sim.experts import targets as tg
from taskanchor_sim.experts.motions import pick_up, press_button, put_down
from taskanchor_sim.experts.program import ProgramBuilder, ScriptedExpert, Segment
from taskanchor_sim.tasks.rearrange_blocks import MAT_BLOCK, MIDDLE_BLOCK, RearrangeBlocksEnv


class RearrangeBlocksExpert(ScriptedExpert):
    env: RearrangeBlocksEnv

    def program(self) -> list[Segment]:
        b = ProgramBuilder()
        pick_up(b, MIDDLE_BLOCK)
        put_down(b, MIDDLE_BLOCK, tg.marker(self.env.empty_mat))
        b.home().decision("before press")
        press_button(b, "button")
        b.home().decision("after press")
        pick_up(b, MAT_BLOCK)
        put_down(b, MAT_BLOCK, tg.marker("middle"))
        b.home()
        return b.segments
