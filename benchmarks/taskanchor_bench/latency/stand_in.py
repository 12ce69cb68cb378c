"""The "base policy" at the paper's shapes: the part of a VLA after its visual encoder that we have.

We have neither pi0.5 nor X-VLA, so the base at their shapes is a stand-in: our small VLA's
fusion transformer and flow-matching action head (`taskanchor.backbone`), with the fusion's
visual input projection widened to take the paper's d_b-wide tokens and its position table
lengthened to the paper's token count. It consumes exactly what the adapter hands a real VLA,
X~ (B, T, d_b) and the prompt, but it is a tiny fraction of a real VLA's cost, so the overhead
in % against it says nothing about the paper's +3.4 %; the adapter's own milliseconds do.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from taskanchor.backbone import BackboneConfig, SmallVLA


class StandInBase(nn.Module):
    """X: (B, T, d_b) visual tokens, prompts, state (B, state_dim), noise (B, H, A) -> actions"""

    def __init__(self, d_b: int, num_tokens: int, backbone: BackboneConfig) -> None:
        super().__init__()
        self.backbone_config = backbone
        self.vla = SmallVLA(backbone)
        width = backbone.d_model
        # The fusion's own input layers, resized to the paper's tokens; the rest is unchanged.
        self.vla.fusion.visual_proj = nn.Linear(d_b, width)
        self.vla.fusion.visual_position = nn.Parameter(torch.randn(num_tokens, width) * 0.02)

    def forward(
        self, X: torch.Tensor, prompts: Sequence[str], state: torch.Tensor, noise: torch.Tensor
    ) -> torch.Tensor:
        return self.vla.sample_actions(X, prompts, state, noise)

    def describe(self) -> str:
        c = self.backbone_config
        return (
            f"our small VLA's fusion transformer ({c.fusion_layers} layers, width {c.d_model}) "
            f"and flow-matching head ({c.head_layers} layers, {c.flow_steps} Euler steps, horizon "
            f"{c.horizon}), its visual input projection widened to the paper's d_b"
        )
