"""One session acting back to back on the thin client, in a client process of its own.

A robot is a process of its own (on another machine in a deployment); here each session is a
child process, so N sessions do not share one interpreter's lock and each one's CPU time is
measured in it. The module imports only the client, so a spawned child starts in well under a
second.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from taskanchor_client import Observation, connect

TIMEOUT_S = 120.0


@dataclass(frozen=True)
class Run:
    """target: what `taskanchor_client.connect` takes (an HTTP URL or grpc://host:port);
    start: a barrier every session and the benchmark pass once their sessions are open; from
    then `burn_in_s` unrecorded, then at least `duration_s` recorded: the window stays open
    until every session has reported its first call in it on `counted` and the benchmark has
    set `stop` (a loaded machine's level then still has calls to measure)."""

    target: str
    instruction: str
    images: dict[str, np.ndarray]  # an Observation's, as plain arrays (they cross a pipe)
    state: np.ndarray
    start: Any  # a multiprocessing.Manager().Barrier
    counted: Any  # a multiprocessing.Manager().Queue: one item per session
    stop: Any  # a multiprocessing.Manager().Event
    burn_in_s: float
    duration_s: float

    def window(self, started: float) -> tuple[float, float]:
        """The shortest recorded window (time.monotonic seconds) of a run started at
        `started`."""
        return started + self.burn_in_s, started + self.burn_in_s + self.duration_s


def act_back_to_back(run: Run) -> dict[str, Any]:
    """The calls (start, end) that ended in the window, and this process's CPU seconds and
    wall seconds from the window's start to its last call."""
    with connect(run.target, timeout=TIMEOUT_S) as client:
        session = client.create_session(run.instruction)
        observation = Observation(images=run.images, state=run.state)
        run.start.wait(TIMEOUT_S)
        window = run.window(time.monotonic())
        calls: list[tuple[float, float]] = []
        cpu_at_window = None
        # the shared event is asked only past the shortest window: each ask is a round trip
        while (now := time.monotonic()) < window[1] or not run.stop.is_set():
            if cpu_at_window is None and now >= window[0]:
                cpu_at_window = time.process_time()
            session.act(observation)
            ended = time.monotonic()
            if ended >= window[0]:
                if not calls:
                    run.counted.put(1)
                calls.append((now, ended))
        cpu_s = 0.0 if cpu_at_window is None else time.process_time() - cpu_at_window
        wall_s = time.monotonic() - window[0]
        session.close()
    return {"calls": calls, "cpu_s": cpu_s, "wall_s": wall_s}
