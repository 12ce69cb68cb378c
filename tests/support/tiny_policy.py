"""The policy's architecture at toy size (random weights, 8 x 8 cameras): millisecond forwards and
small bodies, for fuzzing and soaking the server. Its prompt holds any instruction within the
server's character limit, so the server's API document is exact for it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from taskanchor.adapter import AdapterConfig
from taskanchor.backbone import BackboneConfig
from taskanchor.policy import Variant, build_policy, save_checkpoint
from taskanchor.serving import ModelConfig, checkpoint_loader
from taskanchor.serving.service import PolicyLoader
from taskanchor.serving.validation import MAX_INSTRUCTION_CHARS

CAMERA = 8  # pixels per side
CAMERAS = ("main", "wrist")
STATE_DIM = 5


def save_tiny_checkpoint(
    directory: Path,
    state_dim: int = STATE_DIM,
    image_size: int = CAMERA,
    horizon: int = 4,
    replanning: int = 10,
    instructions: tuple[str, ...] = (),
    seed: int = 0,
) -> Path:
    """`horizon`: the chunk's length; `replanning`: the steps of a chunk executed before the next
    call (a robot loop executes 10 by default: a chunk of 20 for one); `instructions`: the ones
    its metadata lists (a policy set routes them to it)."""
    torch.manual_seed(seed)
    backbone = BackboneConfig(
        cameras=CAMERAS,
        image_size=image_size,
        state_dim=state_dim,
        channels=(8, 8),
        d_b=16,
        d_model=16,
        heads=2,
        fusion_layers=1,
        head_layers=1,
        horizon=horizon,
        flow_steps=2,
        max_text_len=4 * MAX_INSTRUCTION_CHARS + 32,  # at most 4 byte tokens a character, tags
    )
    adapter = AdapterConfig(
        d_b=16, layout=backbone.layout, width=16, depth=1, heads=2, history_grid=1, max_views=2
    )
    policy = build_policy(
        Variant.TASKANCHOR,
        backbone,
        adapter,
        trained=False,
        description="tiny test checkpoint",
        replanning=replanning,
        instructions=instructions,
    )
    save_checkpoint(policy, directory)
    return directory


def tiny_loader(checkpoint: Path, memory_path: str = "serving") -> PolicyLoader:
    model = ModelConfig(
        checkpoint=str(checkpoint), memory_path=memory_path, device="cpu", threads=1
    )
    return checkpoint_loader(model)


def tiny_observation(rng: np.random.Generator) -> dict[str, Any]:
    size = (CAMERA, CAMERA, 3)
    return {
        "images": {name: rng.integers(0, 256, size, dtype=np.uint8) for name in CAMERAS},
        "state": rng.standard_normal(STATE_DIM).astype(np.float32),
    }
