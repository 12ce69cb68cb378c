"""The fusion module: visual tokens, prompt tokens and proprioception in one transformer."""

from __future__ import annotations

import torch
from torch import nn

from taskanchor.backbone.config import BackboneConfig
from taskanchor.backbone.transformer import EncoderLayer


class FusionTransformer(nn.Module):
    def __init__(self, config: BackboneConfig, vocab_size: int) -> None:
        super().__init__()
        d = config.d_model
        layout = config.layout
        self.visual_proj = nn.Linear(config.d_b, d)
        self.visual_position = nn.Parameter(torch.randn(layout.num_tokens, d) * 0.02)
        self.text_embedding = nn.Embedding(vocab_size, d)
        self.text_position = nn.Parameter(torch.randn(config.max_text_len, d) * 0.02)
        self.state_proj = nn.Linear(config.state_dim, d)
        self.layers = nn.ModuleList(
            EncoderLayer(d, config.heads, config.dropout) for _ in range(config.fusion_layers)
        )
        self.norm = nn.LayerNorm(d)

    def forward(
        self, X: torch.Tensor, text_ids: torch.Tensor, text_mask: torch.Tensor, state: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """X: (B, T, d_b)   text_ids, text_mask: (B, L)   state: (B, S) normalized
        -> context (B, T + L + 1, d_model), context_mask (B, T + L + 1)"""
        visual = self.visual_proj(X) + self.visual_position
        text = self.text_embedding(text_ids) + self.text_position[: text_ids.shape[1]]
        proprio = self.state_proj(state)[:, None]
        x = torch.cat((visual, text, proprio), dim=1)
        ones = torch.ones(X.shape[0], X.shape[1], dtype=torch.bool, device=X.device)
        mask = torch.cat((ones, text_mask, ones[:, :1]), dim=1)
        for layer in self.layers:
            x = layer(x, mask)
        return self.norm(x), mask
