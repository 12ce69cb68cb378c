"""The milestone counter (docs/method.md section 2): the task-state coordinate as a count.

    W_i = [F_{i-2} ; F_{i-1} ; F_i]             frames of calls i-2 .. i (calls = 3), each every
                                                view's grid compressed by Phi: (V * S, d_b)
    fired_i = sigmoid(f((W_i - mean) / std)) > 1/2      f: Linear - GELU - Dropout - Linear
    c_i = c_{i-1} + fired_i,   c_0 = 0                  nothing fires at an episode's first call
    p_i = min(c_i, M - 1) / M

The coordinate head regresses p from the memory's soft evidence, and a failed grasp looks enough
like a lift to move it; a count moves by whole milestones or not at all. Frames before the
first call's are its own (the oldest frame repeated), in serving and in training alike.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from taskanchor.adapter.config import CounterConfig
from taskanchor.adapter.memory import CounterState


class MilestoneCounter(nn.Module):
    def __init__(self, config: CounterConfig, frame_numel: int) -> None:
        super().__init__()
        self.config = config
        n = config.calls * frame_numel
        # Standardisation of the window, set from the fitting data when the counter is fitted.
        self.register_buffer("mean", torch.zeros(n))
        self.register_buffer("std", torch.ones(n))
        self.net = nn.Sequential(
            nn.Linear(n, config.hidden),
            nn.GELU(),
            nn.Dropout(config.dropout),
            nn.Linear(config.hidden, 1),
        )

    def logits(self, windows: torch.Tensor) -> torch.Tensor:
        """windows: (B, calls, V * S, d_b)  ->  (B,) the logit that a milestone was reached"""
        z = (windows.flatten(1).to(self.mean.dtype) - self.mean) / self.std
        return self.net(z).squeeze(-1)

    def advance(self, states: Sequence[CounterState], frames: torch.Tensor) -> list[CounterState]:
        """Each session's state after one more call.   frames: (B, V * S, d_b) this call's"""
        calls = self.config.calls
        windows = [state.window(frame, calls) for state, frame in zip(states, frames, strict=True)]
        ready = [i for i, w in enumerate(windows) if w is not None]
        fired = [False] * len(states)
        if ready:
            logits = self.logits(torch.stack([windows[i] for i in ready]))
            for i, logit in zip(ready, logits.tolist(), strict=True):
                fired[i] = logit > 0.0
        return [
            state.advanced(frame, hit, calls)
            for state, frame, hit in zip(states, frames, fired, strict=True)
        ]

    def coordinate(self, count: int) -> float:
        """p = min(c, M - 1) / M: the last milestone ends the episode, so it is never prompted."""
        m = self.config.milestones
        return min(count, m - 1) / m

    def episode_windows(self, frames: torch.Tensor) -> torch.Tensor:
        """Every window of one episode, as serving builds them call after call.

        frames: (K, V * S, d_b) calls 0 .. K-1  ->  (K - 1, calls, V * S, d_b) for calls 1 .. K-1
        """
        calls = self.config.calls
        i = torch.arange(1, len(frames), device=frames.device)[:, None]
        index = (i + torch.arange(1 - calls, 1, device=frames.device)).clamp(min=0)
        return frames[index]
