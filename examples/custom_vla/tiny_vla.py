"""A VLA of your own behind the TaskAnchor server: the smallest backbone that implements
`taskanchor.backbone.Backbone`, to copy from.

    PYTHONPATH=examples/custom_vla taskanchor serve --policy tiny_vla:build

It sees one 32 x 32 camera ("front") as a 4 x 4 grid of 64-wide tokens, reads the task
coordinate from the prompt the adapter writes (`<coords>0.40</coords><task>...</task>`), and
returns chunks of 16 actions of 3 dimensions. A real wrapper would call its VLA's own vision
tower in `encode_images` and its own fusion and action head in `sample_actions`.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from taskanchor.adapter import VisualLayout
from taskanchor.adapter.prompt import parse_prompt
from taskanchor.backbone import BackboneSpec

PATCH = 8


class TinyVLA(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.spec = BackboneSpec(
            cameras=("front",), image_size=32, state_dim=3, action_dim=3, horizon=16
        )
        self.layout = VisualLayout(num_views=1, grid=32 // PATCH, global_token=False)
        self.d_b = 64
        self.patches = nn.Conv2d(3, self.d_b, kernel_size=PATCH, stride=PATCH)
        inputs = self.d_b + self.spec.state_dim + 1  # pooled tokens, state, coordinate
        self.head = nn.Linear(inputs, self.spec.horizon * self.spec.action_dim)

    def check_prompt(self, prompt: str) -> None:
        parse_prompt(prompt)  # raises ValueError on a prompt it cannot read

    def encode_images(self, images: torch.Tensor) -> torch.Tensor:
        """images: (B, 1, 32, 32, 3) uint8  ->  X: (B, 16, 64)"""
        pixels = images[:, 0].permute(0, 3, 1, 2).float() / 255.0  # (B, 3, 32, 32)
        return self.patches(pixels).flatten(2).transpose(1, 2)

    def sample_actions(
        self, X: torch.Tensor, prompts: Sequence[str], state: torch.Tensor, noise: torch.Tensor
    ) -> torch.Tensor:
        """X: (B, 16, 64) the adapter's corrected tokens, state (B, 3), noise (B, 16, 3)"""
        p = [parse_prompt(text).coordinate for text in prompts]
        coordinate = torch.tensor([[0.0 if c is None else c] for c in p], device=X.device)
        features = torch.cat([X.mean(dim=1), state, coordinate], dim=1)
        chunk = self.head(features).view(-1, self.spec.horizon, self.spec.action_dim)
        return chunk + 0.01 * noise  # a sampler would start from the noise; this one nudges

    def action_loss(
        self,
        X: torch.Tensor,
        prompts: Sequence[str],
        state: torch.Tensor,
        actions: torch.Tensor,
        generator: torch.Generator | None = None,
        samples: int = 1,
    ) -> torch.Tensor:
        """A plain regression: this head samples nothing, so `generator` and `samples` go unused."""
        noise = torch.zeros_like(actions)
        return (self.sample_actions(X, prompts, state, noise) - actions).pow(2).mean()


def build() -> TinyVLA:
    """The factory `--policy tiny_vla:build` calls: a backbone with its weights loaded."""
    torch.manual_seed(0)
    return TinyVLA().eval()
