"""The flow-matching action-chunk head (the native action loss of pi0.5 and X-VLA).

The probability path is the rectified flow: with noise e ~ N(0, I) and tau ~ U(0, 1),
x_tau = (1 - tau) e + tau a, whose velocity is a - e. Sampling integrates
dx/dtau = v(x, tau) from x_0 = e with `flow_steps` Euler steps.

The network predicts the clean chunk a^, from which v = (a^ - x_tau) / (1 - tau): the same flow
as pi0's velocity target, but one fixed regression target at every tau, which learned faster
from a few demonstrations on a CPU budget (docs/experiments.md).

Each call integrates one noise draw per sample, as pi0.5 does.

With `visual_skip`, a `condition` (B, d) from each view's global token, which carries that
view's soft-argmax keypoints (encoder.py), is added to every query of the chunk: a direct path
from object positions to the actions that does not go through the fusion.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from taskanchor.backbone.config import BackboneConfig
from taskanchor.backbone.transformer import DecoderLayer


def time_embedding(tau: torch.Tensor, width: int) -> torch.Tensor:
    """Sinusoidal embedding of the flow time.   tau: (B,) in [0, 1]  ->  (B, width)"""
    half = width // 2
    freq = torch.exp(
        -math.log(1000.0) * torch.arange(half, device=tau.device, dtype=tau.dtype) / half
    )
    angle = tau[:, None] * 1000.0 * freq
    return torch.cat((angle.sin(), angle.cos()), dim=-1)


class FlowMatchingHead(nn.Module):
    def __init__(self, config: BackboneConfig) -> None:
        super().__init__()
        d = config.d_model
        self.config = config
        self.action_proj = nn.Linear(config.action_dim, d)
        self.position = nn.Parameter(torch.randn(config.horizon, d) * 0.02)
        self.time_mlp = nn.Sequential(nn.Linear(d, d), nn.GELU(), nn.Linear(d, d))
        self.layers = nn.ModuleList(
            DecoderLayer(d, config.heads, config.dropout) for _ in range(config.head_layers)
        )
        self.norm = nn.LayerNorm(d)
        self.out = nn.Linear(d, config.action_dim)
        views = len(config.cameras)
        self.visual_skip = nn.Linear(views * config.d_b, d) if config.visual_skip else None

    def condition(self, X: torch.Tensor) -> torch.Tensor | None:
        """X: (B, T, d_b) visual tokens  ->  (B, d) from the views' global tokens, or None."""
        if self.visual_skip is None:
            return None
        per_view = X.reshape(X.shape[0], len(self.config.cameras), -1, X.shape[-1])
        return self.visual_skip(per_view[:, :, 0].flatten(1))  # token 0 of a view: its global one

    def velocity(self, output: torch.Tensor, x: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        """The velocity at x_tau (B, H, A) from the network's clean-chunk output there."""
        return (output - x) / (1 - tau)[:, None, None]

    def network(
        self,
        x: torch.Tensor,
        tau: torch.Tensor,
        context: torch.Tensor,
        context_mask: torch.Tensor,
        condition: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """The network: the clean chunk a^ (B, H, A) from x_tau."""
        t = self.time_mlp(time_embedding(tau, self.position.shape[-1]))[:, None]
        h = self.action_proj(x) + self.position + t
        if condition is not None:
            h = h + condition[:, None]
        for layer in self.layers:
            h = layer(h, context, context_mask)
        return self.out(self.norm(h))

    def loss(
        self,
        actions: torch.Tensor,
        context: torch.Tensor,
        context_mask: torch.Tensor,
        generator: torch.Generator | None = None,
        samples: int = 1,
        condition: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Flow-matching loss of normalized action chunks (B, H, A), averaged over `samples`
        (noise, tau) draws per chunk. The encoder and fusion run once for all draws, so a
        lower-variance gradient costs less than its share (4 draws: +42 % per step here)."""
        if samples < 1:
            raise ValueError(f"samples must be >= 1, got {samples}")
        if samples > 1:
            actions = actions.repeat_interleave(samples, dim=0)  # (B * samples, H, A)
            context = context.repeat_interleave(samples, dim=0)
            context_mask = context_mask.repeat_interleave(samples, dim=0)
            condition = _repeat(condition, samples)
        noise = torch.randn(actions.shape, generator=generator, device=actions.device)
        tau = torch.rand(actions.shape[0], generator=generator, device=actions.device)
        return self.errors(actions, noise, tau, context, context_mask, condition).mean()

    def errors(
        self,
        actions: torch.Tensor,
        noise: torch.Tensor,
        tau: torch.Tensor,
        context: torch.Tensor,
        context_mask: torch.Tensor,
        condition: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Flow-matching error of each chunk (B,) at given draws, noise (B, H, A) and tau (B,):
        a paired comparison of two contexts needs the same draws under both."""
        x = (1 - tau[:, None, None]) * noise + tau[:, None, None] * actions
        output = self.network(x, tau, context, context_mask, condition)
        return (output - actions).pow(2).flatten(1).mean(dim=1)

    def sample(
        self,
        noise: torch.Tensor,
        context: torch.Tensor,
        context_mask: torch.Tensor,
        condition: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Integrate each sample's noise draw (B, H, A) to its chunk (B, H, A)."""
        steps = self.config.flow_steps
        x = noise
        for i in range(steps):
            tau = torch.full((x.shape[0],), i / steps, device=x.device, dtype=x.dtype)
            output = self.network(x, tau, context, context_mask, condition)
            x = x + self.velocity(output, x, tau) / steps
        return x


def _repeat(condition: torch.Tensor | None, times: int) -> torch.Tensor | None:
    return None if condition is None else condition.repeat_interleave(times, dim=0)
