"""Where proprioception does not tell the action: the frames a blind policy would get wrong.

Most demonstration frames continue the motion the gripper is already in, so the gripper's pose
alone predicts their chunk. The frames where the next motion depends on the images or on the
past (the first reach from home, every decision point) are rare, and a behaviour-cloned policy
learns to ignore the images there (benchmarks/results/suite-notes.md). `ambiguity` scores each
frame by how far its chunk is from the chunks of the frames nearest to it in proprioceptive
state (same task, other episodes); training can draw a share of each batch in proportion to it.
`milestone_changes` marks instead the frames whose chunk reaches into the next milestone: there
the coordinate in the prompt is what tells the chunk (e.g. hold until the cue is over, or go).
"""

from __future__ import annotations

import numpy as np

from taskanchor.training.data import DemoData

_BLOCK = 1024  # rows of the distance matrix computed at once


def ambiguity(data: DemoData, neighbours: int = 16) -> np.ndarray:
    """(N,) float32: the distance (RMS over the chunk's steps) between each frame's action chunk,
    relative to its pose, and the mean such chunk of its `neighbours` nearest frames in state.
    Frames with no other episode of their task score 0."""
    if neighbours < 1:
        raise ValueError(f"neighbours must be >= 1, got {neighbours}")
    scores = np.zeros(data.num_frames, np.float32)
    episode = data.episode_of(np.arange(data.num_frames))
    for task in np.unique(data.episode_task):
        frames = np.flatnonzero(data.episode_task[episode] == task)
        if len(np.unique(episode[frames])) > 1:
            scores[frames] = _task_scores(data, frames, episode[frames], neighbours)
    return scores


def _task_scores(
    data: DemoData, frames: np.ndarray, episodes: np.ndarray, neighbours: int
) -> np.ndarray:
    state = data.state[frames].astype(np.float64)
    state = (state - state.mean(0)) / (state.std(0) + 1e-6)
    chunk = data.chunks[frames].astype(np.float64)  # (n, H, A)
    pose_dims = min(4, chunk.shape[-1], state.shape[-1])
    chunk[..., :pose_dims] -= data.state[frames][:, None, :pose_dims]  # relative to the pose
    horizon = chunk.shape[1]
    flat = chunk.reshape(len(frames), -1)
    k = min(neighbours, int(np.sum(episodes != episodes[0])) or 1)
    scores = np.empty(len(frames), np.float32)
    for start in range(0, len(frames), _BLOCK):
        rows = slice(start, start + _BLOCK)
        distance = ((state[rows, None, :] - state[None, :, :]) ** 2).sum(-1)
        distance[episodes[rows, None] == episodes[None, :]] = np.inf  # other episodes only
        nearest = np.argpartition(distance, k - 1, axis=1)[:, :k]
        residual = flat[rows] - flat[nearest].mean(axis=1)
        scores[rows] = np.sqrt((residual**2).sum(axis=1) / horizon)
    return scores


def milestone_changes(data: DemoData) -> np.ndarray:
    """(N,) float32: 1 on the frames whose action chunk ends in a later milestone than the
    frame's own (p* changes within the chunk's horizon, same episode), else 0."""
    horizon = max(1, data.chunks.shape[1] // data.frame_stride)  # in stored frames
    episode = data.episode_of(np.arange(data.num_frames))
    last = np.minimum(np.arange(data.num_frames) + horizon, data.offsets[episode + 1] - 1)
    return (data.milestone[last] != data.milestone).astype(np.float32)
