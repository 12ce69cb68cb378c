"""Compute efficiency: the adapter's FLOP rate as a fraction of this machine's fp32 GEMM rate.

- FLOPs per call: `flops.serving_step_flops` (the formula), checked against torch's
  `FlopCounterMode` on a real step.
- Adapter time: the adapter-alone p50 of the overhead section (same run, same memory).
- Machine GEMM rate: a square fp32 `torch.mm` (n x n) @ (n x n) into a preallocated output,
  2 n^3 FLOPs, at the same thread count; also the GEMMs of the adapter's own MLP shapes
  (Z x w) @ (w x r w) and back, the ceiling its dominant layers could reach here.
- Where the time goes: torch.profiler's self time per operator over a few steps.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
import torch.nn.functional as F
from torch.profiler import ProfilerActivity, profile

from taskanchor.adapter import AdapterConfig, TaskAnchorAdapter
from taskanchor_bench.latency.config import LatencyConfig
from taskanchor_bench.latency.flops import counted_flops, serving_step_flops
from taskanchor_bench.latency.memories import random_frames, serving_memory
from taskanchor_bench.latency.paper_shapes import paper_adapter, random_tokens
from taskanchor_bench.latency.timing import DeviceClock, Repeats, measure

PROFILE_STEPS = 3
TOP_OPERATORS = 8


def _gflops_per_s(flops: int, fn: Callable[[], object], repeats: Repeats, clock: DeviceClock):
    stats = measure(fn, repeats, clock)
    return flops / (stats.p50_ms / 1e3) / 1e9, stats


def square_gemm(n: int, repeats: Repeats, device: torch.device) -> dict[str, Any]:
    """fp32 (n x n) @ (n x n), the machine's matrix-multiply rate at this thread count."""
    generator = torch.Generator().manual_seed(4)
    a, b = (torch.randn((n, n), generator=generator).to(device) for _ in range(2))
    out = torch.empty((n, n), device=device)
    rate, stats = _gflops_per_s(
        2 * n**3, lambda: torch.mm(a, b, out=out), repeats, DeviceClock(device)
    )
    return {"n": n, "gflops_per_s": rate, "latency": stats.to_dict()}


def mlp_gemms(config: AdapterConfig, repeats: Repeats, device: torch.device) -> dict[str, Any]:
    """The adapter MLP's two GEMMs (with bias, as `nn.Linear` runs them) on their own."""
    z, w, hidden = config.layout.num_tokens + 1, config.width, config.mlp_ratio * config.width
    generator = torch.Generator().manual_seed(5)

    def tensor(*shape: int) -> torch.Tensor:
        return torch.randn(shape, generator=generator).to(device)

    x, up, up_bias = tensor(z, w), tensor(hidden, w), tensor(hidden)
    h, down, down_bias = tensor(z, hidden), tensor(w, hidden), tensor(w)
    clock = DeviceClock(device)
    flops = 2 * z * w * hidden
    up_rate, _ = _gflops_per_s(flops, lambda: F.linear(x, up, up_bias), repeats, clock)
    down_rate, _ = _gflops_per_s(flops, lambda: F.linear(h, down, down_bias), repeats, clock)
    return {
        "shape_up": [z, w, hidden],
        "up_gflops_per_s": up_rate,
        "shape_down": [z, hidden, w],
        "down_gflops_per_s": down_rate,
    }


def operator_profile(adapter: TaskAnchorAdapter, step: Callable[[], object]) -> list[dict]:
    """The operators with the most self time over `PROFILE_STEPS` steps."""
    activities = [ProfilerActivity.CPU]
    if adapter.P_in.weight.is_cuda:
        activities.append(ProfilerActivity.CUDA)
    with profile(activities=activities) as prof:
        for _ in range(PROFILE_STEPS):
            step()
    events = prof.key_averages()
    attribute = "self_device_time_total" if len(activities) > 1 else "self_cpu_time_total"
    total = sum(getattr(e, attribute) for e in events) or 1.0
    ranked = sorted(events, key=lambda e: getattr(e, attribute), reverse=True)[:TOP_OPERATORS]
    return [
        {
            "operator": e.key,
            "ms_per_step": getattr(e, attribute) / 1e3 / PROFILE_STEPS,
            "share": getattr(e, attribute) / total,
            "calls_per_step": e.count / PROFILE_STEPS,
        }
        for e in ranked
    ]


def efficiency(
    name: str, adapter_p50_ms: float, gemm_gflops: float, config: LatencyConfig
) -> dict[str, Any]:
    """The named preset's adapter FLOPs (formula and counter), rate and share of the GEMM rate."""
    device = torch.device(config.device)
    generator = torch.Generator().manual_seed(6)
    adapter = paper_adapter(name, device)
    X = random_tokens(adapter, generator)
    memory = serving_memory(adapter, random_frames(adapter, config.overhead_frames, generator))

    def step() -> object:
        return adapter.step(X, [memory])

    breakdown = serving_step_flops(adapter.config)
    flops = sum(breakdown.values())
    rate = flops / (adapter_p50_ms / 1e3) / 1e9
    with torch.inference_mode():
        profile_rows = operator_profile(adapter, step)
    return {
        "preset": name,
        "flops_formula": flops,
        "flops_counted": counted_flops(step),
        "flops_by_component": breakdown,
        "mlp_share_of_flops": breakdown["blocks: MLP"] / flops,
        "adapter_p50_ms": adapter_p50_ms,
        "adapter_gflops_per_s": rate,
        "fraction_of_gemm": rate / gemm_gflops,
        "mlp_gemms": mlp_gemms(adapter.config, config.model_repeats, device),
        "operator_profile": profile_rows,
    }


def run(config: LatencyConfig, adapter_p50_ms: dict[str, float]) -> dict[str, Any]:
    """adapter_p50_ms: the adapter-alone p50 per preset, from the overhead section."""
    device = torch.device(config.device)
    gemm = square_gemm(config.gemm_size, config.model_repeats, device)
    return {
        "gemm": gemm,
        "presets": {
            name: efficiency(name, adapter_p50_ms[name], gemm["gflops_per_s"], config)
            for name in config.presets
        },
    }
