"""Stage-1 auxiliary loss: the fused tokens regress the next keypose.

A keypose is the pose of the action where the gripper next closes or opens: where the expert
grasps, places or releases. It can lie further ahead than the 20-step chunk, and it is what an
aliased first reach must get right to within the grasp rule's 1.5 cm. The encoder's tokens
place it to millimetres (`first-reach.json`'s probe) while the policy misses it by centimetres;
regressing it from the fusion's output is meant to make the fused tokens carry it where the
action head reads them. Measured, it made the grasps worse (suite-notes.md, session 13), so
`TrainConfig.keypose_weight` is 0 by default. Training only: the head is not in the checkpoint.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

POSE_DIMS = 4  # [x, y, z, yaw] of the state and of the action
GRIP = 4  # the action's grip command; >= 0.5 is closed


def next_keyposes(actions: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """The [x, y, z, yaw] target of the first action at or after each start whose grip command
    differs from the one before it (the gripper starts open); NaN where none follows.

    actions: (T, A)   starts: (n,)  ->  (n, 4)
    """
    closed = actions[:, GRIP] >= 0.5
    before = np.concatenate(([False], closed[:-1]))
    changes = np.flatnonzero(closed != before)  # (C,) sorted step indices
    keypose = np.full((len(starts), POSE_DIMS), np.nan, np.float32)
    which = np.searchsorted(changes, starts, side="left")
    has = which < len(changes)
    keypose[has] = actions[changes[which[has]], :POSE_DIMS]
    return keypose


class KeyposeHead(nn.Module):
    """The fused proprioception token -> the keypose relative to the present pose, scaled.

    scale: (4,) the spread of the relative keypose in the training data, so that every axis
    weighs alike in the loss.
    """

    def __init__(self, d_model: int, scale: torch.Tensor) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(d_model, d_model), nn.GELU(), nn.Linear(d_model, POSE_DIMS)
        )
        self.register_buffer("scale", scale.float().clamp_min(1e-4))

    def forward(self, context: torch.Tensor) -> torch.Tensor:
        """context: (B, N, d_model) fusion output, proprioception last  ->  (B, 4) scaled"""
        return self.net(context[:, -1])

    def loss(
        self, context: torch.Tensor, keypose: torch.Tensor, pose: torch.Tensor
    ) -> torch.Tensor:
        """keypose: (B, 4) absolute, NaN rows where none follows   pose: (B, 4) the present
        pose (raw, even where the policy's input was blanked)  ->  mean squared error"""
        valid = ~keypose.isnan().any(dim=-1)
        if not valid.any():
            return context.sum() * 0.0  # keeps the graph; nothing to learn from this batch
        target = (keypose[valid] - pose[valid]) / self.scale
        return ((self(context[valid]) - target) ** 2).mean()


def keypose_scale(keypose: np.ndarray, state: np.ndarray) -> torch.Tensor:
    """(4,) standard deviation of keypose - pose over the frames that have a keypose."""
    relative = keypose - state[:, :POSE_DIMS]
    relative = relative[~np.isnan(relative).any(axis=1)]
    if not len(relative):
        return torch.ones(POSE_DIMS)
    return torch.from_numpy(relative.std(axis=0).astype(np.float32))
