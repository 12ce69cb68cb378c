"""A PNG per episode: the predicted task-state coordinate p_t against the ground truth p*_t."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display

import matplotlib.pyplot as plt

from taskanchor_sim.evaluation.episode import EpisodeOutcome


def plot_coordinates(outcome: EpisodeOutcome, path: Path, title: str) -> None:
    ticks = [c.tick for c in outcome.calls]
    fig, ax = plt.subplots(figsize=(6, 3), dpi=100)
    ax.step(ticks, [c.target for c in outcome.calls], where="post", label="p* (ground truth)")
    predicted = [c.coordinate for c in outcome.calls]
    if any(p is not None for p in predicted):
        ax.plot(ticks, predicted, "o-", markersize=3, label="p (predicted)")
    ax.set_xlabel("control step")
    ax.set_ylabel("task-state coordinate")
    ax.set_ylim(-0.05, 1.05)
    r = outcome.result
    ax.set_title(f"{title}  ({'success' if r.success else r.failure or 'not done'})", fontsize=9)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
