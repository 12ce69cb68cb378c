"""The micro-batcher: concurrent act calls of different sessions share one `policy.act_batch`.

Calls queue up on the event loop; one worker takes the first, waits at most `max_wait_ms` for
more (up to `max_batch_size`) and runs the batch in the inference thread, so the event loop keeps
answering (health checks, other transports) during a forward. The wait is only for sessions that
are expected: one whose calls came a gap apart is expected again a gap after its last call,
give or take the wait itself. A robot served alone, or one whose neighbours have paused, starts its
forward at once instead of paying the wait (and the wake-ups after it) on every call. Calls that
arrive during a forward form the next batch. One forward runs at a time: the accelerator is the
bottleneck, and a model is not safe to call from two threads. When a batch fails, its calls are
run again one by one, so one bad input fails only its own call.

Company: a session whose client sent its next call within `company_wait_ms` of getting its last
reply (a client acting back to back) is expected again soon after each reply. The batch waits
for such sessions, up to `company_wait_ms` and never longer than the last forward took:
otherwise every forward would leave them to the next one, and N back-to-back clients would
settle into two half-size batches. A session that comes back later (a robot pacing its calls)
is not waited for.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass

from taskanchor.policy import PolicyInput, PolicyOutput

log = logging.getLogger(__name__)

TIMER_TICK_S = 0.001  # asyncio's selector sleeps in whole milliseconds
SEEN_ONCE_S = 60.0  # a session that called once and not again for this long is forgotten

ActBatch = Callable[[Sequence[PolicyInput]], list[PolicyOutput]]


@dataclass(frozen=True)
class BatchingConfig:
    """max_batch_size: the most calls one forward takes; max_wait_ms: how long the first call of
    a batch waits for sessions expected within that time (0: only what is queued already)."""

    max_batch_size: int = 16
    max_wait_ms: float = 2.0
    company_wait_ms: float = 20.0  # the longest a batch waits for back-to-back sessions

    def __post_init__(self) -> None:
        if self.max_batch_size < 1:
            raise ValueError(f"max_batch_size must be >= 1, got {self.max_batch_size}")
        if not 0 <= self.max_wait_ms <= 1000:
            raise ValueError(f"max_wait_ms must be in [0, 1000], got {self.max_wait_ms}")
        if not 0 <= self.company_wait_ms <= 1000:
            raise ValueError(f"company_wait_ms must be in [0, 1000], got {self.company_wait_ms}")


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
    key: str | None  # the session, for company


class _Company:
    """Which sessions come back at once after their reply, and which of them are due."""

    def __init__(self, window_s: float) -> None:
        self.window_s = window_s
        self._replied: dict[str, float] = {}  # key -> when its last reply was handed out
        self._eager: set[str] = set()  # keys whose last call came within the window

    def arrived(self, key: str, now: float) -> None:
        replied = self._replied.pop(key, None)
        if replied is not None and now - replied <= self.window_s:
            self._eager.add(key)
        else:
            self._eager.discard(key)

    def replied(self, keys: list[str], now: float) -> None:
        for key in keys:
            self._replied[key] = now
        # Keys that never came back (closed sessions) leave once they are long overdue.
        stale = [k for k, t in self._replied.items() if now - t > 100 * self.window_s]
        for key in stale:
            del self._replied[key]
            self._eager.discard(key)

    def due(self, now: float) -> int:
        """Eager sessions replied to within the window that have not come back yet."""
        return sum(1 for k in self._eager if now - self._replied.get(k, -1e9) <= self.window_s)


class _Expected:
    """When each session's next call is expected: a gap (between its last two calls) after its
    last, give or take the wait. A session more than a gap late has paused and is forgotten until
    it calls twice more."""

    def __init__(self) -> None:
        self._calls: dict[str, tuple[float, float | None]] = {}  # key -> (last call, gap)

    def arrived(self, key: str, now: float) -> None:
        last = self._calls.get(key)
        self._calls[key] = (now, None if last is None else now - last[0])

    def any_within(self, now: float, window_s: float, exclude: set[str]) -> bool:
        """Whether a session not in `exclude` is expected to call within `window_s` of now."""
        expected, paused = False, []
        for key, (last, gap) in self._calls.items():
            late = now - last - (gap or 0.0)
            if late > (gap or SEEN_ONCE_S):
                paused.append(key)
            elif gap is not None and key not in exclude and abs(late) <= window_s:
                expected = True
        for key in paused:
            del self._calls[key]
        return expected


class MicroBatcher:
    def __init__(
        self,
        act_batch: ActBatch,
        config: BatchingConfig,
        executor: Executor,
        on_batch: Callable[[int, float], None] | None = None,  # (batch size, forward seconds)
    ) -> None:
        self._act_batch = act_batch
        self._config = config
        self._executor = executor
        self._on_batch = on_batch
        self._queue: asyncio.Queue[_Pending] = asyncio.Queue()
        self._worker: asyncio.Task[None] | None = None
        self._company = _Company(config.company_wait_ms / 1000.0)
        self._expected = _Expected()
        self._last_forward_s = 0.0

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

    async def submit(self, policy_input: PolicyInput, key: str | None = None) -> BatchedOutput:
        """`key`: the call's session, so that back-to-back sessions are waited for."""
        if self._worker is None:
            raise RuntimeError("the batcher is not running")
        future: asyncio.Future[BatchedOutput] = asyncio.get_running_loop().create_future()
        now = time.perf_counter()
        if key is not None:
            self._company.arrived(key, now)
            self._expected.arrived(key, now)
        self._queue.put_nowait(_Pending(policy_input, future, now, key))
        return await future

    async def _run(self) -> None:
        while True:
            batch = await self._collect()
            if batch:
                await self._forward(batch)

    async def _collect(self) -> list[_Pending]:
        batch = [await self._queue.get()]
        loop = asyncio.get_running_loop()
        start = loop.time()
        deadline = start + self._config.max_wait_ms / 1000.0
        company_s = min(self._company.window_s, self._last_forward_s)
        # A wait shorter than the loop's timer tick (epoll's 1 ms) lasts a whole tick: for a
        # forward that short, running twice is cheaper than waiting.
        company_deadline = start + (company_s if company_s >= TIMER_TICK_S else 0.0)
        while len(batch) < self._config.max_batch_size:
            if not self._queue.empty():
                batch.append(self._queue.get_nowait())
                continue
            now = loop.time()
            remaining = deadline - now
            if not self._others_expected(batch, remaining):
                remaining = 0.0  # everyone expected within the wait is here
            if remaining <= 0 and self._company.due(time.perf_counter()):
                remaining = company_deadline - now
            if remaining <= 0:
                break
            with contextlib.suppress(TimeoutError):  # then the deadlines are looked at again
                batch.append(await asyncio.wait_for(self._queue.get(), remaining))
        # A caller that gave up (a dropped connection) needs no forward.
        return [pending for pending in batch if not pending.future.done()]

    def _others_expected(self, batch: list[_Pending], within_s: float) -> bool:
        """Whether a session without a call in `batch` is expected within `within_s`."""
        if within_s <= 0:
            return False
        keys = {pending.key for pending in batch if pending.key is not None}
        return self._expected.any_within(time.perf_counter(), within_s, keys)

    async def _forward(self, batch: list[_Pending]) -> None:
        started = time.perf_counter()
        try:
            outputs = await self._call([pending.policy_input for pending in batch])
            self._last_forward_s = time.perf_counter() - started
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
            self._on_batch(len(batch), self._last_forward_s)
        keys = [pending.key for pending in batch if pending.key is not None]
        self._company.replied(keys, time.perf_counter())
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
