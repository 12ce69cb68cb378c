"""The Gymnasium environment every task derives from.

Observation: `{"images": {"main": uint8 (H, W, 3), "wrist": uint8 (H, W, 3)}, "state": float32
(5,)}` with state = gripper `[x, y, z, yaw, opening]` (metres, radians, finger gap in metres).
With `proprioception="pose+motion"` the state is float32 (10,): the same five and their change
over the last control step (a velocity per step, as a robot's proprioception reports one; zero
after a reset), so that the way the gripper is moving is part of what it is given.
The main camera is fixed and sees the whole table; the wrist camera rides on the gripper and
looks down between the fingers. H = W = `image_size` (96 by default).

Action: float32 (5,) absolute end-effector target `[x, y, z, yaw, grip]` (metres, radians,
grip in [0, 1], 1 = closed) at 10 Hz. The target is clipped to the workspace
(`gripper.ACTION_LOW` .. `gripper.ACTION_HIGH`) and each step moves at most 5 cm and 0.3 rad
towards it; physics runs 50 sub-steps of 2 ms per control step. See `gripper.py` for the
weld-assisted grasp.

Episode: `reset(seed=s)` fully determines the episode: the hidden variable, then the layout
(every fixture's and object's position and yaw, drawn from the task's continuous ranges, see
`layout.py`); `reset(seed=s, options={"hidden": k})` forces the hidden variable and keeps the
seed's layout, and `layout_of(s)` replays those draws without resetting.
`info` carries `milestone` (m, completed stages capped at M - 1), `num_milestones` (M),
`stages` (per-stage completion, checked in order), `success`, `goal_reached` (the final goal
holds now), `failure` (None, or why a guard rule ended the episode) and `instruction`.
The episode terminates on success or failure and is truncated at the task's horizon.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np

from taskanchor_data.features import MOCAP_STATE_NAMES
from taskanchor_sim import gripper
from taskanchor_sim import layout as layouts
from taskanchor_sim.gripper import GripperController
from taskanchor_sim.layout import Layout, Spot
from taskanchor_sim.poses import quat_yaw, yaw_quat
from taskanchor_sim.scene import Body, Scene
from taskanchor_sim.stages import StageTracker
from taskanchor_sim.tasks.spec import TaskSpec

CONTROL_HZ = 10
ROBOT_TYPE = "taskanchor_mocap_gripper"  # the robot_type of the datasets recorded here
SUBSTEPS = 50  # 50 x 2 ms physics per 100 ms control step
SETTLE_SUBSTEPS = 100  # let objects and springs come to rest before the first observation
CAMERAS = ("main", gripper.WRIST_CAMERA)
# What the state holds, by name (the names a recorded dataset gives its state's columns).
PROPRIOCEPTION: dict[str, tuple[str, ...]] = {
    "pose": MOCAP_STATE_NAMES,
    "pose+motion": (*MOCAP_STATE_NAMES, *(f"d_{name}" for name in MOCAP_STATE_NAMES)),
}

# Slots of `TaskEnv.objects()`: more than any task of the suite has bodies (PutBackBlock: 7), so
# that every task's recordings share one width; a task with fewer leaves the rest at zero.
OBJECT_SLOTS = 8
OBJECT_NAMES = tuple(f"object{i}.{axis}" for i in range(OBJECT_SLOTS) for axis in "xyz")


def proprioception_for(state_dim: int) -> str:
    """The state a policy of `state_dim` inputs was recorded with (`PROPRIOCEPTION`)."""
    for kind, names in PROPRIOCEPTION.items():
        if len(names) == state_dim:
            return kind
    widths = ", ".join(f"{len(n)} ({k})" for k, n in PROPRIOCEPTION.items())
    raise ValueError(f"the policy takes a state of {state_dim} values; these tasks give {widths}")


# Model fields an episode may change at run time; reset restores them so seeds replay exactly.
_MUTABLE_MODEL_FIELDS = ("body_pos", "geom_rgba", "geom_conaffinity", "eq_data")


class TaskEnv(gym.Env):
    """Base class: a task supplies its bodies, its episode set-up, progress and stage tests."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": CONTROL_HZ}
    task: ClassVar[TaskSpec]
    spots: ClassVar[tuple[Spot, ...]]  # what the layout draws, in order

    def __init__(
        self, image_size: int = 96, render_mode: str | None = None, proprioception: str = "pose"
    ) -> None:
        if not 16 <= image_size <= 1024:
            raise ValueError(f"image_size must be in [16, 1024], got {image_size}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if proprioception not in PROPRIOCEPTION:
            raise ValueError(
                f"proprioception must be one of {sorted(PROPRIOCEPTION)}, got {proprioception!r}"
            )
        self.image_size = image_size
        self.render_mode = render_mode
        self.proprioception = proprioception
        scene = Scene(self.build_bodies(), image_size)
        self.model = mujoco.MjModel.from_xml_string(scene.to_xml())
        self.data = mujoco.MjData(self.model)
        self._graspables = scene.graspable()
        self.gripper = GripperController(self.model, self.data, self._graspables)
        self._renderer = mujoco.Renderer(self.model, image_size, image_size)
        self._model_defaults = {f: getattr(self.model, f).copy() for f in _MUTABLE_MODEL_FIELDS}
        self._fixtures = {
            self.model.body(b).name: b
            for b in range(1, self.model.nbody)
            if self.model.body_parentid[b] == 0
            and self.model.body_jntnum[b] == 0
            and self.model.body_mocapid[b] < 0
        }
        self._tracker = StageTracker(self.task.stage_names)
        self.t = 0
        self.hidden = 0
        self.layout: Layout = {}
        self.failure: str | None = None
        self._motion = np.zeros(len(MOCAP_STATE_NAMES), np.float32)  # the last step's change

        image = gym.spaces.Box(0, 255, (image_size, image_size, 3), np.uint8)
        self.observation_space = gym.spaces.Dict(
            {
                "images": gym.spaces.Dict({name: image for name in CAMERAS}),
                "state": _state_space(proprioception),
            }
        )
        self.action_space = gym.spaces.Box(
            gripper.ACTION_LOW.astype(np.float32), gripper.ACTION_HIGH.astype(np.float32)
        )

    # --- what a task implements -------------------------------------------------------------

    def build_bodies(self) -> tuple[Body, ...]:
        """The task's bodies; `reset` moves the fixtures to the layout's positions."""
        raise NotImplementedError

    def draw_layout(self, rng: np.random.Generator) -> Layout:
        """This episode's layout; the fixtures in it are moved there before `setup_episode`."""
        return layouts.draw(self.spots, rng)

    def setup_episode(self, hidden: int) -> None:
        """Place the free bodies (from `self.layout`) and reset the task's counters."""
        raise NotImplementedError

    def before_physics(self) -> None:
        """Scripted scene changes for control step `self.t` (cue screens, the hand, lamps)."""

    def update_progress(self) -> str | None:
        """Update event counters after a step; return a failure reason if a guard rule broke."""
        return None

    def stage_done(self, index: int) -> bool:
        raise NotImplementedError

    def goal_reached(self) -> bool:
        """Whether the task's final goal holds right now (for TSR)."""
        raise NotImplementedError

    # --- Gymnasium API ----------------------------------------------------------------------

    @property
    def instruction(self) -> str:
        return self.task.instruction

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        super().reset(seed=seed)
        hidden, self.layout = self._draw(self.np_random)
        options = options or {}
        if "hidden" in options:
            hidden = int(options["hidden"])
            if not 0 <= hidden < self.task.num_hidden:
                raise ValueError(
                    f"{self.task.name}: hidden must be in [0, {self.task.num_hidden}), "
                    f"got {options['hidden']} ({self.task.hidden_doc})"
                )
        self.hidden = hidden

        mujoco.mj_resetData(self.model, self.data)
        for name, default in self._model_defaults.items():
            getattr(self.model, name)[:] = default
        for name, pose in self.layout.items():
            if name in self._fixtures:
                self.model.body_pos[self._fixtures[name], :2] = pose[:2]
        self.gripper.reset(gripper.HOME)
        mujoco.mj_kinematics(self.model, self.data)  # markers' world poses, for setup_episode
        self.setup_episode(hidden)
        mujoco.mj_forward(self.model, self.data)
        mujoco.mj_step(self.model, self.data, nstep=SETTLE_SUBSTEPS)
        mujoco.mj_forward(self.model, self.data)

        self.t = 0
        self.failure = None
        self._motion[:] = 0.0
        self._tracker.reset()
        return self._observe(), self._info()

    def layout_of(self, seed: int) -> tuple[int, Layout]:
        """The hidden variable and layout `reset(seed=seed)` draws, without resetting."""
        rng, _ = gym.utils.seeding.np_random(seed)
        return self._draw(rng)

    def _draw(self, rng: np.random.Generator) -> tuple[int, Layout]:
        # A fixed order, hidden first, so forcing `hidden` leaves the seed's layout unchanged.
        hidden = int(rng.integers(self.task.num_hidden))
        return hidden, self.draw_layout(rng)

    def step(self, action: np.ndarray) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (5,):
            raise ValueError(f"action must have shape (5,), got {action.shape}")
        self.before_physics()
        before = self.gripper.state()
        self.gripper.begin_step(action)
        for i in range(SUBSTEPS):
            self.gripper.substep((i + 1) / SUBSTEPS)
            mujoco.mj_step(self.model, self.data)
        self.gripper.end_step()
        mujoco.mj_forward(self.model, self.data)
        self._motion = self.gripper.state() - before
        self.t += 1

        if self.failure is None:
            self.failure = self.update_progress()
        if self.failure is None:
            self._tracker.advance(self.stage_done)
        terminated = self._tracker.success or self.failure is not None
        truncated = not terminated and self.t >= self.task.horizon
        reward = 1.0 if self._tracker.success else 0.0
        return self._observe(), reward, terminated, truncated, self._info()

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        return self.render_camera("main")

    def close(self) -> None:
        self._renderer.close()

    # --- helpers for tasks and experts ------------------------------------------------------

    @property
    def stage(self) -> int:
        """Index of the stage being tested (= number of completed stages)."""
        return self._tracker.completed

    @property
    def milestone(self) -> int:
        """The current state's milestone m (`info["milestone"]`): p* = m / task.num_milestones."""
        return self._tracker.milestone

    def model_grasp(self, body: str) -> gripper.Grasp:
        return self._graspables[body]

    def rest_height(self, body: str) -> float:
        """Height of a free body's origin when it rests on the table."""
        return float(self.model.body(body).pos[2])

    @property
    def object_bodies(self) -> tuple[str, ...]:
        """The bodies of `objects()`' slots: the graspable ones, then the fixtures, by name."""
        return (*sorted(self._graspables), *sorted(self._fixtures))

    def objects(self) -> np.ndarray:
        """(3 * OBJECT_SLOTS,) float32: each of `object_bodies` minus the gripper's position,
        metres, zero past them. Simulator truth, recorded as a training target (the annotation
        `annotation.objects`, docs/method.md section 5); never part of an observation."""
        out = np.zeros((OBJECT_SLOTS, 3), np.float32)
        for i, body in enumerate(self.object_bodies):
            out[i] = self.body_pos(body) - self.gripper.pose[:3]
        return out.reshape(-1)

    def body_pos(self, name: str) -> np.ndarray:
        return self.data.body(name).xpos.copy()

    def body_yaw(self, name: str) -> float:
        return quat_yaw(self.data.body(name).xquat)

    def place_drawn(self, name: str) -> None:
        """Put the free body `name` at rest where the layout drew it."""
        pose = self.layout[name]
        self.place_free(name, pose[:2], float(pose[2]))

    def place_free(self, name: str, xy: np.ndarray, yaw: float = 0.0) -> None:
        """Put a free body at rest on the table at `xy` (its XML height is its resting height)."""
        adr = self.model.joint(name).qposadr[0]
        self.data.qpos[adr : adr + 3] = (xy[0], xy[1], self.rest_height(name))
        self.data.qpos[adr + 3 : adr + 7] = yaw_quat(yaw)

    def place_mocap(self, name: str, pos: np.ndarray, yaw: float = 0.0) -> None:
        mocap = self.model.body(name).mocapid[0]
        self.data.mocap_pos[mocap] = pos
        self.data.mocap_quat[mocap] = yaw_quat(yaw)

    def set_rgba(self, geom: str, rgba: tuple[float, ...]) -> None:
        self.model.geom_rgba[self.model.geom(geom).id] = rgba

    def resting_on(self, body: str, xy: np.ndarray, tolerance: float) -> bool:
        """`body` lies on the table (not held, not lifted) within `tolerance` of `xy`."""
        pos = self.body_pos(body)
        return (
            self.gripper.held != body
            and abs(pos[2] - self.rest_height(body)) < 0.01
            and float(np.linalg.norm(pos[:2] - xy)) < tolerance
        )

    def lifted(self, body: str, height: float) -> bool:
        return self.body_pos(body)[2] - self.rest_height(body) > height

    def joint_pos(self, name: str) -> float:
        return float(self.data.joint(name).qpos[0])

    def button_depth(self, button: str) -> float:
        """How far the cap of `button` (see `props.button`) is pushed down, metres."""
        return -self.joint_pos(f"{button}_cap")

    def render_camera(self, camera: str) -> np.ndarray:
        """A fresh uint8 (H, W, 3) image from `camera` ("main" or "wrist") of the current state."""
        self._renderer.update_scene(self.data, camera=camera)
        return self._renderer.render()

    def _observe(self) -> dict[str, Any]:
        state = self.gripper.state()
        if self.proprioception == "pose+motion":
            state = np.concatenate([state, self._motion])
        return {
            "images": {name: self.render_camera(name) for name in CAMERAS},
            "state": state.astype(np.float32),
        }

    def _info(self) -> dict[str, Any]:
        return {
            "milestone": self._tracker.milestone,
            "num_milestones": self._tracker.num_milestones,
            "stages": self._tracker.stages,
            "success": self._tracker.success,
            "goal_reached": self.failure is None and self.goal_reached(),
            "failure": self.failure,
            "instruction": self.instruction,
        }


def _state_space(proprioception: str) -> gym.spaces.Box:
    low = np.append(gripper.ACTION_LOW[:4], 0.0)
    high = np.append(gripper.ACTION_HIGH[:4], gripper.OPEN_GAP + 0.01)
    if proprioception == "pose+motion":  # a step moves at most the clamp; the fingers less
        reach = np.array([*[gripper.MAX_STEP_POS] * 3, gripper.MAX_STEP_YAW, high[4]])
        low, high = np.append(low, -reach), np.append(high, reach)
    return gym.spaces.Box(low.astype(np.float32), high.astype(np.float32))
