"""`EpisodeData`, one demonstration in memory, and its construction from simulator frames."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from taskanchor_data.errors import MissingAnnotationsError, missing_annotations_message

# p* = m / M is stored as float32; a coordinate further than this from m / M is a labelling bug.
COORDINATE_TOLERANCE = 1e-6


@dataclass(frozen=True, eq=False)
class EpisodeData:
    """One episode, all frames stacked along axis 0 (T frames).

    images:         {camera: (T, H, W, 3) uint8}
    state:          (T, S) float32
    action:         (T, A) float32
    milestone:      (T,) int64, m in [0, M]          (None: the dataset has no annotations)
    num_milestones: M >= 1, constant over the episode (None: no annotations)
    coordinate:     (T,) float32, p* = m / M         (None: no annotations)
    success:        episode outcome                    (None: the dataset does not record it)
    objects:        (T, K) float32, the task's objects relative to the gripper, a training
                    target only                        (None: the dataset does not record it)
    on_plan:        (T,) bool, the arm executed the frame's label (False: a recording steered
                    it off the labelling expert's plan) (None: the dataset does not record it)
    """

    episode_index: int
    task: str
    images: Mapping[str, np.ndarray]
    state: np.ndarray
    action: np.ndarray
    milestone: np.ndarray | None = None
    num_milestones: int | None = None
    coordinate: np.ndarray | None = None
    success: bool | None = None
    objects: np.ndarray | None = None
    on_plan: np.ndarray | None = None

    def __post_init__(self) -> None:
        t = self.num_frames
        _check(t >= 1, "an episode needs at least one frame")
        _check(self.episode_index >= 0, f"episode_index must be >= 0, got {self.episode_index}")
        _check(bool(self.images), "an episode needs at least one camera")
        for cam, img in self.images.items():
            _check(
                img.dtype == np.uint8 and img.ndim == 4 and img.shape[0] == t and img.shape[3] == 3,
                f"images[{cam!r}] must be (T={t}, H, W, 3) uint8, got {img.shape} {img.dtype}",
            )
        for name, arr in (("state", self.state), ("action", self.action)):
            _check(
                arr.dtype == np.float32 and arr.ndim == 2 and arr.shape[0] == t,
                f"{name} must be (T={t}, D) float32, got {arr.shape} {arr.dtype}",
            )
        if self.objects is not None:
            _check(
                self.objects.dtype == np.float32
                and self.objects.ndim == 2
                and self.objects.shape[0] == t,
                f"objects must be (T={t}, K) float32, got {self.objects.shape} "
                f"{self.objects.dtype}",
            )
        if self.on_plan is not None:
            _check(
                self.on_plan.dtype == np.bool_ and self.on_plan.shape == (t,),
                f"on_plan must be (T={t},) bool, got {self.on_plan.shape} {self.on_plan.dtype}",
            )
        labels = (self.milestone, self.num_milestones, self.coordinate)
        _check(
            all(x is None for x in labels) or all(x is not None for x in labels),
            "milestone, num_milestones and coordinate come together or not at all",
        )
        if self.milestone is not None:
            _check_labels(self.milestone, self.num_milestones, self.coordinate, t)

    @property
    def num_frames(self) -> int:
        return int(self.state.shape[0])

    @property
    def has_annotations(self) -> bool:
        return self.milestone is not None

    def require_annotations(self) -> None:
        """Raise MissingAnnotationsError unless this episode carries milestone labels."""
        if not self.has_annotations:
            raise MissingAnnotationsError(
                missing_annotations_message(f"episode {self.episode_index}")
            )


def episode_from_frames(
    episode_index: int, task: str, frames: Sequence[Mapping[str, Any]]
) -> EpisodeData:
    """Stack the simulator's per-frame dicts into an EpisodeData, checking them on the way.

    Each frame: {"images": {cam: (H, W, 3) uint8}, "state": (S,), "action": (A,),
    "milestone": int, "num_milestones": int, "coordinate": float, "success": bool}, and
    optionally "objects": (K,) (the task's objects relative to the gripper, on every frame) and
    "on_plan": bool (the arm executed the frame's action, on every frame or none).
    Cameras, image sizes and state/action sizes are taken from frame 0; every other frame must
    match it, and num_milestones and success must not change within the episode.
    """
    if not isinstance(task, str) or not task.strip():
        raise ValueError(f"episode {episode_index}: task must be a non-empty string, got {task!r}")
    if len(frames) == 0:
        raise ValueError(f"episode {episode_index}: an episode needs at least one frame")
    first = frames[0]
    missing = {"images", "state", "action", "milestone", "num_milestones", "coordinate", "success"}
    missing -= set(first)
    if missing:
        raise ValueError(f"episode {episode_index}: frame 0 lacks the keys {sorted(missing)}")
    cams = list(first["images"])
    for t, frame in enumerate(frames):
        if list(frame["images"]) != cams:
            raise ValueError(
                f"episode {episode_index}: frame {t} has cameras {list(frame['images'])}, "
                f"frame 0 has {cams}"
            )
    images = {
        cam: _stack(frames, lambda f, c=cam: f["images"][c], f"images[{cam!r}]", episode_index)
        for cam in cams
    }
    for cam, stacked in images.items():
        if stacked.dtype != np.uint8:
            raise ValueError(f"episode {episode_index}: images[{cam!r}] must be uint8")
    state = _stack(frames, lambda f: f["state"], "state", episode_index).astype(np.float32)
    action = _stack(frames, lambda f: f["action"], "action", episode_index).astype(np.float32)
    for name, arr in (("state", state), ("action", action)):
        if arr.ndim != 2:
            raise ValueError(f"episode {episode_index}: {name} must be a vector per frame")
    objects = None
    if "objects" in first:
        objects = _stack(frames, lambda f: f["objects"], "objects", episode_index)
        objects = objects.astype(np.float32)
    on_plan = _on_plan(frames, episode_index)
    num_milestones = _constant(frames, "num_milestones", episode_index)
    success = _constant(frames, "success", episode_index)
    if not isinstance(success, bool | np.bool_):
        raise ValueError(f"episode {episode_index}: success must be a bool, got {success!r}")
    try:
        return EpisodeData(
            episode_index=episode_index,
            task=task,
            images=images,
            state=state,
            action=action,
            milestone=np.array([f["milestone"] for f in frames], dtype=np.int64),
            num_milestones=int(num_milestones),
            coordinate=np.array([f["coordinate"] for f in frames], dtype=np.float32),
            success=bool(success),
            objects=objects,
            on_plan=on_plan,
        )
    except ValueError as err:
        raise ValueError(f"episode {episode_index}: {err}") from err


def _stack(
    frames: Sequence[Mapping[str, Any]],
    get: Callable[[Mapping[str, Any]], Any],
    what: str,
    episode_index: int,
) -> np.ndarray:
    """np.stack of one entry over all frames, naming the first frame whose shape differs."""
    arrays = [np.asarray(get(f)) for f in frames]
    shape = arrays[0].shape
    for t, arr in enumerate(arrays):
        if arr.shape != shape:
            raise ValueError(
                f"episode {episode_index}: frame {t} has {what} of shape {arr.shape}, "
                f"frame 0 has {shape}; all frames of an episode must have the same shapes"
            )
    return np.stack(arrays)


def _on_plan(frames: Sequence[Mapping[str, Any]], episode_index: int) -> np.ndarray | None:
    """The frames' "on_plan" flags as (T,) bool; None where no frame has one."""
    flagged = [t for t, frame in enumerate(frames) if "on_plan" in frame]
    if not flagged:
        return None
    if len(flagged) != len(frames):
        lacking = next(t for t, frame in enumerate(frames) if "on_plan" not in frame)
        raise ValueError(
            f"episode {episode_index}: frame {lacking} has no on_plan but frame {flagged[0]} has "
            "one; give it to every frame of an episode or to none"
        )
    for t, frame in enumerate(frames):
        if not isinstance(frame["on_plan"], bool | np.bool_):
            raise ValueError(
                f"episode {episode_index}: on_plan must be a bool, got {frame['on_plan']!r} at "
                f"frame {t}"
            )
    return np.array([frame["on_plan"] for frame in frames], dtype=np.bool_)


def _constant(frames: Sequence[Mapping[str, Any]], key: str, episode_index: int) -> Any:
    value = frames[0][key]
    for t, frame in enumerate(frames):
        if frame[key] != value:
            raise ValueError(
                f"episode {episode_index}: {key} is {frame[key]!r} at frame {t} but {value!r} at "
                f"frame 0; it is an episode-level value and must be the same on every frame"
            )
    return value


def _check_labels(milestone: np.ndarray, m_total: Any, coordinate: Any, t: int) -> None:
    _check(
        milestone.shape == (t,) and milestone.dtype == np.int64,
        f"milestone must be (T={t},) int64, got {milestone.shape} {milestone.dtype}",
    )
    _check(
        coordinate.shape == (t,) and coordinate.dtype == np.float32,
        f"coordinate must be (T={t},) float32, got {coordinate.shape} {coordinate.dtype}",
    )
    _check(int(m_total) >= 1, f"num_milestones must be >= 1, got {m_total}")
    _check(
        bool(np.all((milestone >= 0) & (milestone <= m_total))),
        f"milestone must lie in [0, num_milestones={m_total}], "
        f"got {milestone.min()}..{milestone.max()}",
    )
    expected = milestone.astype(np.float64) / m_total
    worst = int(np.argmax(np.abs(coordinate - expected)))
    _check(
        abs(float(coordinate[worst]) - expected[worst]) <= COORDINATE_TOLERANCE,
        f"coordinate must equal milestone / num_milestones; frame {worst} has "
        f"{float(coordinate[worst])} for {milestone[worst]}/{m_total}",
    )


def _check(ok: bool, message: str) -> None:
    if not ok:
        raise ValueError(message)
