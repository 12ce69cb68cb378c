"""The server's `PolicyService` in this process, called directly: the act call with no
transport, the baseline each transport's round trip is compared with.

It is built from the same parts `taskanchor serve` builds (the policy loaded and warmed up in
its inference thread, the in-memory session store, the micro-batcher with the same settings),
and each call goes through `service.act` with the observation as a transport would hand it
over after decoding (numpy arrays).
"""

from __future__ import annotations

import asyncio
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
