"""The visual encoder: each camera view -> 1 global token + a grid x grid map of tokens.

A small CNN over the image and two coordinate channels (CoordConv, so features know where they
are). The grid tokens are the last feature map plus a learned position embedding. The global
token summarises the view from the pooled last map and the soft-argmax keypoints of the finer
map before it (per channel, the expected image position of its activation), which carry object
positions to well under a grid cell.
"""

from __future__ import annotations

import itertools

import torch
from torch import nn

from taskanchor.backbone.config import BackboneConfig


def _stage(c_in: int, c_out: int, kernel: int, stride: int, padding: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, kernel, stride, padding), nn.GroupNorm(8, c_out), nn.GELU()
    )


def _coordinates(height: int, width: int, like: torch.Tensor) -> torch.Tensor:
    """(2, H, W) pixel-centre coordinates in [-1, 1]: x then y."""
    ys = torch.linspace(-1, 1, height, device=like.device, dtype=like.dtype)
    xs = torch.linspace(-1, 1, width, device=like.device, dtype=like.dtype)
    grid_y, grid_x = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack((grid_x, grid_y))


def soft_argmax(features: torch.Tensor) -> torch.Tensor:
    """Expected (x, y) of each channel's spatial softmax.   (N, C, H, W) -> (N, 2C)"""
    n, c, h, w = features.shape
    weights = features.flatten(2).softmax(dim=-1)  # (N, C, H*W)
    coords = _coordinates(h, w, features).flatten(1)  # (2, H*W)
    return torch.einsum("ncp,kp->nck", weights, coords).reshape(n, 2 * c)


class VisualEncoder(nn.Module):
    def __init__(self, config: BackboneConfig) -> None:
        super().__init__()
        c = config.channels
        self.stem = _stage(3 + 2, c[0], config.patch, config.patch, 0)
        self.stages = nn.ModuleList(_stage(a, b, 3, 2, 1) for a, b in itertools.pairwise(c))
        self.head = nn.Sequential(_stage(c[-1], c[-1], 3, 1, 1), nn.Conv2d(c[-1], config.d_b, 1))
        keypoint_channels = c[-2] if len(c) > 1 else c[0]
        self.grid_position = nn.Parameter(torch.randn(config.grid * config.grid, config.d_b) * 0.02)
        self.global_proj = nn.Sequential(
            nn.Linear(config.d_b + 2 * keypoint_channels, config.d_b),
            nn.GELU(),
            nn.Linear(config.d_b, config.d_b),
        )

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """images: (B, V, H, W, 3) uint8  ->  X: (B, V * (1 + grid^2), d_b)"""
        b, v = images.shape[:2]
        x = images.flatten(0, 1).permute(0, 3, 1, 2).float() / 255.0 - 0.5  # (B*V, 3, H, W)
        coords = _coordinates(x.shape[2], x.shape[3], x).expand(x.shape[0], -1, -1, -1)
        x = self.stem(torch.cat((x, coords), dim=1))
        finer = x
        for stage in self.stages:
            finer, x = x, stage(x)
        grid = self.head(x).flatten(2).transpose(1, 2) + self.grid_position  # (B*V, g^2, d_b)
        summary = torch.cat((grid.mean(dim=1), soft_argmax(finer)), dim=-1)
        global_token = self.global_proj(summary)[:, None]  # (B*V, 1, d_b)
        tokens = torch.cat((global_token, grid), dim=1)
        return tokens.reshape(b, v * tokens.shape[1], -1)
