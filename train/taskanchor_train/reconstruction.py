"""Stage-1 auxiliary loss: reconstruct each camera image, coarsely, from its token grid.

A real VLA's encoder is pretrained on web-scale images and its features describe the whole
scene. Ours is trained from scratch by behaviour cloning, which alone would let it drop what
the present action does not need (a cue that is about to disappear, the mat a block came from)
- exactly what the adapter must later find in the memory. Reconstructing the image keeps it.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from taskanchor.backbone import BackboneConfig


class GridDecoder(nn.Module):
    """(B * V, grid^2, d_b) tokens -> (B * V, 3, 4 * grid, 4 * grid) image in [-0.5, 0.5]."""

    def __init__(self, config: BackboneConfig) -> None:
        super().__init__()
        self.grid = config.grid
        self.net = nn.Sequential(
            nn.ConvTranspose2d(config.d_b, 64, 4, 2, 1),
            nn.GELU(),
            nn.ConvTranspose2d(64, 32, 4, 2, 1),
            nn.GELU(),
            nn.Conv2d(32, 3, 3, 1, 1),
        )

    def forward(self, grid_tokens: torch.Tensor) -> torch.Tensor:
        n, _, d = grid_tokens.shape
        return self.net(grid_tokens.transpose(1, 2).reshape(n, d, self.grid, self.grid))


def reconstruction_loss(
    decoder: GridDecoder, X: torch.Tensor, images: torch.Tensor
) -> torch.Tensor:
    """X: (B, V * (1 + g^2), d_b) encoder output   images: (B, V, H, W, 3) uint8"""
    b, v = images.shape[:2]
    tokens = X.reshape(b * v, -1, X.shape[-1])[:, 1:]  # drop each view's global token
    prediction = decoder(tokens)
    target = images.flatten(0, 1).permute(0, 3, 1, 2).float() / 255.0 - 0.5
    target = F.adaptive_avg_pool2d(target, prediction.shape[-2:])
    return F.mse_loss(prediction, target)
