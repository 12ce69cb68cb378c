"""Demonstrations in memory: every `frame_stride`-th frame of each episode, with its action chunk.

Read from a LeRobotDataset v3 folder with milestone annotations (what `taskanchor-sim record`
writes, or a user's own LeRobot recording annotated as `taskanchor_data` describes).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class DemoData:
    """Frame arrays of all episodes, episode after episode.

    images: (N, V, H, W, 3) uint8 in `cameras` order    state: (N, S) float32
    chunks: (N, H, A) float32, the expert's next H actions from each kept frame
    milestone: (N,) int64    coordinate: (N,) float32 = p* = m / M
    offsets: (E + 1,) episode e holds frames offsets[e] .. offsets[e+1] - 1
    episode_task: (E,) index into `instructions`
    objects: (N, K) float32, the objects relative to the gripper (a training target); None
        where a dataset does not record them
    on_plan: (N,) bool, every label of the frame's chunk is what the arm then executed (False
        where the arm went its own way: a miss made on purpose, a policy's step;
        annotation.on_plan); None: all of them
    """

    images: np.ndarray
    state: np.ndarray
    chunks: np.ndarray
    milestone: np.ndarray
    coordinate: np.ndarray
    offsets: np.ndarray
    episode_task: np.ndarray
    instructions: tuple[str, ...]
    cameras: tuple[str, ...]
    frame_stride: int
    objects: np.ndarray | None = None
    on_plan: np.ndarray | None = None

    @property
    def num_episodes(self) -> int:
        return len(self.offsets) - 1

    @property
    def num_frames(self) -> int:
        return int(self.offsets[-1])

    @property
    def widths(self) -> tuple[int, int]:
        """(S, A): the state's and the action's number of dimensions."""
        return self.state.shape[1], self.chunks.shape[2]

    def episode_of(self, frames: np.ndarray) -> np.ndarray:
        """The episode id of each frame index."""
        return np.searchsorted(self.offsets, frames, side="right") - 1

    def instructions_of(self, frames: np.ndarray) -> list[str]:
        return [self.instructions[t] for t in self.episode_task[self.episode_of(frames)]]

    def planned(self, frames: np.ndarray) -> np.ndarray:
        """The positions in `frames` whose chunks the action loss may learn: a chunk whose labels
        the arm did not follow teaches the memory, never the head."""
        if self.on_plan is None:
            return np.arange(len(frames))
        return np.flatnonzero(self.on_plan[frames])

    def split(self, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
        """Episode ids for training and validation, stratified by task."""
        rng = np.random.default_rng(seed)
        train, val = [], []
        for task in range(len(self.instructions)):
            ids = rng.permutation(np.flatnonzero(self.episode_task == task))
            n_val = round(len(ids) * val_fraction)
            val.extend(ids[:n_val])
            train.extend(ids[n_val:])
        return np.sort(np.array(train, dtype=np.int64)), np.sort(np.array(val, dtype=np.int64))


def concatenate(parts: Sequence[DemoData]) -> DemoData:
    """Several datasets as one, episodes in order; tasks are matched by their instruction."""
    first = parts[0]
    if any(p.cameras != first.cameras or p.frame_stride != first.frame_stride for p in parts):
        raise ValueError("datasets differ in cameras or frame stride; they cannot be combined")
    widths = {p.widths for p in parts}
    if len(widths) > 1:
        raise ValueError(
            f"datasets differ in their (state, action) widths {sorted(widths)}; they cannot be "
            "combined"
        )
    instructions = list(first.instructions)
    for part in parts[1:]:
        instructions += [t for t in part.instructions if t not in instructions]
    tasks = [
        np.array([instructions.index(part.instructions[t]) for t in part.episode_task], np.int64)
        for part in parts
    ]
    starts = np.cumsum([0] + [p.num_frames for p in parts[:-1]])
    objects = [p.objects for p in parts]
    if any(o is None for o in objects) or len({o.shape[1] for o in objects}) > 1:
        objects = None  # a target only some datasets record trains on none
    on_plan = None
    if any(p.on_plan is not None for p in parts):
        on_plan = np.concatenate([_on_plan(p) for p in parts])
    return DemoData(
        images=np.concatenate([p.images for p in parts]),
        state=np.concatenate([p.state for p in parts]),
        chunks=np.concatenate([p.chunks for p in parts]),
        milestone=np.concatenate([p.milestone for p in parts]),
        coordinate=np.concatenate([p.coordinate for p in parts]),
        offsets=np.concatenate(
            [np.zeros(1, np.int64)]
            + [p.offsets[1:] + s for p, s in zip(parts, starts, strict=True)]
        ),
        episode_task=np.concatenate(tasks),
        instructions=tuple(instructions),
        cameras=first.cameras,
        frame_stride=first.frame_stride,
        objects=None if objects is None else np.concatenate(objects),
        on_plan=on_plan,
    )


def _on_plan(part: DemoData) -> np.ndarray:
    return np.ones(part.num_frames, bool) if part.on_plan is None else part.on_plan


def chunks_on_plan(on_plan: np.ndarray, starts: np.ndarray, horizon: int) -> np.ndarray:
    """Whether every frame of each chunk (as `action_chunks` cuts it) was on plan.

    on_plan: (T,) bool   starts: (n,)  ->  (n,) bool
    """
    return action_chunks(on_plan[:, None], starts, horizon)[..., 0].all(axis=1)


def action_chunks(actions: np.ndarray, starts: np.ndarray, horizon: int) -> np.ndarray:
    """actions[t : t + H] for every start t, the last action repeated past the episode's end.

    actions: (T, A)   starts: (n,)  ->  (n, H, A)
    """
    index = np.minimum(starts[:, None] + np.arange(horizon)[None], len(actions) - 1)
    return actions[index]


def load_demos(
    root: str | Path, cameras: Sequence[str], horizon: int, frame_stride: int, progress: bool = True
) -> DemoData:
    from taskanchor_data import LeRobotDataset

    dataset = LeRobotDataset(root)
    dataset.require_annotations()
    missing = set(cameras) - set(dataset.camera_names)
    if missing:
        raise ValueError(
            f"{root}: cameras {sorted(missing)} not in the dataset ({dataset.camera_names})"
        )
    capacity = dataset.num_frames // frame_stride + dataset.num_episodes
    first = dataset.episode(dataset.episode_indices[0])
    h, w, _ = first.images[cameras[0]].shape[1:]
    images = np.empty((capacity, len(cameras), h, w, 3), np.uint8)
    parts: dict[str, list[np.ndarray]] = {
        "state": [],
        "chunks": [],
        "milestone": [],
        "coordinate": [],
        "objects": [],
        "on_plan": [],
    }
    offsets, tasks, instructions = [0], [], list(dataset.tasks)
    for episode in dataset.episodes(progress=progress):
        keep = np.arange(0, episode.num_frames, frame_stride)
        start, end = offsets[-1], offsets[-1] + len(keep)
        for v, camera in enumerate(cameras):
            images[start:end, v] = episode.images[camera][keep]
        parts["state"].append(episode.state[keep].astype(np.float32))
        actions = episode.action.astype(np.float32)
        parts["chunks"].append(action_chunks(actions, keep, horizon))
        parts["milestone"].append(episode.milestone[keep].astype(np.int64))
        parts["coordinate"].append(episode.coordinate[keep].astype(np.float32))
        if episode.objects is not None:
            parts["objects"].append(episode.objects[keep])
        if episode.on_plan is not None:
            parts["on_plan"].append(chunks_on_plan(episode.on_plan, keep, horizon))
        offsets.append(end)
        tasks.append(instructions.index(episode.task))
    return DemoData(
        images=images[: offsets[-1]],
        state=np.concatenate(parts["state"]),
        chunks=np.concatenate(parts["chunks"]),
        milestone=np.concatenate(parts["milestone"]),
        coordinate=np.concatenate(parts["coordinate"]),
        offsets=np.array(offsets, dtype=np.int64),
        episode_task=np.array(tasks, dtype=np.int64),
        instructions=tuple(instructions),
        cameras=tuple(cameras),
        frame_stride=frame_stride,
        objects=_all_or_none(parts["objects"], len(tasks)),
        on_plan=_all_or_none(parts["on_plan"], len(tasks)),
    )


def _all_or_none(parts: list[np.ndarray], episodes: int) -> np.ndarray | None:
    """An optional feature's frames, where every episode has it."""
    return np.concatenate(parts) if len(parts) == episodes else None
