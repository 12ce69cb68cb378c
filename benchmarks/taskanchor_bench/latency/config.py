"""What one `taskanchor-bench latency` run measures and how often: full and quick settings."""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass
from typing import Any

from taskanchor.adapter import PRESETS
from taskanchor_bench.latency.timing import Repeats

# Full-run repeats: model calls (~0.01-0.5 s each), reference-path calls (up to ~3 s each at 1000
# frames), act round trips (~1-20 ms each).
MODEL_REPEATS = Repeats(burn_in=3, measured=30, budget_s=15.0)
REFERENCE_REPEATS = Repeats(burn_in=1, measured=10, budget_s=20.0)
TRANSPORT_REPEATS = Repeats(burn_in=20, measured=200, budget_s=40.0)


def available_cores() -> int:
    """The cores this process may run on (the default thread count)."""
    return len(os.sched_getaffinity(0))


@dataclass(frozen=True)
class LatencyConfig:
    """device: "cpu" or a CUDA device ("cuda", "cuda:1"); threads: torch CPU threads, here and
    in the servers started; presets: paper shapes to measure ("pi05" first: the targets read
    it); frames: past frames of the history sweep; overhead_frames: the memory the adapter reads
    in the overhead and efficiency sections; sessions: concurrent sessions of the concurrency
    section, each for burn_in_s unrecorded then duration_s recorded."""

    quick: bool = False
    device: str = "cpu"
    threads: int = 1
    presets: tuple[str, ...] = ("pi05", "xvla")
    frames: tuple[int, ...] = (0, 10, 100, 1000)
    overhead_frames: int = 10
    model_repeats: Repeats = MODEL_REPEATS
    reference_repeats: Repeats = REFERENCE_REPEATS
    transport_repeats: Repeats = TRANSPORT_REPEATS
    sessions: tuple[int, ...] = (1, 2, 4, 8)
    burn_in_s: float = 1.0
    duration_s: float = 5.0
    gemm_size: int = 2048

    def __post_init__(self) -> None:
        if not (self.device == "cpu" or self.device.startswith("cuda")):
            raise ValueError(f"device must be 'cpu' or 'cuda[:N]', got {self.device!r}")
        if self.threads < 1:
            raise ValueError(f"threads must be >= 1, got {self.threads}")
        unknown = sorted(set(self.presets) - set(PRESETS))
        if "pi05" not in self.presets or unknown:
            raise ValueError(
                f"presets must be some of {sorted(PRESETS)} and include pi05 (the targets read "
                f"it), got {list(self.presets)}"
            )
        if not self.frames or any(f < 0 for f in self.frames):
            raise ValueError(f"frames must be non-negative counts, got {list(self.frames)}")
        if self.overhead_frames < 0:
            raise ValueError(f"overhead_frames must be >= 0, got {self.overhead_frames}")
        if not self.sessions or any(n < 1 for n in self.sessions):
            raise ValueError(f"sessions must be counts >= 1, got {list(self.sessions)}")
        if self.burn_in_s < 0 or self.duration_s <= 0:
            raise ValueError("burn_in_s must be >= 0 and duration_s > 0")
        if self.gemm_size < 1:
            raise ValueError(f"gemm_size must be >= 1, got {self.gemm_size}")

    @classmethod
    def full(cls, **overrides: Any) -> LatencyConfig:
        return cls(**{"threads": available_cores(), **overrides})

    @classmethod
    def quick_run(cls, **overrides: Any) -> LatencyConfig:
        """Seconds, not minutes: every section with tiny repeats and short histories (CI)."""
        tiny = Repeats(burn_in=1, measured=3, budget_s=1.0, min_measured=2)
        settings: dict[str, Any] = dict(
            quick=True,
            threads=available_cores(),
            presets=("pi05",),
            frames=(0, 10, 30),
            model_repeats=tiny,
            reference_repeats=tiny,
            transport_repeats=Repeats(burn_in=3, measured=20, budget_s=2.0),
            sessions=(1, 8),
            burn_in_s=0.3,
            duration_s=1.0,
            gemm_size=512,
        )
        return cls(**{**settings, **overrides})

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)
