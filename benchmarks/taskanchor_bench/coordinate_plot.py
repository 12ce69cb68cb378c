"""One figure of predicted p_t against p*_t per task: the suite report's and the intervention's."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Trace:
    """One episode's coordinates at its replanning calls."""

    task: str
    seed: int
    steps: Sequence[int]
    targets: Sequence[float]  # p* = m / M
    predicted: Sequence[float]  # the adapter's p_t


def plot_traces(traces: Sequence[Trace], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = min(len(traces), 2)
    columns = (len(traces) + 1) // 2
    fig, axes = plt.subplots(
        rows, columns, figsize=(14, 2.75 * rows), dpi=100, sharey=True, squeeze=False
    )
    for ax in axes.flat[len(traces) :]:  # an odd count leaves one panel empty
        ax.axis("off")
    for ax, trace in zip(axes.flat, traces, strict=False):
        ax.step(trace.steps, trace.targets, where="post", label="p*")
        ax.plot(trace.steps, trace.predicted, "o-", markersize=3, label="p")
        ax.set_title(f"{trace.task} (seed {trace.seed})", fontsize=9)
        ax.set_xlabel("replanning step", fontsize=8)
        ax.set_ylim(-0.05, 1.05)
    axes.flat[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
