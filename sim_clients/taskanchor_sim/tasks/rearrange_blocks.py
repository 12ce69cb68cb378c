"""RearrangeBlocks (RMBench Rearrange).

Two mats with a white middle pad between them; one blue block starts on the middle pad, an
identical one on one of the mats (the hidden variable). Move the middle block onto the empty
mat, press the button once, then move the block that started on a mat onto the middle pad.
After the first move both mats hold identical blocks, so which one to move last, and whether
the button has been pressed yet, is known only from the past.
"""

from __future__ import annotations

import numpy as np

from taskanchor_sim import props
from taskanchor_sim.env import TaskEnv
from taskanchor_sim.events import RisingEdge
from taskanchor_sim.layout import RANGE, Spot, marker_keep_out
from taskanchor_sim.scene import Body
from taskanchor_sim.tasks.spec import TaskSpec

SPEC = TaskSpec(
    name="RearrangeBlocks",
    horizon=450,
    stage_names=(
        "grasp middle block",
        "middle block on empty mat",
        "button pressed",
        "grasp original block",
        "original block in the middle",
    ),
    instruction=(
        "move the block in the middle onto the empty mat, press the button once, "
        "then move the block that started on a mat into the middle"
    ),
    num_hidden=2,
    hidden_doc="which mat the second block starts on (0 = left, 1 = right)",
)

MATS = ((-0.16, 0.10), (0.16, 0.10))  # centres of the ranges
MIDDLE = (0.0, 0.10)
BUTTON = (0.0, 0.245)  # straight ahead: pressing and fetching a block start off differently
MAT_HALF = 0.045
BUTTON_KEEP_OUT = (0.05, 0.05)  # its base is 4.2 cm in radius
ON_TOLERANCE = 0.03
LIFT_HEIGHT = 0.03

MIDDLE_BLOCK = "block_middle"  # starts on the middle pad, goes to the empty mat
MAT_BLOCK = "block_mat"  # starts on mat `hidden`, goes to the middle after the press


class RearrangeBlocksEnv(TaskEnv):
    task = SPEC
    spots = (
        *(Spot(f"mat{i}", xy, RANGE, marker_keep_out(MAT_HALF)) for i, xy in enumerate(MATS)),
        Spot("middle", MIDDLE, RANGE, marker_keep_out(MAT_HALF)),
        Spot("button", BUTTON, RANGE, BUTTON_KEEP_OUT),
    )

    def build_bodies(self) -> tuple[Body, ...]:
        return (
            props.pad("mat0", MATS[0], MAT_HALF, props.MAT),
            props.pad("mat1", MATS[1], MAT_HALF, props.MAT),
            props.pad("middle", MIDDLE, MAT_HALF, props.PAD),
            props.button("button", BUTTON),
            props.block(MIDDLE_BLOCK, props.BLUE),
            props.block(MAT_BLOCK, props.BLUE),
        )

    def setup_episode(self, hidden: int) -> None:
        self._presses = RisingEdge(props.PRESS_ON, props.PRESS_OFF)
        self.place_free(MIDDLE_BLOCK, self.xy("middle"))
        self.place_free(MAT_BLOCK, self.xy(f"mat{hidden}"))

    def xy(self, marker: str) -> np.ndarray:
        return self.body_pos(marker)[:2]

    @property
    def empty_mat(self) -> str:
        return f"mat{1 - self.hidden}"

    @property
    def presses(self) -> int:
        return self._presses.count

    def update_progress(self) -> str | None:
        if self._presses.update(self.button_depth("button")):
            if self.stage < 2:
                return "pressed the button before the middle block was on the empty mat"
            if self.presses > 1:
                return "pressed the button more than once"
        if self.stage <= 1 and self.lifted(MAT_BLOCK, LIFT_HEIGHT):
            return "moved the block on the mat before the middle block"
        if self.stage == 2 and (self.lifted(MIDDLE_BLOCK, 0.01) or self.lifted(MAT_BLOCK, 0.01)):
            return "moved a block before pressing the button"
        if self.stage >= 3 and self.lifted(MIDDLE_BLOCK, LIFT_HEIGHT):
            return "moved the wrong block after the press"
        return None

    def stage_done(self, index: int) -> bool:
        if index == 0:
            return self.gripper.held == MIDDLE_BLOCK and self.lifted(MIDDLE_BLOCK, LIFT_HEIGHT)
        if index == 1:
            return self.resting_on(MIDDLE_BLOCK, self.xy(self.empty_mat), ON_TOLERANCE)
        if index == 2:
            return self.presses == 1
        if index == 3:
            return self.gripper.held == MAT_BLOCK and self.lifted(MAT_BLOCK, LIFT_HEIGHT)
        return self.resting_on(MAT_BLOCK, self.xy("middle"), ON_TOLERANCE)

    def goal_reached(self) -> bool:
        return (
            self.presses == 1
            and self.resting_on(MIDDLE_BLOCK, self.xy(self.empty_mat), ON_TOLERANCE)
            and self.resting_on(MAT_BLOCK, self.xy("middle"), ON_TOLERANCE)
        )
