"""What a policy without memory can know: the simulator, read through what the cameras show now.

`PresentView` is the only way the present-only expert touches the environment. It exposes the
quantities the main and wrist images and the gripper state show at this control step: where
every object, pad and button cap is, which way it is turned, what the gripper holds (the object
between its closed fingers, moving with it), and the colours of the screens and lamps right now.
Fixtures (pads, trays, the scanner, the bin) are visible where they are; where a moved object
started is not.

It exposes nothing about the past, on purpose: not the hidden variable, the step counter, stage
progress, nor any event counter (presses, lifts, moves, scans, the scanner's dwell or flash
countdown), nor the task's record of where things started.
"""

from __future__ import annotations

import numpy as np

from taskanchor_sim.env import TaskEnv


class PresentView:
    """A read-only window onto the visible state of one environment."""

    def __init__(self, env: TaskEnv) -> None:
        self._env = env

    @property
    def pose(self) -> np.ndarray:
        """Gripper `[x, y, z, yaw]` (the state vector's first four entries)."""
        return self._env.gripper.pose

    @property
    def opening(self) -> float:
        """Finger gap, metres (the state vector's last entry)."""
        return self._env.gripper.opening

    @property
    def held(self) -> str | None:
        """The object between the closed fingers, which moves with the gripper."""
        return self._env.gripper.held

    @property
    def held_yaw(self) -> float:
        """Yaw of the held object relative to the gripper."""
        return self._env.gripper.held_yaw

    def position(self, body: str) -> np.ndarray:
        return self._env.body_pos(body)

    def xy(self, body: str) -> np.ndarray:
        return self._env.body_pos(body)[:2]

    def yaw(self, body: str) -> float:
        return self._env.body_yaw(body)

    def rest_height(self, body: str) -> float:
        """Height of a free body's origin when it rests on the table (a property of its shape)."""
        return self._env.rest_height(body)

    def symmetry(self, body: str) -> int:
        """How many yaws of `body` look (and grasp) the same."""
        return self._env.model_grasp(body).symmetry

    def resting_on(self, body: str, xy: np.ndarray, tolerance: float) -> bool:
        return self._env.resting_on(body, xy, tolerance)

    def button_depth(self, button: str) -> float:
        return self._env.button_depth(button)

    def colour(self, geom: str) -> tuple[float, ...]:
        """The RGBA a geom shows right now (screens and lamps change colour during an episode)."""
        return tuple(float(c) for c in self._env.model.geom(geom).rgba)
