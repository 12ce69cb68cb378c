"""The coordinate contrast: make the chunk depend on the coordinate where only it tells the chunk.

Teacher forcing alone lets the fused policy ignore the prompt's digits wherever the images and the
memory residual already tell the chunk, and then it also ignores them at the few calls where only
the coordinate does: CuedMatching's call at step 50 sees the frame of step 60, and the default
policy moves there although its coordinate is right (benchmarks/results/suite-notes.md). The
contrast asks that the expert's chunk be explained better under its own coordinate p* = m / M
than under a neighbouring milestone's, p' = (m - 1) / M or (m + 1) / M, by a margin:

    L_contrast = mean( relu(margin + e(a | p*) - e(a | p')) )

where e is the flow-matching error of the chunk a, with the same noise and tau under both prompts.
Measured on the suite (suite-notes.md, session 18) it makes the chunk follow the coordinate, but
not toward the other stage's chunk, and the closed loop gets worse; so it is off by default.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F

from taskanchor.backbone.model import SmallVLA
from taskanchor.training.data import DemoData


def milestone_counts(data: DemoData) -> np.ndarray:
    """(tasks,) int64: each task's M, read off the frames with m > 0 (p* = m / M); 1 for a task
    with no such frame, which then has no neighbouring milestone."""
    counts = np.ones(len(data.instructions), np.int64)
    task = data.episode_task[data.episode_of(np.arange(data.num_frames))]
    later = data.milestone > 0
    for t in np.unique(task[later]):
        rows = later & (task == t)
        counts[t] = int(np.round(np.max(data.milestone[rows] / data.coordinate[rows])))
    return counts


def neighbour_coordinates(
    data: DemoData, frames: np.ndarray, counts: np.ndarray, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """(B,) float32 p' of the previous or the next milestone (drawn at random where both lie in
    0 .. M - 1), and (B,) bool: whether the frame's task has a neighbouring milestone at all."""
    m = data.milestone[frames]
    big_m = counts[data.episode_task[data.episode_of(frames)]]
    step = np.where(rng.random(len(frames)) < 0.5, -1, 1)
    step = np.where(m == 0, 1, np.where(m >= big_m - 1, -1, step))
    other = np.clip(m + step, 0, big_m - 1)
    return (other / big_m).astype(np.float32), big_m > 1


def contrast_losses(
    backbone: SmallVLA,
    X: torch.Tensor,
    prompts: Sequence[str],
    neighbour_prompts: Sequence[str],
    state: torch.Tensor,
    chunk: torch.Tensor,
    valid: torch.Tensor,
    margin: float,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(L_act, L_contrast) for normalized chunks (B, H, A) under the true prompts and the
    neighbours' (one batch of 2B, the same draws for both halves); `valid` (B,) bool masks the
    samples with no neighbour out of L_contrast."""
    b = len(prompts)
    noise = torch.randn(chunk.shape, generator=generator, device=chunk.device)
    tau = torch.rand(b, generator=generator, device=chunk.device)
    errors = backbone.action_errors(
        torch.cat([X, X]),
        [*prompts, *neighbour_prompts],
        torch.cat([state, state]),
        torch.cat([chunk, chunk]),
        torch.cat([noise, noise]),
        torch.cat([tau, tau]),
    )
    true, neighbour = errors[:b], errors[b:]
    hinge = F.relu(margin + true - neighbour) * valid
    return true.mean(), hinge.sum() / valid.sum().clamp(min=1)
