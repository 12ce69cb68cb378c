"""The micro-batcher: concurrent act calls of different sessions share one `policy.act_batch`.

Calls queue up on the event loop; one worker takes the first, waits at most `max_wait_ms` for
more (up to `max_batch_size`) and runs the batch in the inference thread, so the event loop keeps
answering (health checks, other transports) during a forward. Calls that arrive during a forward
form the next batch. One forward runs at a time: the accelerator is the bottleneck, and a model
is not safe to call from two threads. When a batch fails, its calls are run again one by one, so
one bad input fails only its own call.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass

from taskanchor.policy import PolicyInput, PolicyOutput

log = logging.getLogger(__name__)

ActBatch = Callable[[Sequence[PolicyInput]], list[PolicyOutput]]


@dataclass(frozen=True)
class BatchingConfig:
    """max_batch_size: the most calls one forward takes; max_wait_ms: how long the first call of
    a batch waits for company (0: only what is queued already)."""

    max_batch_size: int = 16
    max_wait_ms: float = 2.0

    def __post_init__(self) -> None:
        if self.max_batch_size < 1:
            raise ValueError(f"max_batch_size must be >= 1, got {self.max_batch_size}")
        if not 0 <= self.max_wait_ms <= 1000:
            raise ValueError(f"max_wait_ms must be in [0, 1000], got {self.max_wait_ms}")


@dataclass(frozen=True)
class BatchedOutput:
    output: PolicyOutput
    queue_ms: float  # from submit to the start of its forward
    batch_size: int


@dataclass(frozen=True)
class _Pending:
    policy_input: PolicyInput
    future: asyncio.Future[BatchedOutput]
    submitted_at: float  # perf_counter seconds


class MicroBatcher:
    def __init__(
        self,
        act_batch: ActBatch,
        config: BatchingConfig,
        executor: Executor,
        on_batch: Callable[[int], None] | None = None,
    ) -> None:
        self._act_batch = act_batch
        self._config = config
        self._executor = executor
        self._on_batch = on_batch
        self._queue: asyncio.Queue[_Pending] = asyncio.Queue()
        self._worker: asyncio.Task[None] | None = None

    def start(self) -> None:
        if self._worker is None:
            self._worker = asyncio.get_running_loop().create_task(self._run(), name="batcher")

    async def close(self) -> None:
        """Stop the worker; calls still queued fail (the servers have drained by now)."""
        if self._worker is not None:
            self._worker.cancel()
            await asyncio.gather(self._worker, return_exceptions=True)
            self._worker = None
        while not self._queue.empty():
            pending = self._queue.get_nowait()
            if not pending.future.done():
                pending.future.set_exception(RuntimeError("the server is shutting down"))

    async def submit(self, policy_input: PolicyInput) -> BatchedOutput:
        if self._worker is None:
            raise RuntimeError("the batcher is not running")
        future: asyncio.Future[BatchedOutput] = asyncio.get_running_loop().create_future()
        self._queue.put_nowait(_Pending(policy_input, future, time.perf_counter()))
        return await future

    async def _run(self) -> None:
        while True:
            batch = await self._collect()
            if batch:
                await self._forward(batch)

    async def _collect(self) -> list[_Pending]:
        batch = [await self._queue.get()]
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self._config.max_wait_ms / 1000.0
        while len(batch) < self._config.max_batch_size:
            if not self._queue.empty():
                batch.append(self._queue.get_nowait())
                continue
            remaining = deadline - loop.time()
            if remaining <= 0:
                break
            try:
                batch.append(await asyncio.wait_for(self._queue.get(), remaining))
            except TimeoutError:
                break
        # A caller that gave up (a dropped connection) needs no forward.
        return [pending for pending in batch if not pending.future.done()]

    async def _forward(self, batch: list[_Pending]) -> None:
        started = time.perf_counter()
        try:
            outputs = await self._call([pending.policy_input for pending in batch])
        except Exception as error:
            if len(batch) == 1:
                _fail(batch[0], error)
                return
            # One bad input must not fail the others: run each alone, each caller gets its own
            # result or error.
            log.warning(
                "a batch of %d failed (%s); running its calls one by one", len(batch), error
            )
            for pending in batch:
                await self._forward([pending])
            return
        if self._on_batch is not None:
            self._on_batch(len(batch))
        for pending, output in zip(batch, outputs, strict=True):
            if not pending.future.done():
                queue_ms = (started - pending.submitted_at) * 1000.0
                pending.future.set_result(BatchedOutput(output, queue_ms, len(batch)))

    async def _call(self, inputs: list[PolicyInput]) -> list[PolicyOutput]:
        loop = asyncio.get_running_loop()
        outputs = await loop.run_in_executor(self._executor, self._act_batch, inputs)
        if len(outputs) != len(inputs):
            raise RuntimeError(f"act_batch returned {len(outputs)} outputs for {len(inputs)}")
        return outputs


def _fail(pending: _Pending, error: Exception) -> None:
    if not pending.future.done():
        pending.future.set_exception(error)
