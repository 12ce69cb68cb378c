"""SwapT (RMBench Swap T).

A red T (left) and a blue T (right) lie at random positions and yaws. Park the red T on the
white parking pad, move the blue T into the red T's original pose, then the red T into the blue
T's original pose (2.5 cm, 15 degrees). The original poses are not marked, so once a T has been
lifted its pose is only in the past. RMBench draws the yaw from a continuous range; here each
T's yaw is one of four values 40 degrees apart (`YAWS`) plus at most 5 degrees of jitter, so a
yaw guessed from the four is right 1/4 of the time. The hidden variable indexes the pair: red
yaw = YAWS[hidden // 4], blue yaw = YAWS[hidden % 4] (each plus its jitter).
"""

from __future__ import annotations

import math

import numpy as np

from taskanchor_sim import props
from taskanchor_sim.env import TaskEnv
from taskanchor_sim.layout import RANGE, Spot
from taskanchor_sim.poses import yaw_distance
from taskanchor_sim.scene import Body
from taskanchor_sim.tasks.spec import TaskSpec

YAWS = tuple(math.radians(d) for d in (-60.0, -20.0, 20.0, 60.0))

SPEC = TaskSpec(
    name="SwapT",
    horizon=500,
    stage_names=(
        "red T parked",
        "blue T in red's pose",
        "red T picked from parking",
        "red T in blue's pose",
    ),
    instruction=(
        "park the red T on the white pad, put the blue T where the red T was, "
        "then put the red T where the blue T was"
    ),
    num_hidden=len(YAWS) ** 2,
    hidden_doc="4 * (index of the red T's yaw) + (index of the blue T's yaw) in YAWS",
)

FIRST, SECOND = "t_red", "t_blue"
ZONES = {FIRST: (-0.18, 0.15), SECOND: (0.18, 0.15)}  # centres of the ranges
YAW_JITTER = math.radians(5.0)
T_KEEP_OUT = (0.11, 0.11)  # a T reaches 10.6 cm from its origin (a bar corner)
PARKING = (0.0, -0.03)
PARKING_HALF = 0.05
PARKING_KEEP_OUT = (0.08, 0.09)  # a T parked at yaw 0: its bar 7 cm to the sides, 8 cm ahead
POSE_TOLERANCE = 0.025  # metres
YAW_TOLERANCE = math.radians(15.0)
LIFT_HEIGHT = 0.03


class SwapTEnv(TaskEnv):
    task = SPEC
    spots = (
        Spot(FIRST, ZONES[FIRST], RANGE, T_KEEP_OUT, (-YAW_JITTER, YAW_JITTER)),
        Spot(SECOND, ZONES[SECOND], RANGE, T_KEEP_OUT, (-YAW_JITTER, YAW_JITTER)),
        Spot("parking", PARKING, RANGE, PARKING_KEEP_OUT),
    )

    def build_bodies(self) -> tuple[Body, ...]:
        return (
            props.pad("parking", PARKING, PARKING_HALF, props.PAD),
            props.t_block(FIRST, props.RED),
            props.t_block(SECOND, props.BLUE),
        )

    def setup_episode(self, hidden: int) -> None:
        yaws = {FIRST: YAWS[hidden // len(YAWS)], SECOND: YAWS[hidden % len(YAWS)]}
        self.start_poses = {
            body: (self.layout[body][:2].copy(), yaw + float(self.layout[body][2]))
            for body, yaw in yaws.items()
        }
        for body, (xy, yaw) in self.start_poses.items():
            self.place_free(body, xy, yaw)

    def in_pose(self, body: str, xy: np.ndarray, yaw: float) -> bool:
        return (
            self.resting_on(body, xy, POSE_TOLERANCE)
            and yaw_distance(self.body_yaw(body), yaw) < YAW_TOLERANCE
        )

    def stage_done(self, index: int) -> bool:
        parking = self.body_pos("parking")[:2]
        if index == 0:
            return self.resting_on(FIRST, parking, PARKING_HALF)
        if index == 1:
            return self.in_pose(SECOND, *self.start_poses[FIRST])
        if index == 2:
            return self.gripper.held == FIRST and self.lifted(FIRST, LIFT_HEIGHT)
        return self.in_pose(FIRST, *self.start_poses[SECOND])

    def goal_reached(self) -> bool:
        return self.in_pose(SECOND, *self.start_poses[FIRST]) and self.in_pose(
            FIRST, *self.start_poses[SECOND]
        )
