"""The run's two figures: adapter latency vs history length, and latency by transport."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only; no display on a server or in CI

import matplotlib.pyplot as plt


def history_plot(sweeps: dict[str, list[dict[str, Any]]], path: Path) -> None:
    """p50 per call vs past frames, serving and reference path, one colour per preset."""
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for (name, rows), colour in zip(sweeps.items(), ("tab:blue", "tab:orange"), strict=False):
        frames = [row["frames"] for row in rows]
        ax.plot(frames, [r["serving_p50_ms"] for r in rows], "o-", color=colour,
                label=f"{name} serving (running sums)")  # fmt: skip
        ax.plot(frames, [r["reference_p50_ms"] for r in rows], "s--", color=colour,
                label=f"{name} reference (recompute)")  # fmt: skip
    ax.set_xscale("symlog", linthresh=10)  # 0 frames (the first step) stays on the axis
    ax.set_yscale("log")
    ax.set_xlabel("past frames in memory")
    ax.set_ylabel("adapter step, p50 (ms)")
    ax.set_title("Adapter latency vs history length")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def transports_plot(section: dict[str, Any], path: Path) -> None:
    """Per transport (p50): the round trip, the stub server's round trip and the echo floor,
    beside the in-process call; log scale, the floor being ~100x below the model."""
    names = list(section["transports"])
    rows = [section["transports"][n] for n in names]
    in_process = section["in_process"]["p50_ms"]
    x = range(len(names))
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    bars = (("p50_ms", "round trip"), ("stub_p50_ms", "stub server"), ("echo_p50_ms", "echo"))
    for offset, (key, label) in zip((-0.27, 0.0, 0.27), bars, strict=True):
        ax.bar([i + offset for i in x], [r[key] for r in rows], 0.27, label=label)
    ax.axhline(in_process, color="black", linestyle=":", label="in-process call")
    ax.set_yscale("log")
    ax.set_xticks(list(x), [n.replace("_", " ") for n in names])
    ax.set_ylabel("p50 per act call (ms)")
    ax.set_title("Latency by transport (default policy, one session)")
    ax.legend(fontsize=8)
    ax.grid(True, axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
