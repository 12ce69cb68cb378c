"""PutBackBlock (RMBench Put Back Block).

The block starts on one of four identical mats (the hidden variable). Move it to the centre
pad, go home, press the button exactly once, go home, pick the block up again and put it back
on the mat it started on. Once the block has left its mat, every mat looks empty; with the
block on the centre pad the scene before and after the press is identical too.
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
    name="PutBackBlock",
    horizon=300,
    stage_names=(
        "lift",
        "at centre",
        "button pressed",
        "re-grasp",
        "over original mat",
        "released",
    ),
    instruction=(
        "move the red block onto the white centre pad, press the button once, "
        "then put the block back on the mat where it started"
    ),
    num_hidden=4,
    hidden_doc="index of the mat the block starts on (0..3)",
)

MATS = ((-0.15, 0.17), (0.15, 0.17), (-0.15, -0.01), (0.15, -0.01))  # centres of the ranges
CENTRE = (0.0, 0.08)
BUTTON = (0.23, 0.08)  # off to the side: going to press and going to the block start apart
MAT_HALF = 0.045
BUTTON_KEEP_OUT = (0.05, 0.05)  # its base is 4.2 cm in radius
ON_TOLERANCE = 0.03  # "on a mat / on the pad" (RMBench uses 3 cm)
LIFT_HEIGHT = 0.03


class PutBackBlockEnv(TaskEnv):
    task = SPEC
    spots = (
        *(Spot(f"mat{i}", xy, RANGE, marker_keep_out(MAT_HALF)) for i, xy in enumerate(MATS)),
        Spot("centre", CENTRE, RANGE, marker_keep_out(MAT_HALF)),
        Spot("button", BUTTON, RANGE, BUTTON_KEEP_OUT),
    )

    def build_bodies(self) -> tuple[Body, ...]:
        mats = tuple(props.pad(f"mat{i}", xy, MAT_HALF, props.MAT) for i, xy in enumerate(MATS))
        return (
            *mats,
            props.pad("centre", CENTRE, MAT_HALF, props.PAD),
            props.button("button", BUTTON),
            props.block("block", props.RED),
        )

    def setup_episode(self, hidden: int) -> None:
        self._presses = RisingEdge(props.PRESS_ON, props.PRESS_OFF)
        self.place_free("block", self.mat_xy(hidden))

    def mat_xy(self, index: int) -> np.ndarray:
        return self.body_pos(f"mat{index}")[:2]

    @property
    def presses(self) -> int:
        return self._presses.count

    def update_progress(self) -> str | None:
        if self._presses.update(self.button_depth("button")):
            if self.stage < 2:
                return "pressed the button before the block was on the centre pad"
            if self.presses > 1:
                return "pressed the button more than once"
        if self.stage == 2 and not self.resting_on("block", self.body_pos("centre")[:2], 0.03):
            return "moved the block off the centre pad before pressing the button"
        if self.stage >= 3:
            for i in range(len(MATS)):
                if i != self.hidden and self.resting_on("block", self.mat_xy(i), ON_TOLERANCE):
                    return "put the block back on the wrong mat"
        return None

    def stage_done(self, index: int) -> bool:
        held = self.gripper.held == "block"
        original = self.mat_xy(self.hidden)
        if index == 0:
            return self.lifted("block", LIFT_HEIGHT)
        if index == 1:
            return self.resting_on("block", self.body_pos("centre")[:2], ON_TOLERANCE)
        if index == 2:
            return self.presses == 1
        if index == 3:
            return held and self.lifted("block", LIFT_HEIGHT)
        if index == 4:
            xy = self.body_pos("block")[:2]
            return held and float(np.linalg.norm(xy - original)) < ON_TOLERANCE
        return self.resting_on("block", original, ON_TOLERANCE)

    def goal_reached(self) -> bool:
        on_mat = self.resting_on("block", self.mat_xy(self.hidden), ON_TOLERANCE)
        return on_mat and self.presses == 1
