"""Rotary position embedding over the memory frames' absolute index.

Every token of memory frame i is rotated by angle i * theta_k. The index is absolute (frames
since the episode started), never an age relative to "now": a frame's keys then never change
once written, which is what lets the serving path keep running sums (docs/method.md section 2).
"""

from __future__ import annotations

import torch


def rope_frequencies(head_dim: int, base: float, device=None, dtype=None) -> torch.Tensor:
    """theta_k = base^(-2k / head_dim), k = 0 .. head_dim/2 - 1.  -> (head_dim/2,)"""
    k = torch.arange(head_dim // 2, device=device, dtype=torch.float64)
    return (base ** (-2.0 * k / head_dim)).to(dtype or torch.get_default_dtype())


def apply_rope(x: torch.Tensor, position: torch.Tensor, base: float) -> torch.Tensor:
    """Rotate pairs (x_k, x_{k + d/2}) of every head by position * theta_k.

    x: (B, H, N, d)   position: (B, N) absolute frame index of each token  ->  (B, H, N, d)
    """
    d = x.shape[-1]
    theta = rope_frequencies(d, base, device=x.device, dtype=x.dtype)  # (d/2,)
    angle = position.to(x.dtype)[:, None, :, None] * theta  # (B, 1, N, d/2)
    cos, sin = angle.cos(), angle.sin()
    x1, x2 = x[..., : d // 2], x[..., d // 2 :]
    return torch.cat((x1 * cos - x2 * sin, x1 * sin + x2 * cos), dim=-1)
