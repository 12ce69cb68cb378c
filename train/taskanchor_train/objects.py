"""A training-only target: where the task's objects are relative to the gripper.

The simulator knows it (`annotation.objects`, metres) and a robot does not, so it may shape
training but never enter the policy. A linear probe on the fusion's proprioception token
regresses it; its loss (weight `TrainConfig.object_weight`) reaches the fusion and, in stage 1,
the encoder, and gives the token the action head reads a dense, exact signal of where the next
grasp and placement are. The probe is not part of the checkpoint (docs/method.md section 5).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

STD_FLOOR = 1e-3  # metres: a value that hardly varies is not blown up to unit scale


class ObjectProbe(nn.Module):
    def __init__(self, d_model: int, objects: np.ndarray) -> None:
        """objects: (N, K) the training frames' targets, metres."""
        super().__init__()
        mean, std = objects.mean(0), np.maximum(objects.std(0), STD_FLOOR)
        self.register_buffer("mean", torch.from_numpy(mean.astype(np.float32)))
        self.register_buffer("std", torch.from_numpy(std.astype(np.float32)))
        self.linear = nn.Linear(d_model, objects.shape[1])

    def loss(self, context: torch.Tensor, objects: np.ndarray) -> torch.Tensor:
        """context: (B, T + L + 1, d_model) the fusion's output, whose last token is the
        proprioception's   objects: (B, K) metres
        -> the mean squared error, each value in units of its spread over the training data"""
        target = (torch.from_numpy(objects) - self.mean) / self.std
        return (self.linear(context[:, -1]) - target).pow(2).mean()
