"""The visual encoder: each camera view -> 1 global token + a grid x grid map of tokens."""

from __future__ import annotations

import itertools

import torch
from torch import nn

from taskanchor.backbone.config import BackboneConfig


def _stage(c_in: int, c_out: int, kernel: int, stride: int, padding: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, kernel, stride, padding), nn.GroupNorm(8, c_out), nn.GELU()
    )


class VisualEncoder(nn.Module):
    def __init__(self, config: BackboneConfig) -> None:
        super().__init__()
        c = config.channels
        layers = [_stage(3, c[0], config.patch, config.patch, 0)]
        layers += [_stage(a, b, 3, 2, 1) for a, b in itertools.pairwise(c)]
        layers += [_stage(c[-1], c[-1], 3, 1, 1), nn.Conv2d(c[-1], config.d_b, 1)]
        self.cnn = nn.Sequential(*layers)
        self.grid_position = nn.Parameter(torch.randn(config.grid * config.grid, config.d_b) * 0.02)
        self.global_proj = nn.Linear(config.d_b, config.d_b)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """images: (B, V, H, W, 3) uint8  ->  X: (B, V * (1 + grid^2), d_b)"""
        b, v = images.shape[:2]
        x = images.flatten(0, 1).permute(0, 3, 1, 2).float() / 255.0 - 0.5  # (B*V, 3, H, W)
        grid = self.cnn(x).flatten(2).transpose(1, 2) + self.grid_position  # (B*V, g^2, d_b)
        global_token = self.global_proj(grid.mean(dim=1, keepdim=True))  # (B*V, 1, d_b)
        tokens = torch.cat((global_token, grid), dim=1)
        return tokens.reshape(b, v * tokens.shape[1], -1)
