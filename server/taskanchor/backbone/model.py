"""The small reactive VLA: visual encoder -> fusion transformer -> flow-matching action head.

Without the adapter it is the reactive baseline: the action depends only on the present
observation and the prompt. The adapter plugs in between `encode_images` and the fusion.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from taskanchor.backbone.action_head import FlowMatchingHead
from taskanchor.backbone.config import BackboneConfig
from taskanchor.backbone.encoder import VisualEncoder
from taskanchor.backbone.fusion import FusionTransformer
from taskanchor.backbone.interface import BackboneSpec
from taskanchor.backbone.tokenizer import Tokenizer

RELATIVE_ACTION_DIMS = 4  # x, y, z, yaw relative to the gripper's pose; grip absolute


class SmallVLA(nn.Module):
    def __init__(self, config: BackboneConfig) -> None:
        super().__init__()
        self.config = config
        self.layout = config.layout
        self.d_b = config.d_b
        self.encoder = VisualEncoder(config)
        self.tokenizer = Tokenizer(config.vocabulary)
        self.fusion = FusionTransformer(config, self.tokenizer.vocab_size)
        self.action_head = FlowMatchingHead(config)
        self.spec = BackboneSpec(
            config.cameras,
            config.image_size,
            config.state_dim,
            config.action_dim,
            config.horizon,
            RELATIVE_ACTION_DIMS,
        )

    def check_prompt(self, prompt: str) -> None:
        self.tokenizer.encode([prompt], self.config.max_text_len)

    def encode_images(self, images: torch.Tensor) -> torch.Tensor:
        """images: (B, V, H, W, 3) uint8  ->  X: (B, T, d_b)"""
        return self.encoder(images)

    def context(
        self, X: torch.Tensor, prompts: Sequence[str], state: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        ids, mask = self.tokenizer.encode(prompts, self.config.max_text_len, device=X.device)
        return self.fusion(X, ids, mask, state)

    def sample_actions(
        self, X: torch.Tensor, prompts: Sequence[str], state: torch.Tensor, noise: torch.Tensor
    ) -> torch.Tensor:
        context, mask = self.context(X, prompts, state)
        return self.action_head.sample(noise, context, mask, self.action_head.condition(X))

    def action_loss(
        self,
        X: torch.Tensor,
        prompts: Sequence[str],
        state: torch.Tensor,
        actions: torch.Tensor,
        generator: torch.Generator | None = None,
        samples: int = 1,
    ) -> torch.Tensor:
        context, mask = self.context(X, prompts, state)
        condition = self.action_head.condition(X)
        return self.action_head.loss(actions, context, mask, generator, samples, condition)

    def action_errors(
        self,
        X: torch.Tensor,
        prompts: Sequence[str],
        state: torch.Tensor,
        actions: torch.Tensor,
        noise: torch.Tensor,
        tau: torch.Tensor,
    ) -> torch.Tensor:
        """The flow-matching error of each chunk (B,) at the given draws (action_head.errors)."""
        context, mask = self.context(X, prompts, state)
        condition = self.action_head.condition(X)
        return self.action_head.errors(actions, noise, tau, context, mask, condition)
