"""Timing one call many times: a burn-in phase (not recorded), then a measured phase.

On a CUDA device every call starts on an idle device (synchronised first) and is timed with CUDA
events around it, so the number is the call's own latency, not a share of a queue; on the CPU
the wall clock around the call is the latency.
"""

from __future__ import annotations

import abc
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch


@dataclass(frozen=True)
class Repeats:
    """burn_in calls first (not recorded), then up to `measured` recorded calls; a phase stops
    early once `budget_s` has passed and at least `min_measured` calls are recorded, so that a
    3-second call does not take minutes."""

    burn_in: int
    measured: int
    budget_s: float = float("inf")
    min_measured: int = 3

    def __post_init__(self) -> None:
        if self.burn_in < 0:
            raise ValueError(f"burn_in must be >= 0, got {self.burn_in}")
        if self.measured < 1:
            raise ValueError(f"measured must be >= 1, got {self.measured}")
        if self.budget_s <= 0:
            raise ValueError(f"budget_s must be > 0, got {self.budget_s}")
        if self.min_measured < 1:
            raise ValueError(f"min_measured must be >= 1, got {self.min_measured}")


@dataclass(frozen=True)
class LatencyStats:
    """Percentiles of per-call latencies, in milliseconds."""

    n: int
    p50_ms: float
    p95_ms: float
    p99_ms: float
    mean_ms: float
    min_ms: float
    max_ms: float

    @classmethod
    def from_samples(cls, samples_ms: list[float]) -> LatencyStats:
        if not samples_ms:
            raise ValueError("no samples to summarise")
        a = np.asarray(samples_ms, dtype=np.float64)
        p50, p95, p99 = np.percentile(a, [50, 95, 99])
        return cls(
            n=len(a),
            p50_ms=float(p50),
            p95_ms=float(p95),
            p99_ms=float(p99),
            mean_ms=float(a.mean()),
            min_ms=float(a.min()),
            max_ms=float(a.max()),
        )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class SelfTimed(abc.ABC):
    """A call that times itself where it runs (e.g. in a child process), without the cost of
    reaching it."""

    @abc.abstractmethod
    def timed(self) -> float:
        """Run once; the call's own latency in ms."""


class DeviceClock:
    """Times one call on `device`: wall clock on the CPU, CUDA events on a GPU."""

    def __init__(self, device: torch.device) -> None:
        self.device = device

    def time_call(self, fn: Callable[[], object]) -> float:
        """The latency of one call of `fn`, in ms (a `SelfTimed` call reports its own)."""
        if isinstance(fn, SelfTimed):
            return fn.timed()
        if self.device.type != "cuda":
            start = time.perf_counter()
            fn()
            return (time.perf_counter() - start) * 1e3
        torch.cuda.synchronize(self.device)
        start_event = torch.cuda.Event(enable_timing=True)
        end_event = torch.cuda.Event(enable_timing=True)
        start_event.record()
        fn()
        end_event.record()
        torch.cuda.synchronize(self.device)
        return start_event.elapsed_time(end_event)


WALL_CLOCK = DeviceClock(torch.device("cpu"))  # for calls whose work is not on this device


def measure(fn: Callable[[], object], repeats: Repeats, clock: DeviceClock) -> LatencyStats:
    """Burn in, then time each measured call of `fn`."""
    for _ in range(repeats.burn_in):
        fn()
    samples: list[float] = []
    deadline = time.perf_counter() + repeats.budget_s
    while len(samples) < repeats.measured:
        if len(samples) >= repeats.min_measured and time.perf_counter() > deadline:
            break
        samples.append(clock.time_call(fn))
    return LatencyStats.from_samples(samples)


def measure_interleaved(
    fns: Mapping[str, Callable[[], object]],
    repeats: Repeats,
    clock: DeviceClock,
    block: int = 1,
) -> dict[str, LatencyStats]:
    """Like `measure`, for several calls taken in turn, `block` calls of one before the next
    (a, b, c, a, b, c, ... for block 1), so that a change in the machine's load during the phase
    reaches all of them alike and their differences stay meaningful. `repeats` counts the
    calls of each."""
    if block < 1:
        raise ValueError(f"block must be >= 1, got {block}")
    for _ in range(repeats.burn_in):
        for fn in fns.values():
            clock.time_call(fn)
    samples: dict[str, list[float]] = {name: [] for name in fns}
    deadline = time.perf_counter() + repeats.budget_s
    done = 0
    while done < repeats.measured:
        if done >= repeats.min_measured and time.perf_counter() > deadline:
            break
        calls = min(block, repeats.measured - done)
        for name, fn in fns.items():
            samples[name].extend(clock.time_call(fn) for _ in range(calls))
        done += calls
    return {name: LatencyStats.from_samples(values) for name, values in samples.items()}
