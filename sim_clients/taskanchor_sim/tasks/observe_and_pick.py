"""ObserveAndPick (RMBench Observe & Pick).

A screen at the back of the table shows the colour of the target for the first `CUE_STEPS`
control steps, then turns grey; the gripper must hold still for the first `HOLD_STEPS` (moving
more than 3 cm fails). Pick up the candidate of that colour among four (red, green, blue,
yellow, always in that order). After the cue the scene is the same whatever the target was.

The hold outlasts the cue so that no policy can plan, from a frame that shows the cue, an
open-loop chunk that moves towards the target once the hold ends: every replanning frame that
shows the cue is at least one executed chunk (10 steps at 20/10/10, 30 at 30/30/30) before the
end of the hold.
"""

from __future__ import annotations

import numpy as np

from taskanchor_sim import gripper, props
from taskanchor_sim.env import TaskEnv
from taskanchor_sim.layout import OBJECT_KEEP_OUT, QUARTER_TURN, RANGE, Spot
from taskanchor_sim.scene import Body
from taskanchor_sim.tasks.spec import TaskSpec

SPEC = TaskSpec(
    name="ObserveAndPick",
    horizon=150,
    stage_names=("wait", "grasp correct", "lift"),
    instruction=(
        "hold still while the screen shows a colour, then pick up the block of that colour"
    ),
    num_hidden=4,
    hidden_doc="index of the target candidate (0 red, 1 green, 2 blue, 3 yellow)",
)

COLOURS = (props.RED, props.GREEN, props.BLUE, props.YELLOW)
# Centres of the ranges; the x ranges do not overlap, so the order never changes.
CANDIDATES = ((-0.18, 0.07), (-0.06, 0.07), (0.06, 0.07), (0.18, 0.07))
SCREEN = (0.0, 0.23)  # the centre of its range, behind the candidates' ranges
SCREEN_HALF_WIDTH, SCREEN_HALF_HEIGHT = 0.12, 0.07
CUE_STEPS = 25  # observations 0..24 show the cue: at least two replanning frames at 10 steps
HOLD_STEPS = 30  # the gripper must hold still until observation 30
HOLD_STILL = 0.03  # metres of drift allowed in the hold (RMBench: 3 cm; the expert: 8e-9 m still,
# 4 cm on its first step; docs/benchmark-rules.md)
LIFT_HEIGHT = 0.10


class ObserveAndPickEnv(TaskEnv):
    task = SPEC
    spots = (
        *(
            Spot(f"candidate{i}", xy, RANGE, OBJECT_KEEP_OUT, QUARTER_TURN)
            for i, xy in enumerate(CANDIDATES)
        ),
        Spot("screen_stand", SCREEN, RANGE, (SCREEN_HALF_WIDTH + 0.01, 0.015)),
    )

    def build_bodies(self) -> tuple[Body, ...]:
        blocks = tuple(props.block(f"candidate{i}", rgba) for i, rgba in enumerate(COLOURS))
        screen = props.screen(
            "screen", SCREEN, SCREEN_HALF_WIDTH, SCREEN_HALF_HEIGHT, props.NEUTRAL
        )
        return (screen, *blocks)

    def setup_episode(self, hidden: int) -> None:
        for i in range(len(CANDIDATES)):
            self.place_drawn(f"candidate{i}")
        self.set_rgba("screen", COLOURS[hidden])

    @property
    def target(self) -> str:
        return f"candidate{self.hidden}"

    @property
    def cue_over(self) -> bool:
        """The hold is over: the gripper may move."""
        return self.t >= HOLD_STEPS

    def before_physics(self) -> None:
        # The observation after this step is number t + 1.
        if self.t + 1 == CUE_STEPS:
            self.set_rgba("screen", props.NEUTRAL)

    def update_progress(self) -> str | None:
        drift = float(np.linalg.norm(self.gripper.pose[:3] - gripper.HOME[:3]))
        if self.t <= HOLD_STEPS and drift > HOLD_STILL:
            return "moved while the cue was shown"
        held = self.gripper.held
        if held is not None and held != self.target:
            return "picked the wrong object"
        return None

    def stage_done(self, index: int) -> bool:
        if index == 0:
            return self.cue_over
        if index == 1:
            return self.gripper.held == self.target
        return self.gripper.held == self.target and self.lifted(self.target, LIFT_HEIGHT)

    def goal_reached(self) -> bool:
        return self.gripper.held == self.target and self.lifted(self.target, LIFT_HEIGHT)
