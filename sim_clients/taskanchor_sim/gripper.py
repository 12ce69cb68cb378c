"""The mocap-driven parallel gripper, and the weld-assisted grasp.

Frame: the gripper body's origin is the tool centre point (TCP), midway between the fingers and
2.1 cm above the fingertips. The fingers close along the gripper's local x axis.

Motion: an action is an absolute target `[x, y, z, yaw, grip]`. Each control step the target is
clipped to the workspace, then the step is clamped to `MAX_STEP_POS` metres and `MAX_STEP_YAW`
radians, and the mocap body is moved there linearly over the first half of the physics
sub-steps and held for the second half, so that a held object (whose weld lags behind a moving
gripper by millimetres) has caught up by the time the step is observed: where the gripper
stops, the scene no longer depends on the direction it came from. Yaw is an absolute angle in
[-pi, pi] without wrap-around: the gripper turns the direct way between values.

Grasp: simulating friction grasps well enough for thousands of demonstrations is slow and
fragile, so the grasp is weld-assisted. The fingers really close (force-limited position
servos, rate-limited command) and stop on the object; when grip >= 0.5, the object lies where
closing fingers would really hold it (its `GraspWindow`, derived from the finger geometry and
the object's size) and the fingers have closed onto it, a weld equality between gripper and
object is activated with the object held in a canonical pose (origin at the TCP, yaw snapped to
the object's grasp symmetry: a self-centring grasp). While held, the object does not collide
with the fingers, so weld and finger contacts never fight. grip < 0.5 deactivates the weld.
The window is the one grasp rule: experts, baselines and policies all grasp through it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from taskanchor_sim.poses import planar_offset, quat_yaw, snap_yaw, yaw_distance, yaw_quat

BODY = "gripper"
WRIST_CAMERA = "wrist"
FINGER_JOINTS = ("finger_left", "finger_right")

FINGER_OPEN_HALF_GAP = 0.045  # inner face of each finger, metres from the TCP, fully open
FINGER_TRAVEL = 0.035  # closing stroke per finger: the closed gap is 2 cm
FINGER_STEP = 0.02  # how far the finger command may move per control step (visible motion)
FINGER_FORCE = 3.0  # newtons; enough to centre a block, too little to launch it
FINGER_HALF_THICKNESS = 0.006  # along the jaw (the closing axis, local x)
FINGER_HALF_DEPTH = 0.012  # across the jaw (local y): the pad is 2.4 cm deep
FINGER_HALF_HEIGHT = 0.027
FINGERTIP_BELOW_TCP = 0.021
FINGER_TOP_ABOVE_TCP = 2 * FINGER_HALF_HEIGHT - FINGERTIP_BELOW_TCP  # the palm starts here
HOLD_CLEARANCE = 0.001  # held fingers stop this short of the object: no shove on release

MAX_STEP_POS = 0.05  # metres per control step
MAX_STEP_YAW = 0.3  # radians per control step
MOTION_FRACTION = 0.5  # the mocap moves during this fraction of a control step, then settles
ACTION_LOW = np.array([-0.35, -0.30, 0.02, -math.pi, 0.0])
ACTION_HIGH = np.array([0.35, 0.32, 0.40, math.pi, 1.0])
HOME = np.array([0.0, -0.20, 0.18, 0.0])  # the one pose every decision point is taken from
OPEN_GAP = 2 * FINGER_OPEN_HALF_GAP
FINGER_CLOSED_HALF_GAP = FINGER_OPEN_HALF_GAP - FINGER_TRAVEL

GRASP_YAW_TOLERANCE = 0.26  # radians (15 degrees) from a grasp yaw of the object
GRASP_CONTACT_SLACK = 0.006  # fingers count as closed on an object within this of its width


def body_xml() -> str:
    half_thickness, half_depth, half_height = (
        FINGER_HALF_THICKNESS,
        FINGER_HALF_DEPTH,
        FINGER_HALF_HEIGHT,
    )
    finger_x = FINGER_OPEN_HALF_GAP + half_thickness
    finger_z = half_height - FINGERTIP_BELOW_TCP
    fingers = "".join(
        f'<body name="{joint}"><joint name="{joint}" type="slide" axis="{sign} 0 0" '
        f'range="0 {FINGER_TRAVEL}" damping="2" armature="0.001"/>'
        f'<geom type="box" size="{half_thickness} {half_depth} {half_height}" '
        f'pos="{-sign * finger_x} 0 {finger_z}" '
        f'rgba="0.25 0.25 0.28 1" contype="2" conaffinity="0" friction="1.5 0.01 0.001"/></body>'
        for joint, sign in zip(FINGER_JOINTS, (1, -1), strict=True)
    )
    return (
        f'<body name="{BODY}" mocap="true" pos="{HOME[0]} {HOME[1]} {HOME[2]}">'
        '<geom type="box" size="0.058 0.017 0.012" pos="0 0 0.045" rgba="0.15 0.15 0.17 1" '
        'contype="0" conaffinity="0"/>'
        '<geom type="capsule" fromto="0 0 0.06 0 0 0.16" size="0.014" rgba="0.55 0.56 0.60 1" '
        'contype="0" conaffinity="0"/>'
        f'<camera name="{WRIST_CAMERA}" pos="0 -0.045 0.04" xyaxes="1 0 0 0 0.82 0.57" fovy="80"/>'
        f"{fingers}</body>"
    )


def actuator_xml() -> str:
    return "".join(
        f'<position name="{joint}" joint="{joint}" kp="100" ctrlrange="0 {FINGER_TRAVEL}" '
        f'forcerange="-{FINGER_FORCE} {FINGER_FORCE}"/>'
        for joint in FINGER_JOINTS
    )


@dataclass(frozen=True)
class GraspWindow:
    """Where an object's origin may lie, in the gripper's frame, for closing fingers to hold it.

    `jaw` bounds |x| (along the closing axis), `across` bounds |y|, and z lies in
    [`low`, `high`] (negative: below the TCP).
    """

    jaw: float
    across: float
    low: float
    high: float

    def contains(self, offset: np.ndarray) -> bool:
        x, y, z = offset
        return abs(x) <= self.jaw and abs(y) <= self.across and self.low <= z <= self.high


@dataclass(frozen=True)
class Grasp:
    """How the gripper holds a body: the body's origin sits at the TCP.

    `width` is the object's extent along the fingers' closing axis, `depth` across it (where
    the fingers hold it: a T's stem), `height` its vertical extent, all through its origin;
    `symmetry` is how many evenly spaced yaws grasp it equally well (4 for a cube, 1 for a T).
    """

    width: float
    depth: float
    height: float
    symmetry: int

    def window(self) -> GraspWindow:
        """The grasp window, from the finger geometry and this object's size.

        Along the jaw the object must fit between the open fingers, and each closing finger
        must reach its face within its travel (one finger cannot always push an object over
        to the other: a T outweighs the finger force). Across the jaw its origin must lie
        within the pads' depth, and the pads must lie on its faces: off the pads, squeezing
        turns or wedges it out. Vertically the fingertips must reach down to its origin and
        its top must stay below the palm.
        """
        return GraspWindow(
            jaw=min(FINGER_OPEN_HALF_GAP - self.width / 2, self.width / 2 - FINGER_CLOSED_HALF_GAP),
            across=min(FINGER_HALF_DEPTH, self.depth / 2 - FINGER_HALF_DEPTH),
            low=-FINGERTIP_BELOW_TCP,
            high=FINGER_TOP_ABOVE_TCP - self.height / 2,
        )


def weld_name(body: str) -> str:
    return f"grasp:{body}"


class GripperController:
    """Moves the mocap gripper and manages the weld-assisted grasp for one model/data pair."""

    def __init__(
        self, model: mujoco.MjModel, data: mujoco.MjData, graspables: dict[str, Grasp]
    ) -> None:
        self._model, self._data = model, data
        self._mocap = model.body(BODY).mocapid[0]
        self._finger_qpos = [model.joint(j).qposadr[0] for j in FINGER_JOINTS]
        self._finger_ctrl = [model.actuator(j).id for j in FINGER_JOINTS]
        self._graspables = dict(graspables)
        self._body_ids = {b: model.body(b).id for b in graspables}
        self._weld_ids = {b: model.equality(weld_name(b)).id for b in graspables}
        self._geom_ids = {
            b: np.flatnonzero(model.geom_bodyid == model.body(b).id) for b in graspables
        }
        self._pose = HOME.copy()
        self._start = HOME.copy()
        self._target = HOME.copy()
        self._finger_command = 0.0
        self._grip = 0.0
        self.held: str | None = None
        self.held_yaw = 0.0  # yaw of the held object relative to the gripper (snapped)

    def reset(self, pose: np.ndarray = HOME) -> None:
        """Put the gripper at `pose`, open, holding nothing (call before `mj_forward`)."""
        for body in self._graspables:
            self._set_weld(body, active=False)
        self.held = None
        self._pose = np.array(pose, dtype=float)
        self._start, self._target = self._pose.copy(), self._pose.copy()
        self._grip = 0.0
        self._finger_command = 0.0
        self._apply_pose(self._pose)
        for adr in self._finger_qpos:
            self._data.qpos[adr] = 0.0
        self._data.ctrl[self._finger_ctrl] = 0.0

    @property
    def pose(self) -> np.ndarray:
        """Current `[x, y, z, yaw]` of the TCP (the mocap body is exactly where it is told)."""
        return self._pose.copy()

    @property
    def opening(self) -> float:
        """Gap between the fingers' inner faces, metres."""
        closed = sum(self._data.qpos[adr] for adr in self._finger_qpos)
        return OPEN_GAP - float(closed)

    def state(self) -> np.ndarray:
        return np.append(self._pose, self.opening).astype(np.float32)

    def begin_step(self, action: np.ndarray) -> None:
        """Take one control-step action: clip, clamp the step, release or close the fingers."""
        target = np.clip(np.asarray(action, dtype=float), ACTION_LOW, ACTION_HIGH)
        delta = target[:4] - self._pose
        distance = float(np.linalg.norm(delta[:3]))
        if distance > MAX_STEP_POS:
            delta[:3] *= MAX_STEP_POS / distance
        delta[3] = float(np.clip(delta[3], -MAX_STEP_YAW, MAX_STEP_YAW))
        self._start = self._pose
        self._target = self._pose + delta
        self._grip = float(target[4])
        if self._grip < 0.5 and self.held is not None:
            self._set_weld(self.held, active=False)
            self.held = None
        if self.held is not None:
            goal = FINGER_OPEN_HALF_GAP - self._graspables[self.held].width / 2 - HOLD_CLEARANCE
        else:
            goal = self._grip * FINGER_TRAVEL
        step = float(np.clip(goal - self._finger_command, -FINGER_STEP, FINGER_STEP))
        self._finger_command += step
        self._data.ctrl[self._finger_ctrl] = self._finger_command

    def substep(self, fraction: float) -> None:
        """Place the mocap body for the sub-step at `fraction` (0..1] of this control step."""
        progress = min(1.0, fraction / MOTION_FRACTION)
        self._apply_pose(self._start + progress * (self._target - self._start))

    def end_step(self) -> None:
        """Finish the control step: land exactly on the target, then try to grasp."""
        self._pose = self._target.copy()
        self._apply_pose(self._pose)
        if self._grip >= 0.5 and self.held is None:
            body = self._graspable_between_fingers()
            if body is not None:
                self._grasp(body)

    def _graspable_between_fingers(self) -> str | None:
        tcp, yaw = self._pose[:3], self._pose[3]
        for body, spec in self._graspables.items():
            bid = self._body_ids[body]
            pos = self._data.xpos[bid]
            local = np.append(planar_offset(tcp[:2], yaw, pos[:2]), pos[2] - tcp[2])
            near = spec.window().contains(local)
            rel_yaw = quat_yaw(self._data.xquat[bid]) - yaw
            aligned = yaw_distance(rel_yaw, 0.0, spec.symmetry) <= GRASP_YAW_TOLERANCE
            closed = self.opening <= spec.width + GRASP_CONTACT_SLACK
            if near and aligned and closed:
                return body
        return None

    def _grasp(self, body: str) -> None:
        spec = self._graspables[body]
        rel_yaw = quat_yaw(self._data.xquat[self._body_ids[body]]) - self._pose[3]
        eq = self._weld_ids[body]
        self._model.eq_data[eq, :] = 0.0
        self._model.eq_data[eq, 6:10] = yaw_quat(snap_yaw(rel_yaw, spec.symmetry))  # rel. quat
        self._model.eq_data[eq, 10] = 1.0  # torquescale
        self._set_weld(body, active=True)
        self.held = body
        self.held_yaw = snap_yaw(rel_yaw, spec.symmetry)

    def _set_weld(self, body: str, *, active: bool) -> None:
        self._data.eq_active[self._weld_ids[body]] = active
        # conaffinity bit 2 is what lets the fingers touch the object (see scene.py).
        self._model.geom_conaffinity[self._geom_ids[body]] = 1 if active else 3

    def _apply_pose(self, pose: np.ndarray) -> None:
        self._data.mocap_pos[self._mocap] = pose[:3]
        self._data.mocap_quat[self._mocap] = yaw_quat(pose[3])
