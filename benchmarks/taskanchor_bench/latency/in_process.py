"""The server's `PolicyService` in this process, called directly: the act call with no
transport, the baseline each transport's round trip is compared with.

It is built from the same parts `taskanchor serve` builds (the policy loaded and warmed up in
its inference thread, the in-memory session store, the micro-batcher with the same settings),
and each call goes through `service.act` with the observation as a transport would hand it
over after decoding (numpy arrays).
"""

from __future__ import annotations

import asyncio
import multiprocessing
import time
from typing import Any

from taskanchor.serving import (
    BatchingConfig,
    InMemorySessionStore,
    ModelConfig,
    PolicyService,
    RequestTiming,
    SessionLimits,
    StepReply,
    checkpoint_loader,
)
from taskanchor.serving.metrics import ServerMetrics
from taskanchor.serving.service import PolicyLoader
from taskanchor_bench.latency.servers import PolicyServerSettings
from taskanchor_bench.latency.timing import SelfTimed


def policy_loader(settings: PolicyServerSettings) -> PolicyLoader:
    """What `taskanchor serve` with these settings loads: the default policy."""
    return checkpoint_loader(ModelConfig(device=settings.device, threads=settings.threads))


class InProcessService:
    def __init__(
        self, loader: PolicyLoader, settings: PolicyServerSettings, instruction: str
    ) -> None:
        batching = BatchingConfig(settings.max_batch_size, settings.max_wait_ms)
        store = InMemorySessionStore(SessionLimits())
        self.service = PolicyService(loader, store, batching, ServerMetrics())
        # One loop for the service's whole life: its batcher task lives on it between calls.
        self.loop = asyncio.new_event_loop()
        self.loop.run_until_complete(self.service.load())
        session = self.loop.run_until_complete(self.service.create_session(instruction))
        self.session_id = session.session_id
        self.step = 0
        self.server_timing: list[dict[str, float]] = []  # the service's timing_ms per reply

    def act(self, observation: dict[str, Any]) -> StepReply:
        timing = RequestTiming(received_at=time.perf_counter())
        call = self.service.act(self.session_id, self.step, observation, None, timing)
        reply = self.loop.run_until_complete(call)
        self.step += 1
        self.server_timing.append(dict(reply.timing_ms))
        return reply

    def close(self) -> None:
        self.loop.run_until_complete(self.service.close())
        self.loop.close()


class ChildInProcessService(SelfTimed):
    """An `InProcessService` in a child process of its own, driven over a local pipe and timed
    inside the child. In this process the earlier sections ran torch on the main thread; a
    service thread here would be a second OpenMP pool on the same cores (3x slower forwards,
    measured), which a `taskanchor serve` process never has."""

    def __init__(self, kind: str, settings: PolicyServerSettings, instruction: str) -> None:
        if kind not in ("policy", "stub"):
            raise ValueError(f"kind must be 'policy' or 'stub', got {kind!r}")
        context = multiprocessing.get_context("spawn")
        self._conn, child_end = context.Pipe()
        self._process = context.Process(
            target=_serve_in_child, args=(child_end, kind, settings, instruction), daemon=True
        )
        self._process.start()
        self._conn.recv()  # ready
        self.observation: dict[str, Any] | None = None
        self.server_timing: list[dict[str, float]] = []

    def timed(self) -> float:
        self._conn.send(self.observation)
        elapsed_ms, timing = self._conn.recv()
        self.server_timing.append(timing)
        return elapsed_ms

    def close(self) -> None:
        self._conn.send(None)
        self._process.join(30)
        self._conn.close()


def _serve_in_child(conn, kind: str, settings: PolicyServerSettings, instruction: str) -> None:
    import torch

    from taskanchor_bench.latency.stub_server import StubPolicy

    torch.set_num_threads(settings.threads)
    loader = policy_loader(settings) if kind == "policy" else StubPolicy.of_default_policy
    service = InProcessService(loader, settings, instruction)
    conn.send("ready")
    while (observation := conn.recv()) is not None:
        start = time.perf_counter()
        reply = service.act(observation)
        conn.send(((time.perf_counter() - start) * 1e3, dict(reply.timing_ms)))
    service.close()
