"""A fixed-rate pacing loop for real-time control, and the jitter statistics of its ticks.

`Pacer.wait()` blocks until the next tick is due: it sleeps until `spin_s` before the deadline
(the OS wakes a sleeper up to ~1 ms late) and then spins on `time.perf_counter` for the rest.
A tick whose `wait()` starts after its deadline is an overrun (the work since the previous tick
took longer than a period). The schedule is then re-anchored at the late tick, so the next ticks
follow one period apart instead of firing back to back to catch up.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TickTiming:
    """When one tick was due and when it ran, in `time.perf_counter` seconds.

    overrun: the wait for this tick began after its deadline.
    """

    index: int
    scheduled_s: float
    actual_s: float
    overrun: bool

    @property
    def lateness_s(self) -> float:
        """actual - scheduled: the tick's jitter (>= 0)."""
        return self.actual_s - self.scheduled_s


class Pacer:
    """Paces a loop at `rate_hz`: call `wait()` once per tick, right before acting.

    The first `wait()` returns at once and anchors the schedule there.
    """

    def __init__(
        self,
        rate_hz: float,
        spin_s: float = 1e-3,
        clock: Callable[[], float] = time.perf_counter,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be positive, got {rate_hz}")
        if spin_s < 0:
            raise ValueError(f"spin_s must be >= 0, got {spin_s}")
        self.period_s = 1.0 / rate_hz
        self.spin_s = spin_s
        self._clock = clock
        self._sleep = sleep
        self._deadline: float | None = None
        self._index = 0

    def wait(self) -> TickTiming:
        """Block until the next tick is due; return its timing."""
        now = self._clock()
        deadline = now if self._deadline is None else self._deadline
        overrun = now > deadline
        if not overrun and self._deadline is not None:
            if deadline - now > self.spin_s:
                self._sleep(deadline - now - self.spin_s)
            while (now := self._clock()) < deadline:
                pass
        timing = TickTiming(self._index, deadline, now, overrun)
        # After an overrun the next tick is a full period after this late one (re-anchoring).
        self._deadline = (now if overrun else deadline) + self.period_s
        self._index += 1
        return timing


@dataclass(frozen=True)
class JitterStats:
    """Lateness of the paced ticks, in milliseconds; the first (anchor) tick is left out, its
    lateness being zero by construction.

    ticks: ticks measured; overruns: ticks whose wait began after the deadline.
    """

    ticks: int
    overruns: int
    mean_ms: float
    p50_ms: float
    p95_ms: float
    p99_ms: float
    max_ms: float

    @classmethod
    def from_ticks(cls, timings: Sequence[TickTiming]) -> JitterStats:
        measured = timings[1:]
        if not measured:
            return cls(0, 0, 0.0, 0.0, 0.0, 0.0, 0.0)
        late_ms = np.array([t.lateness_s for t in measured]) * 1e3
        p50, p95, p99 = np.percentile(late_ms, [50, 95, 99])
        return cls(
            ticks=len(measured),
            overruns=sum(t.overrun for t in measured),
            mean_ms=float(late_ms.mean()),
            p50_ms=float(p50),
            p95_ms=float(p95),
            p99_ms=float(p99),
            max_ms=float(late_ms.max()),
        )
