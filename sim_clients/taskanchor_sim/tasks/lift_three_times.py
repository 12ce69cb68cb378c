"""LiftThreeTimes (real robot: lift the red block exactly three times).

Lift the red block off its pad and put it back, three times, then stop and rest at home. The
block goes back exactly where it was and the gripper returns home after each lift, so the
scene between lifts is identical; only a memory of the lifts done tells lift again from stop.
A fourth lift fails, and so does resting (2 s in place) before the third lift is done.
"""

from __future__ import annotations

import numpy as np

from taskanchor_sim import props
from taskanchor_sim.env import TaskEnv
from taskanchor_sim.events import Dwell, RisingEdge
from taskanchor_sim.layout import Spot, marker_keep_out
from taskanchor_sim.scene import Body
from taskanchor_sim.tasks.spec import TaskSpec

SPEC = TaskSpec(
    name="LiftThreeTimes",
    horizon=400,
    stage_names=("lift 1", "lift 2", "lift 3", "done"),
    instruction=(
        "lift the red block and put it back on its pad exactly three times, then stop and rest"
    ),
    num_hidden=3,
    hidden_doc=(
        "slot of the pad (0..2, visible throughout); what must be remembered is the lift count"
    ),
)

PADS = ((-0.14, 0.09), (0.0, 0.09), (0.14, 0.09))  # centres of the ranges
PAD_RANGE = (0.05, 0.08)  # the table is free in front of and behind the row
PAD_HALF = 0.045
LIFTS = 3
LIFT_ON, LIFT_OFF = 0.08, 0.04  # block height above rest that counts as a lift / as lowered
REST_STEPS = 20  # consecutive control steps in place that count as stopping
REST_MIN_Z = 0.09  # the gripper must be up and away from the block to count as resting
# metres the gripper may stray from where a rest began: far above the expert's drift at rest,
# far below its motion (docs/benchmark-rules.md)
REST_RADIUS = 0.01
ON_TOLERANCE = 0.03


class LiftThreeTimesEnv(TaskEnv):
    task = SPEC
    spots = tuple(
        Spot(f"pad{i}", xy, PAD_RANGE, marker_keep_out(PAD_HALF)) for i, xy in enumerate(PADS)
    )

    def build_bodies(self) -> tuple[Body, ...]:
        pads = tuple(
            props.pad(f"pad{i}", xy, PAD_HALF, props.PAD if i == 0 else props.MAT)
            for i, xy in enumerate(PADS)
        )
        return (*pads, props.block("block", props.RED))

    def setup_episode(self, hidden: int) -> None:
        # The pad under the block is white, the others dark: recolour so pad{hidden} is white.
        for i in range(len(PADS)):
            self.set_rgba(f"pad{i}", props.PAD if i == hidden else props.MAT)
        self.place_free("block", self.pad_xy())
        self._lifts = RisingEdge(LIFT_ON, LIFT_OFF)
        self._rest = Dwell(REST_RADIUS, last=self.gripper.pose[:3])

    def pad_xy(self) -> np.ndarray:
        return self.body_pos(f"pad{self.hidden}")[:2]

    @property
    def lifts(self) -> int:
        return self._lifts.count

    @property
    def resting_steps(self) -> int:
        return self._rest.length

    def update_progress(self) -> str | None:
        pose = self.gripper.pose
        free = self.gripper.held is None and self.gripper.opening > 0.07 and pose[2] >= REST_MIN_Z
        self._rest.update(pose[:3], free)
        self._lifts.update(self.body_pos("block")[2] - self.rest_height("block"))
        if self.lifts > LIFTS:
            return "lifted the block a fourth time"
        if self.resting_steps >= REST_STEPS and self.lifts < LIFTS:
            return f"stopped after {self.lifts} lift(s)"
        return None

    def stage_done(self, index: int) -> bool:
        back = self.resting_on("block", self.pad_xy(), ON_TOLERANCE)
        if index < LIFTS:
            return self.lifts >= index + 1 and back
        return self.lifts == LIFTS and back and self.resting_steps >= REST_STEPS

    def goal_reached(self) -> bool:
        return self.stage_done(LIFTS)
