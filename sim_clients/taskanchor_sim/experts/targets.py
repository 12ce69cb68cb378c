"""Waypoint functions: where the gripper should be, computed from the simulator's true state."""

from __future__ import annotations

import math

import numpy as np

from taskanchor_sim.env import TaskEnv
from taskanchor_sim.experts.program import PoseFn
from taskanchor_sim.poses import wrap_angle

PointFn = PoseFn  # the same signature, returning a table point [x, y] instead of a pose

APPROACH_Z = 0.10  # TCP height when arriving above an object or a place
CARRY_Z = 0.13  # TCP height while carrying (clears blocks, buttons and bin walls)
PLACE_CLEARANCE = 0.003  # release this far above resting height: a short, repeatable drop
BUTTON_PRESS_Z = 0.047  # TCP height that pushes a button cap 10 mm down with closed fingers


def grasp_yaw(env: TaskEnv, body: str) -> float:
    """The gripper yaw that grasps `body`, among its symmetric grasps the one nearest 0."""
    symmetry = env.model_grasp(body).symmetry
    step = 2 * math.pi / symmetry
    yaw = env.body_yaw(body)
    return wrap_angle(yaw - step * round(yaw / step)) if symmetry > 1 else yaw


def at_object(body: str, z: float | None = None) -> PoseFn:
    """The grasp pose of `body` (at height `z` instead, if given)."""

    def pose(env: TaskEnv) -> np.ndarray:
        pos = env.body_pos(body)
        return np.array([pos[0], pos[1], pos[2] if z is None else z, grasp_yaw(env, body)])

    return pose


def lift_to(z: float) -> PoseFn:
    """Straight up (or down) from wherever the gripper is."""

    def pose(env: TaskEnv) -> np.ndarray:
        current = env.gripper.pose
        return np.array([current[0], current[1], z, current[3]])

    return pose


def over(xy: PointFn, z: float, yaw: float = 0.0) -> PoseFn:
    """Above a table point, gripper at `yaw`."""

    def pose(env: TaskEnv) -> np.ndarray:
        point = xy(env)
        return np.array([point[0], point[1], z, yaw])

    return pose


def marker(name: str) -> PointFn:
    """The world xy of a static body (a mat, pad or tray), after the episode's layout shift."""

    def xy(env: TaskEnv) -> np.ndarray:
        return env.body_pos(name)[:2]

    return xy


def place_yaw(env: TaskEnv, object_yaw: float, exact: bool = False) -> float:
    """The gripper yaw that turns the held object to `object_yaw`.

    Among the yaws the object's symmetry makes equivalent, the one nearest the gripper's
    current yaw; `exact` ignores the symmetry (a cube with a barcode on one face).
    """
    symmetry = 1 if exact else env.model_grasp(env.gripper.held).symmetry
    step = 2 * math.pi / symmetry
    yaw = wrap_angle(object_yaw - env.gripper.held_yaw)
    if symmetry > 1:
        yaw -= step * round((yaw - env.gripper.pose[3]) / step)
    return float(np.clip(yaw, -math.pi, math.pi))


def carry_over(
    xy: PointFn, object_yaw: float = 0.0, z: float = CARRY_Z, exact: bool = False
) -> PoseFn:
    """Above `xy` with the held object turned to `object_yaw`."""

    def pose(env: TaskEnv) -> np.ndarray:
        point = xy(env)
        return np.array([point[0], point[1], z, place_yaw(env, object_yaw, exact)])

    return pose


def set_down(body: str, xy: PointFn, object_yaw: float = 0.0, exact: bool = False) -> PoseFn:
    """Just above resting height at `xy`, object at `object_yaw`, ready to release."""

    def pose(env: TaskEnv) -> np.ndarray:
        point = xy(env)
        z = env.rest_height(body) + PLACE_CLEARANCE
        return np.array([point[0], point[1], z, place_yaw(env, object_yaw, exact)])

    return pose


def point(xy: np.ndarray) -> PointFn:
    """A fixed world point (an unmarked pose the expert remembers, such as a T's start)."""
    fixed = np.array(xy, dtype=float)
    return lambda env: fixed
