"""Expert for SwapBlocks: three tray moves (left-most block first), home after each, press."""

from __future__ import annotations

from taskanchor_sim.experts import targets as tg
from taskanchor_sim.experts.motions import pick_up, press_button, put_down
from taskanchor_sim.experts.program import ProgramBuilder, ScriptedExpert, Segment
from taskanchor_sim.tasks.swap_blocks import SwapBlocksEnv


class SwapBlocksExpert(ScriptedExpert):
    env: SwapBlocksEnv

    def program(self) -> list[Segment]:
        b = ProgramBuilder()
        b.decision("start")
        for number, move in enumerate(self.env.planned_moves(), start=1):
            pick_up(b, move.block)
            put_down(b, move.block, tg.marker(f"tray{move.destination}"))
            b.home().decision(f"after move {number}")
        press_button(b, "button")
        b.home()
        return b.segments
