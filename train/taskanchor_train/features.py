"""The frozen visual encoder's features of every kept frame, computed once for stage 2."""

from __future__ import annotations

import numpy as np
import torch
from tqdm import tqdm

from taskanchor.backbone import Backbone


@torch.inference_mode()
def encode_all(
    backbone: Backbone, images: np.ndarray, batch_size: int = 256, progress: bool = True
) -> torch.Tensor:
    """images: (N, V, H, W, 3) uint8  ->  X: (N, T, d_b) float16 (half the memory; exact enough
    for features that are cast back to float32 per batch)."""
    backbone.eval()
    out = torch.empty((len(images), backbone.layout.num_tokens, backbone.d_b), dtype=torch.float16)
    for start in tqdm(
        range(0, len(images), batch_size), desc="encode frames", disable=not progress
    ):
        chunk = torch.from_numpy(images[start : start + batch_size])
        out[start : start + len(chunk)] = backbone.encode_images(chunk).to(torch.float16)
    return out
