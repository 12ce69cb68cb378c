"""What the policy needs from a VLA backbone. The small VLA here implements it; a wrapper around
LeRobot's pi05 or xvla would implement the same four members."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import torch

from taskanchor.adapter import VisualLayout


class Backbone(Protocol):
    layout: VisualLayout  # how `encode_images` lays out its tokens
    d_b: int  # visual token width

    def encode_images(self, images: torch.Tensor) -> torch.Tensor:
        """images: (B, V, H, W, 3) uint8 in camera order  ->  X: (B, T, d_b)"""
        ...

    def sample_actions(
        self, X: torch.Tensor, prompts: Sequence[str], state: torch.Tensor, noise: torch.Tensor
    ) -> torch.Tensor:
        """Action chunk from (visual tokens, prompt text, normalized state (B, S)) and the
        sampler's noise (B, H, A)  ->  normalized actions (B, H, A)"""
        ...

    def action_loss(
        self,
        X: torch.Tensor,
        prompts: Sequence[str],
        state: torch.Tensor,
        actions: torch.Tensor,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """The backbone's native action loss for normalized action chunks (B, H, A)."""
        ...
