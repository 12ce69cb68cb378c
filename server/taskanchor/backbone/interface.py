"""What the policy needs from a VLA backbone. The small VLA here implements it; a wrapper around
a lab's own VLA (pi05, xvla, ...) implements the same members and is served with
`taskanchor serve --policy module:factory` (docs/bring-your-own-vla.md)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import torch

from taskanchor.adapter import VisualLayout


@dataclass(frozen=True)
class BackboneSpec:
    """What a backbone reads and writes; the policy's metadata and normalisation follow it."""

    cameras: tuple[str, ...]  # view order of `encode_images`'s input
    image_size: int  # square uint8 RGB images per camera
    state_dim: int
    action_dim: int
    horizon: int  # actions per chunk
    relative_action_dims: int = 0  # the first k action dims are predicted relative to state[:k]

    def __post_init__(self) -> None:
        if not self.cameras or min(self.image_size, self.state_dim, self.action_dim) < 1:
            raise ValueError(f"a backbone needs cameras and positive sizes, got {self}")
        if self.horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {self.horizon}")


class Backbone(Protocol):
    layout: VisualLayout  # how `encode_images` lays out its tokens
    d_b: int  # visual token width
    spec: BackboneSpec

    def check_prompt(self, prompt: str) -> None:
        """Raise ValueError if the model cannot read this prompt (e.g. too long)."""
        ...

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
        samples: int = 1,
    ) -> torch.Tensor:
        """The backbone's native action loss for normalized action chunks (B, H, A), from
        `generator`'s draws (`samples` of them per chunk, for a sampling loss such as flow
        matching); what stage 2 trains the adapter with."""
        ...
