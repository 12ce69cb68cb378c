"""SwapBlocks (RMBench Swap Blocks).

Three trays, two identical green blocks, one tray empty (the hidden variable). Swap the blocks
one move at a time through the empty tray, then press the button. Every layout on the way
(one tray empty) is another seed's starting layout, and the end looks exactly like the start,
so which block to move next, and whether to press instead, is known only from the past.

Rules (RMBench's plus a move count): both blocks on one tray fails; a move that does not
continue the swap fails (the three moves are: one block onto the empty tray, the other block
onto the tray the first one left, the first block onto the tray the second one left); pressing
before the third move fails. The expert always moves the left-most block first.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from taskanchor_sim import props
from taskanchor_sim.env import TaskEnv
from taskanchor_sim.events import RisingEdge
from taskanchor_sim.layout import RANGE, Spot, marker_keep_out
from taskanchor_sim.scene import Body
from taskanchor_sim.tasks.spec import TaskSpec

SPEC = TaskSpec(
    name="SwapBlocks",
    horizon=600,
    stage_names=("first move", "second move", "third move", "button pressed"),
    instruction=(
        "swap the two blocks one at a time using the empty tray, never putting both on one "
        "tray, then press the button"
    ),
    num_hidden=3,
    hidden_doc="index of the tray that starts empty (0 = left, 1 = middle, 2 = right)",
)

TRAYS = ((-0.16, 0.12), (0.0, 0.12), (0.16, 0.12))  # centres of the ranges, left to right
BUTTON = (0.21, -0.02)
BUTTON_KEEP_OUT = (0.05, 0.05)  # its base is 4.2 cm in radius
TRAY_HALF = 0.05
ON_TRAY = 0.035  # a block counts as on a tray when its centre is this close to the tray's
BLOCKS = ("block_a", "block_b")  # block_a starts on the left-most occupied tray
MOVES = 3


@dataclass(frozen=True)
class TrayMove:
    block: str
    source: int
    destination: int


class SwapBlocksEnv(TaskEnv):
    task = SPEC
    # The trays' x ranges do not overlap, so tray 0 is always the left-most.
    spots = (
        *(Spot(f"tray{i}", xy, RANGE, marker_keep_out(TRAY_HALF)) for i, xy in enumerate(TRAYS)),
        Spot("button", BUTTON, RANGE, BUTTON_KEEP_OUT),
    )

    def build_bodies(self) -> tuple[Body, ...]:
        trays = tuple(
            props.tray(f"tray{i}", xy, TRAY_HALF, props.PAD) for i, xy in enumerate(TRAYS)
        )
        blocks = tuple(props.block(name, props.GREEN) for name in BLOCKS)
        return (*trays, props.button("button", BUTTON), *blocks)

    def setup_episode(self, hidden: int) -> None:
        occupied = [i for i in range(len(TRAYS)) if i != hidden]
        self.start_trays = dict(zip(BLOCKS, occupied, strict=True))
        for block, tray in self.start_trays.items():
            self.place_free(block, self.tray_xy(tray))
        self._on_tray = dict(self.start_trays)
        self.moves: list[TrayMove] = []
        self._presses = RisingEdge(props.PRESS_ON, props.PRESS_OFF)

    def tray_xy(self, index: int) -> np.ndarray:
        return self.body_pos(f"tray{index}")[:2]

    def tray_under(self, block: str) -> int | None:
        """The tray `block` rests on, if any."""
        for i in range(len(TRAYS)):
            if self.resting_on(block, self.tray_xy(i), ON_TRAY):
                return i
        return None

    def planned_moves(self) -> list[TrayMove]:
        """The expert's swap: left-most block to the empty tray, the other one, the first back."""
        first, second = BLOCKS
        a, b = self.start_trays[first], self.start_trays[second]
        return [
            TrayMove(first, a, self.hidden),
            TrayMove(second, b, a),
            TrayMove(first, self.hidden, b),
        ]

    def _continues_swap(self, move: TrayMove) -> bool:
        if not self.moves:
            return move.destination == self.hidden
        if len(self.moves) == 1:
            first = self.moves[0]
            return move.block != first.block and move.destination == first.source
        if len(self.moves) == 2:
            first, second = self.moves
            return move.block == first.block and move.destination == second.source
        return False

    def update_progress(self) -> str | None:
        if self._shared_tray():
            return "put both blocks on one tray"
        for block in BLOCKS:
            tray = self.tray_under(block)
            if tray is None or tray == self._on_tray[block]:
                continue
            move = TrayMove(block, self._on_tray[block], tray)
            self._on_tray[block] = tray
            if len(self.moves) >= MOVES:
                return "moved a block a fourth time"
            if not self._continues_swap(move):
                return "that move does not continue the swap"
            self.moves.append(move)
        if self._presses.update(self.button_depth("button")) and len(self.moves) < MOVES:
            return "pressed the button before the blocks were swapped"
        return None

    def _shared_tray(self) -> bool:
        for i in range(len(TRAYS)):
            xy = self.tray_xy(i)
            inside = [
                block
                for block in BLOCKS
                if self.gripper.held != block
                and np.abs(self.body_pos(block)[:2] - xy).max() < TRAY_HALF
                and not self.lifted(block, 0.01)
            ]
            if len(inside) == len(BLOCKS):
                return True
        return False

    def stage_done(self, index: int) -> bool:
        if index < MOVES:
            return len(self.moves) > index
        return self._presses.count == 1

    def swapped(self) -> bool:
        first, second = BLOCKS
        return (
            self.tray_under(first) == self.start_trays[second]
            and self.tray_under(second) == self.start_trays[first]
        )

    def goal_reached(self) -> bool:
        return self.swapped() and self._presses.count == 1
