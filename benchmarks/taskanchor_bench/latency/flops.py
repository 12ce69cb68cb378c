"""The adapter's FLOPs per call, counted from its configuration (the formula is `FORMULA`).

The serving path's count does not depend on the history length; the reference path's grows
linearly with it. `torch.utils.flop_counter.FlopCounterMode` counts the same products, so
`counted_flops` is an independent check of the formula.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch.utils.flop_counter import FlopCounterMode

from taskanchor.adapter import AdapterConfig

FORMULA = """\
Only matrix products count, 2 m k n per (m x k) @ (k x n) product; element-wise work, layer
norms, RoPE, the sigmoid and the gradient norms are left out. With T current tokens,
Z = T + 1 query-stream tokens, width w, depth L, heads h of size d (h d = w), MLP ratio r,
S tokens per memory frame and F past frames (N = F S memory tokens):

  current    P_in 2 T d_b w + L [W_Q, W_O 4 Z w^2 + readout 4 Z w d + MLP 4 r Z w^2]
             + P_out 2 T w d_b + coordinate head 2 w
  serving    + the new frame's terms:  P_in 2 S d_b w + L [W_K, W_V 4 S w^2 + sums 8 S w d]
  reference  + the whole bank instead: P_in 2 N d_b w + L [W_K, W_V 4 N w^2 + sums 8 N w d]"""


def current_flops(config: AdapterConfig) -> dict[str, int]:
    """The part of a step that reads the current tokens, by component."""
    t = config.layout.num_tokens
    z, w, d, r, layers = t + 1, config.width, config.head_dim, config.mlp_ratio, config.depth
    return {
        "P_in (current tokens)": 2 * t * config.d_b * w,
        "blocks: W_Q, W_O": layers * 4 * z * w * w,
        "blocks: fast-weight readout": layers * 4 * z * w * d,
        "blocks: MLP": layers * 4 * r * z * w * w,
        "P_out": 2 * t * w * config.d_b,
        "coordinate head": 2 * w,
    }


def memory_flops(config: AdapterConfig, tokens: int) -> dict[str, int]:
    """Projections and gradient sums of `tokens` memory tokens."""
    w, d, layers = config.width, config.head_dim, config.depth
    return {
        "P_in (memory tokens)": 2 * tokens * config.d_b * w,
        "blocks: memory W_K, W_V": layers * 4 * tokens * w * w,
        "blocks: gradient sums": layers * 8 * tokens * w * d,
    }


def serving_step_flops(config: AdapterConfig) -> dict[str, int]:
    """One serving-path step (B = 1): the current tokens plus the new frame's terms."""
    return {**current_flops(config), **memory_flops(config, config.tokens_per_frame)}


def reference_step_flops(config: AdapterConfig, frames: int) -> dict[str, int]:
    """One reference-path step (B = 1) over a bank of `frames` past frames."""
    return {**current_flops(config), **memory_flops(config, frames * config.tokens_per_frame)}


def counted_flops(fn: Callable[[], object]) -> int:
    """The FLOPs torch's flop counter sees in one call of `fn`.

    Under no_grad, not inference_mode: the counter's module tracker needs autograd views.
    """
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        fn()
    return int(counter.get_total_flops())
