"""The paper-size adapter at a backbone's shapes (`preset("pi05")`, `preset("xvla")`), random
weights, and random current tokens X_t of that backbone."""

from __future__ import annotations

import torch
from torch import nn

from taskanchor.adapter import TaskAnchorAdapter, preset


def paper_adapter(name: str, device: torch.device, seed: int = 0) -> TaskAnchorAdapter:
    """The paper-size adapter in eval mode (dropout off, as in serving)."""
    torch.manual_seed(seed)
    adapter = TaskAnchorAdapter(preset(name))
    # P_out starts at zero (dX = 0); random weights make the path-agreement check cover dX too.
    nn.init.normal_(adapter.P_out.weight, std=0.02)
    return adapter.to(device).eval()


def random_tokens(adapter: TaskAnchorAdapter, generator: torch.Generator) -> torch.Tensor:
    """One observation's visual tokens X_t: (1, T, d_b)."""
    config = adapter.config
    X = torch.randn((1, config.layout.num_tokens, config.d_b), generator=generator)
    return X.to(adapter.P_in.weight.device)
