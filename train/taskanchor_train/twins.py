"""Twin frames: two frames of one episode that look alike and belong to neighbouring milestones.

They are where only the coordinate can tell the chunk: CuedMatching's step 50 (hold: the hand has
just left) and step 60 (go) show the same scene. Stage 2 can train each frame's inputs under its
twin's coordinate toward its twin's chunk (`TrainConfig.twin_weight`): a counterfactual target
that says which way the chunk must move when the coordinate changes. The default recipe uses it
at weight 0.3, chosen on held-out seeds; at weight 1 it mended CuedMatching's hold but lowered
the successes elsewhere (docs/experiments.md).
"""

from __future__ import annotations

import numpy as np
import torch

from taskanchor_train.data import DemoData

_SAME_SCENE = 0.1  # of a replanning step's median distance: the same scene, not the next one
_SAME_POSE = 0.005  # m, between the grippers' positions: the twin's chunk starts where ours does


def twin_frames(data: DemoData, features: torch.Tensor, memory_stride: int) -> np.ndarray:
    """(N,) int64: each frame's twin, the frame of its episode at milestone m - 1 or m + 1 whose
    visual features X (N, T, d_b) are nearest, if the gripper is within `_SAME_POSE` and the
    features nearer than `_SAME_SCENE` times the episode's median distance between frames
    `memory_stride` apart; else -1."""
    twins = np.full(data.num_frames, -1, np.int64)
    for e in range(data.num_episodes):
        start, end = int(data.offsets[e]), int(data.offsets[e + 1])
        if end - start <= memory_stride:
            continue
        x = features[start:end].float().flatten(1)  # (n, T * d_b)
        distance = torch.cdist(x, x).numpy()  # (n, n)
        n = end - start
        scale = np.median(distance[np.arange(n - memory_stride), np.arange(memory_stride, n)])
        m = data.milestone[start:end]
        position = data.state[start:end, :3]
        apart = np.linalg.norm(position[:, None] - position[None, :], axis=-1) > _SAME_POSE
        distance[(np.abs(m[:, None] - m[None, :]) != 1) | apart] = np.inf  # neighbours only
        nearest = distance.argmin(axis=1)
        close = distance[np.arange(n), nearest] < _SAME_SCENE * scale
        twins[start:end][close] = start + nearest[close]
    return twins
