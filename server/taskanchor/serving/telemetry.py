"""What the dashboard shows beside the sessions: the last minute of this server's requests, stage
times and batch sizes, and each session's recent coordinates. Prometheus (`metrics.py`) keeps
the totals since start; this keeps a window, so rates and quantiles say what happens now."""

from __future__ import annotations

import time
from collections import OrderedDict, deque
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np

WINDOW_S = 60.0
TRACE_POINTS = 64  # coordinates kept per session, the sparkline's length
TRACED_SESSIONS = 4096  # the most sessions with a trace (least recently stepped dropped first)
_MAX_SAMPLES = 100_000  # per window: the memory bound at any request rate


class Window:
    """(time, label, value) samples of the last `WINDOW_S` seconds."""

    def __init__(self, clock: Callable[[], float]) -> None:
        self._clock = clock
        self._samples: deque[tuple[float, str, float]] = deque(maxlen=_MAX_SAMPLES)

    def add(self, label: str, value: float) -> None:
        self._samples.append((self._clock(), label, value))

    def recent(self) -> list[tuple[str, float]]:
        start = self._clock() - WINDOW_S
        while self._samples and self._samples[0][0] < start:
            self._samples.popleft()
        return [(label, value) for _, label, value in self._samples]


def _summary(values: Iterable[float]) -> dict[str, float | int]:
    array = np.fromiter(values, float)
    return {
        "count": int(array.size),
        "per_s": array.size / WINDOW_S,
        "p50_ms": float(np.percentile(array, 50)),
        "p99_ms": float(np.percentile(array, 99)),
    }


def _by_label(samples: list[tuple[str, float]]) -> dict[str, dict[str, float | int]]:
    labels = sorted({label for label, _ in samples})
    return {k: _summary(v for label, v in samples if label == k) for k in labels}


class Telemetry:
    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self.requests = Window(clock)  # label: transport, value: ms
        self.stages = Window(clock)  # label: stage, value: ms
        self.batches = Window(clock)  # value: calls per forward
        self._traces: OrderedDict[str, deque[float]] = OrderedDict()

    def coordinate(self, session_id: str, p: float) -> None:
        trace = self._traces.pop(session_id, None) or deque(maxlen=TRACE_POINTS)
        trace.append(p)
        self._traces[session_id] = trace
        while len(self._traces) > TRACED_SESSIONS:
            self._traces.popitem(last=False)

    def trace(self, session_id: str) -> list[float]:
        return list(self._traces.get(session_id, ()))

    def forget(self, session_id: str) -> None:
        self._traces.pop(session_id, None)

    def summary(self) -> dict[str, Any]:
        sizes = [size for _, size in self.batches.recent()]
        histogram: dict[str, int] = {}
        for size in sizes:
            histogram[str(int(size))] = histogram.get(str(int(size)), 0) + 1
        return {
            "window_s": WINDOW_S,
            "transports": _by_label(self.requests.recent()),
            "stages": _by_label(self.stages.recent()),
            "batches": {
                "forwards": len(sizes),
                "mean_size": float(np.mean(sizes)) if sizes else None,
                "histogram": dict(sorted(histogram.items(), key=lambda item: int(item[0]))),
            },
        }
