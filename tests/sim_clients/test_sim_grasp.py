"""The grasp window: derived from the fingers and the object, and what the simulator holds.

One case per kind of graspable object. The window is checked against the compiled model's
finger and object geoms; then the fingers close on the object placed just inside and just
outside the window, across the jaw and vertically, and just inside along the jaw (just outside
along the jaw the open finger would land on the object, which no grasp starts from).
"""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest

from taskanchor_sim import gripper
from taskanchor_sim.poses import yaw_quat
from taskanchor_sim.tasks import TASKS

# (kind, task, body)
KINDS = [
    ("block", "PutBackBlock", "block"),
    ("T block", "SwapT", "t_red"),
    ("cylinder", "CuedMatching", "object1"),
    ("tall box", "CuedMatching", "object2"),
    ("barcode box", "Checkout", "box"),
]
MARGIN = 0.002  # metres inside or outside the window
CLOSING_STEPS = 8  # the fingers close in about four


@pytest.fixture(scope="module", params=KINDS, ids=[k[0] for k in KINDS])
def case(request):
    _, task, body = request.param
    env = gym.make(TASKS[task].env_id).unwrapped
    yield env, body
    env.close()


def _box_extent(model: mujoco.MjModel, geom: int) -> np.ndarray:
    """Half-extents of a box or upright cylinder geom in its body's frame (yaw 0 or 90 deg)."""
    size = model.geom_size[geom]
    if model.geom_type[geom] == mujoco.mjtGeom.mjGEOM_CYLINDER:
        return np.array([size[0], size[0], size[1]])
    return size.copy()


def _section_through_origin(model: mujoco.MjModel, body: str) -> np.ndarray:
    """The object's extent (x, y, z) over the geoms its origin lies in: where fingers hold it."""
    lows, highs = [], []
    for geom in np.flatnonzero(model.geom_bodyid == model.body(body).id):
        if model.geom_contype[geom] == 0:
            continue  # a label or a stripe: painted on, not held
        half, centre = _box_extent(model, geom), model.geom_pos[geom]
        if np.all(np.abs(centre) <= half):
            lows.append(centre - half)
            highs.append(centre + half)
    return np.max(highs, axis=0) - np.min(lows, axis=0)


def _finger_geometry(model: mujoco.MjModel) -> dict[str, float]:
    finger = int(np.flatnonzero(model.geom_bodyid == model.body(gripper.FINGER_JOINTS[0]).id)[0])
    palm = int(np.flatnonzero(model.geom_bodyid == model.body(gripper.BODY).id)[0])
    half, centre = model.geom_size[finger], model.geom_pos[finger]
    travel = model.jnt_range[model.joint(gripper.FINGER_JOINTS[0]).id][1]
    return {
        "inner_face": abs(centre[0]) - half[0],
        "closed_face": abs(centre[0]) - half[0] - travel,
        "half_depth": half[1],
        "tip": centre[2] - half[2],
        "palm": model.geom_pos[palm][2] - model.geom_size[palm][2],
    }


def test_the_window_is_the_finger_geometry_around_the_object(case):
    env, body = case
    fingers = _finger_geometry(env.model)
    width, depth, height = _section_through_origin(env.model, body)
    window = env.model_grasp(body).window()
    between_open_fingers = fingers["inner_face"] - width / 2
    within_both_strokes = width / 2 - fingers["closed_face"]
    assert window.jaw == pytest.approx(min(between_open_fingers, within_both_strokes))
    assert window.across == pytest.approx(
        min(fingers["half_depth"], depth / 2 - fingers["half_depth"])
    )
    assert window.low == pytest.approx(fingers["tip"])
    assert window.high == pytest.approx(fingers["palm"] - height / 2)
    assert window.contains(np.zeros(3))  # the experts grasp at the object's origin


def _grasped(env, body: str, offset: np.ndarray) -> bool:
    """Close the fingers with the object's origin at `offset` from the TCP (gripper frame)."""
    env.reset(seed=0)
    xy = env.body_pos(body)[:2]  # where it rests clear of the others, now turned to yaw 0
    joint = env.model.joint(body)
    adr, dof = joint.qposadr[0], joint.dofadr[0]
    env.data.qpos[adr : adr + 3] = (*xy, env.rest_height(body))
    env.data.qpos[adr + 3 : adr + 7] = yaw_quat(0.0)
    env.data.qvel[dof : dof + 6] = 0.0
    tcp = np.array([xy[0] - offset[0], xy[1] - offset[1], env.rest_height(body) - offset[2], 0.0])
    env.gripper.reset(tcp)
    mujoco.mj_forward(env.model, env.data)
    for _ in range(CLOSING_STEPS):
        env.step(np.append(tcp, 1.0))
        if env.gripper.held == body:
            return True
    return False


def test_closing_fingers_hold_the_object_inside_the_window_only(case):
    env, body = case
    window = env.model_grasp(body).window()
    assert _grasped(env, body, np.zeros(3))
    assert _grasped(env, body, np.array([window.jaw - MARGIN, 0.0, 0.0]))
    assert _grasped(env, body, np.array([0.0, window.across - MARGIN, 0.0]))
    assert not _grasped(env, body, np.array([0.0, window.across + MARGIN, 0.0]))
    assert _grasped(env, body, np.array([0.0, 0.0, window.low + MARGIN]))
    assert not _grasped(env, body, np.array([0.0, 0.0, window.low - MARGIN]))


def test_the_window_bounds_every_axis():
    window = gripper.GraspWindow(jaw=0.02, across=0.012, low=-0.021, high=0.008)
    assert window.contains(np.array([0.02, -0.012, 0.008]))
    for outside in ([0.021, 0, 0], [0, 0.013, 0], [0, 0, -0.022], [0, 0, 0.009]):
        assert not window.contains(np.array(outside, dtype=float))
