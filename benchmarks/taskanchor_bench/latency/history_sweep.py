"""History sweep: one adapter step with F past frames in memory, serving vs reference path.

The serving path reads the session's running sums (constant size) and adds the new frame's
terms; the reference path recomputes K, V and the gradient sums from every frame of the bank.
Both hold the same frames (`memories`), and their outputs are compared once per length, so the
two timings are of the same computation.
"""

from __future__ import annotations

from typing import Any

import torch

from taskanchor.adapter import RunningSums, TaskAnchorAdapter
from taskanchor_bench.latency.config import LatencyConfig
from taskanchor_bench.latency.flops import reference_step_flops, serving_step_flops
from taskanchor_bench.latency.memories import random_frames, reference_memory, serving_memory
from taskanchor_bench.latency.paper_shapes import paper_adapter, random_tokens
from taskanchor_bench.latency.timing import DeviceClock, measure


def _max_difference(adapter: TaskAnchorAdapter, X: torch.Tensor, memories: list) -> float:
    """Largest |serving - reference| over X~ and p for one step."""
    (serving, _), (reference, _) = (adapter.step(X, [m]) for m in memories)
    return max(
        (serving.X_tilde - reference.X_tilde).abs().max().item(),
        (serving.p - reference.p).abs().max().item(),
    )


def _length_row(
    adapter: TaskAnchorAdapter, X: torch.Tensor, count: int, config: LatencyConfig
) -> dict[str, Any]:
    """Both paths with `count` past frames."""
    clock = DeviceClock(torch.device(config.device))
    frames = random_frames(adapter, count, torch.Generator().manual_seed(count))
    serving, reference = serving_memory(adapter, frames), reference_memory(frames)
    assert isinstance(serving, RunningSums)
    with torch.inference_mode():
        serving_stats = measure(lambda: adapter.step(X, [serving]), config.model_repeats, clock)
        reference_stats = measure(
            lambda: adapter.step(X, [reference]), config.reference_repeats, clock
        )
        difference = _max_difference(adapter, X, [serving, reference])
    return {
        "frames": count,
        "memory_tokens": count * adapter.config.tokens_per_frame,
        "serving_p50_ms": serving_stats.p50_ms,
        "reference_p50_ms": reference_stats.p50_ms,
        "reference_over_serving": reference_stats.p50_ms / serving_stats.p50_ms,
        "serving": serving_stats.to_dict(),
        "reference": reference_stats.to_dict(),
        "serving_gflop": sum(serving_step_flops(adapter.config).values()) / 1e9,
        "reference_gflop": sum(reference_step_flops(adapter.config, count).values()) / 1e9,
        "serving_memory_bytes": serving.nbytes,
        "reference_memory_bytes": frames.element_size() * frames.numel(),
        "max_abs_difference": difference,
    }


def sweep(name: str, config: LatencyConfig) -> list[dict[str, Any]]:
    """One row per history length of `config.frames`."""
    adapter = paper_adapter(name, torch.device(config.device))
    X = random_tokens(adapter, torch.Generator().manual_seed(3))
    return [_length_row(adapter, X, count, config) for count in config.frames]


def run(config: LatencyConfig) -> dict[str, list[dict[str, Any]]]:
    return {name: sweep(name, config) for name in config.presets}


KEY = "history_sweep"  # the pi05 rows; other presets under history_sweep_<name>


def to_results(sweeps: dict[str, list[dict[str, Any]]]) -> dict[str, list[dict[str, Any]]]:
    return {KEY if name == "pi05" else f"{KEY}_{name}": rows for name, rows in sweeps.items()}


def by_preset(results: dict[str, Any]) -> dict[str, list[dict[str, Any]]]:
    """The sweeps of a run's results, keyed by preset (inverse of `to_results`)."""
    sweeps = {"pi05": results[KEY]}
    prefix = KEY + "_"
    sweeps.update({k.removeprefix(prefix): v for k, v in results.items() if k.startswith(prefix)})
    return sweeps
