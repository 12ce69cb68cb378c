"""How the policy sees proprioception and actions: standardised, and actions relative to now.

The position and yaw parts of an action chunk are predicted relative to the gripper's current
pose (holding still is a chunk of zeros, whatever the pose), the grip command as it is; each
(chunk step, dimension) is then standardised with statistics of the training data, since a
step 19 actions ahead spreads much wider than the next one.
"""

from __future__ import annotations

import torch
from torch import nn


class Normalizer(nn.Module):
    """Statistics as buffers, so they travel in the checkpoint.

    relative_mask: (A,) True where action dim i is predicted relative to state dim i
    """

    def __init__(self, state_dim: int, action_dim: int, horizon: int, relative_dims: int) -> None:
        super().__init__()
        if not 0 <= relative_dims <= min(state_dim, action_dim):
            raise ValueError("relative_dims must fit both state and action")
        mask = torch.zeros(action_dim, dtype=torch.bool)
        mask[:relative_dims] = True
        self.register_buffer("relative_mask", mask)
        self.register_buffer("state_mean", torch.zeros(state_dim))
        self.register_buffer("state_std", torch.ones(state_dim))
        self.register_buffer("action_mean", torch.zeros(horizon, action_dim))
        self.register_buffer("action_std", torch.ones(horizon, action_dim))

    def _origin(self, state: torch.Tensor) -> torch.Tensor:
        """The part of the state actions are relative to.   state: (B, S)  ->  (B, 1, A)"""
        a = self.relative_mask.numel()
        origin = torch.zeros(state.shape[0], a, dtype=state.dtype, device=state.device)
        k = int(self.relative_mask.sum())
        origin[:, :k] = state[:, :k]
        return origin[:, None, :]

    @torch.no_grad()
    def fit(self, states: torch.Tensor, chunks: torch.Tensor, min_std: float = 1e-3) -> None:
        """states: (N, S) at the start of each chunk   chunks: (N, H, A) absolute actions"""
        relative = chunks - self._origin(states)
        self.state_mean.copy_(states.mean(0))
        self.state_std.copy_(states.std(0).clamp(min=min_std))
        self.action_mean.copy_(relative.mean(0))
        self.action_std.copy_(relative.std(0).clamp(min=min_std))

    def state(self, state: torch.Tensor) -> torch.Tensor:
        return (state - self.state_mean) / self.state_std

    def action(self, chunk: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """Absolute chunk (B, H, A) -> what the action head predicts, given the raw state (B, S)."""
        return (chunk - self._origin(state) - self.action_mean) / self.action_std

    def unnormalize_action(self, chunk: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """The action head's output (B, H, A) -> absolute targets, given the raw state (B, S)."""
        return chunk * self.action_std + self.action_mean + self._origin(state)
