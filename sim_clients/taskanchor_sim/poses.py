"""Planar poses: the gripper and every object only ever turn about the vertical axis."""

from __future__ import annotations

import math

import numpy as np


def yaw_quat(yaw: float) -> np.ndarray:
    """Quaternion (w, x, y, z) of a rotation by `yaw` radians about +z."""
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def tilted_yaw_quat(yaw: float, tilt: float) -> np.ndarray:
    """Quaternion of a tilt by `tilt` radians about x, then a turn by `yaw` about z."""
    w1, z1 = math.cos(yaw / 2), math.sin(yaw / 2)
    w2, x2 = math.cos(tilt / 2), math.sin(tilt / 2)
    return np.array([w1 * w2, w1 * x2, z1 * x2, z1 * w2])


def quat_yaw(quat: np.ndarray) -> float:
    """Yaw of a quaternion (w, x, y, z) that is (close to) a rotation about +z."""
    w, x, y, z = quat
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def wrap_angle(angle: float) -> float:
    """`angle` mapped into [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def snap_yaw(yaw: float, symmetry: int) -> float:
    """The yaw among multiples of 2*pi/symmetry that is nearest to `yaw`."""
    step = 2.0 * math.pi / symmetry
    return wrap_angle(round(yaw / step) * step)


def yaw_distance(a: float, b: float, symmetry: int = 1) -> float:
    """Smallest angle between two yaws of a shape that looks the same every 2*pi/symmetry."""
    step = 2.0 * math.pi / symmetry
    d = (a - b) % step
    return min(d, step - d)


def planar_offset(origin_xy: np.ndarray, origin_yaw: float, point_xy: np.ndarray) -> np.ndarray:
    """`point_xy` (world frame) expressed in the frame at `origin_xy` turned by `origin_yaw`."""
    c, s = math.cos(origin_yaw), math.sin(origin_yaw)
    dx, dy = point_xy[0] - origin_xy[0], point_xy[1] - origin_xy[1]
    return np.array([c * dx + s * dy, -s * dx + c * dy])
