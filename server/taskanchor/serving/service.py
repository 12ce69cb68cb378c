"""The one service object every transport calls: metadata, sessions and idempotent act steps.

An act call, whatever transport it came by:
    check the request and the observation  ->  lock the session  ->  replay, refuse or compute
    compute = micro-batched `policy.act_batch`, then commit the new memory and the reply
The session's record changes only after the forward succeeded, so a failed step leaves it as it
was; a repeated step is answered from the stored reply; steps of one session never overlap.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import math
import secrets
import time
import weakref
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from taskanchor.policy import Policy, PolicyInput, PolicyMetadata, PolicyOutput, step_noise_seed
from taskanchor.serving.auth import Caller
from taskanchor.serving.batching import BatchingConfig, MicroBatcher
from taskanchor.serving.errors import (
    BadRequest,
    InvalidObservation,
    NotReady,
    SessionNotFound,
    StepConflict,
)
from taskanchor.serving.metrics import ServerMetrics
from taskanchor.serving.sessions import Session, SessionStore, StaleStep, StepReply
from taskanchor.serving.validation import (
    CheckedObservation,
    check_instruction,
    check_observation,
    check_seed,
    check_session_id,
    check_step,
)

log = logging.getLogger(__name__)

PolicyLoader = Callable[[], Policy]
_INFER_STAGES = ("encode", "adapter", "action_head")
DASHBOARD_SESSIONS = 200  # the most sessions the dashboard lists, the most recently used


@dataclass(frozen=True)
class RequestTiming:
    received_at: float  # time.perf_counter() when the transport got the request
    decode_ms: float = 0.0  # the transport's time to decode the body


class PolicyService:
    def __init__(
        self,
        loader: PolicyLoader,
        store: SessionStore,
        batching: BatchingConfig,
        metrics: ServerMetrics,
    ) -> None:
        self._loader = loader
        self._store = store
        self._batching = batching
        self.metrics = metrics
        # The inference thread: loading, warm-up and every forward run here, off the event loop.
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="inference")
        self._policy: Policy | None = None
        self._batcher: MicroBatcher | None = None
        self._locks: weakref.WeakValueDictionary[str, asyncio.Lock] = weakref.WeakValueDictionary()

    # ---- lifecycle ----------------------------------------------------------------------------

    async def load(self) -> None:
        """Load the policy and warm it up in the inference thread; ready afterwards."""
        loop = asyncio.get_running_loop()
        started = time.perf_counter()
        policy = await loop.run_in_executor(self._executor, self._loader)
        await loop.run_in_executor(self._executor, policy.warmup)
        await self._store.bind(policy)
        self._batcher = MicroBatcher(
            policy.act_batch, self._batching, self._executor, self.metrics.observe_batch
        )
        self._batcher.start()
        self._policy = policy
        self.metrics.ready.set(1)
        meta = policy.metadata
        log.info(
            "policy %s %s (%s, trained=%s) ready in %.1f s",
            meta.model_name,
            meta.model_version,
            meta.variant,
            meta.trained,
            time.perf_counter() - started,
        )

    async def close(self) -> None:
        self.metrics.ready.set(0)
        if self._batcher is not None:
            await self._batcher.close()
        # Waits for a forward (or a load) still running, without blocking the event loop.
        await asyncio.to_thread(self._executor.shutdown, True)

    @property
    def ready(self) -> bool:
        return self._policy is not None

    async def check_ready(self) -> None:
        """Raise `NotReady` while the model loads, `StoreUnavailable` while the store is away."""
        self._require_policy()
        await self._store.check()

    @property
    def metadata(self) -> PolicyMetadata:
        return self._require_policy().metadata

    # ---- sessions -----------------------------------------------------------------------------

    async def create_session(
        self, instruction: object, seed: object = None, caller: Caller = None
    ) -> Session:
        policy = self._require_policy()
        text, chosen_seed = check_instruction(instruction), check_seed(seed)
        try:
            policy.check_instruction(text)
        except ValueError as error:
            raise BadRequest(f"the model cannot take this instruction: {error}") from None
        memory = policy.new_memory()
        session = Session(
            session_id=secrets.token_hex(16),
            instruction=text,
            seed=secrets.randbelow(2**63) if chosen_seed is None else chosen_seed,
            owner=caller,
            memory=memory,
            memory_nbytes=policy.memory_nbytes(memory),
        )
        try:
            stored = await self._store.add(session)
        finally:
            await self._observe_store()  # a refused add may have evicted nothing or expired some
        self.metrics.sessions_created.inc()
        return stored

    async def get_session(self, session_id: object, caller: Caller = None) -> Session:
        self._require_policy()
        return await self._owned(check_session_id(session_id), caller)

    async def close_session(self, session_id: object, caller: Caller = None) -> None:
        self._require_policy()
        session = await self._owned(check_session_id(session_id), caller)
        if await self._store.remove(session.session_id):
            self.metrics.sessions_closed.inc()
        self.metrics.recent.forget(session.session_id)
        await self._observe_store()

    async def expire_idle_sessions(self) -> int:
        expired = await self._store.expire_idle()
        await self._observe_store()
        return expired

    # ---- act ----------------------------------------------------------------------------------

    async def act(
        self,
        session_id: object,
        step: object,
        observation: object,
        caller: Caller,
        timing: RequestTiming,
    ) -> StepReply:
        """One replanning step; `observation` as decoded from the wire (arrays or lists)."""
        policy = self._require_policy()
        session_id, step = check_session_id(session_id), check_step(step)
        async with self._lock(session_id):
            # Read under the lock: a racing call of this session may have committed meanwhile.
            session = await self._owned(session_id, caller)
            checked = check_observation(observation, policy.metadata)
            stored = _stored_reply(session, step, checked.digest)
            if stored is not None:
                self.metrics.sessions_used.labels("replayed").inc()
                return stored
            # The budget is checked before the forward, so a refused step costs nothing.
            predicted = session.memory_nbytes + session.step_growth_nbytes
            await self._store.prepare_step(session_id, predicted)
            return await self._compute(policy, session, step, checked, timing)

    async def _compute(
        self,
        policy: Policy,
        session: Session,
        step: int,
        observation: CheckedObservation,
        timing: RequestTiming,
    ) -> StepReply:
        assert self._batcher is not None  # set together with the policy
        batched = await self._batcher.submit(
            PolicyInput(
                images=observation.images,
                state=observation.state,
                instruction=session.instruction,
                memory=session.memory,
                noise_seed=step_noise_seed(session.seed, step),
            ),
            key=session.session_id,
        )
        output = batched.output
        if not _finite(output):  # never hand a robot NaN actions; the step is not committed
            raise InvalidObservation(
                "the model's actions for this observation are not finite; the step was not "
                "committed: check the observation (the state's scale)"
            )
        timing_ms = {"decode": timing.decode_ms, "queue": batched.queue_ms, **output.timing_ms}
        timing_ms["infer"] = sum(output.timing_ms.get(stage, 0.0) for stage in _INFER_STAGES)
        timing_ms["total"] = (time.perf_counter() - timing.received_at) * 1000.0
        actions = output.actions
        actions.setflags(write=False)  # the stored reply is replayed as it is
        reply = StepReply(
            session_id=session.session_id,
            step=step,
            actions=actions,
            coordinate=output.coordinate,
            memory_frames=output.memory_frames,
            timing_ms=timing_ms,
        )
        nbytes = policy.memory_nbytes(output.memory)
        record = dataclasses.replace(
            session,
            memory=output.memory,
            memory_nbytes=nbytes,
            step_growth_nbytes=nbytes - session.memory_nbytes,
            memory_frames=output.memory_frames,
            next_step=step + 1,
            last_coordinate=output.coordinate,
            last_reply=reply,
            last_observation_digest=observation.digest,
            frame=output.frame,
        )
        try:
            committed = await self._store.replace(record)
        except StaleStep as lost:  # another replica committed this step first: answer as it did
            stored = _stored_reply(lost.current, step, observation.digest)
            if stored is None:
                raise StepConflict(
                    f"step {step} lost a race with another call of this session; the session "
                    f"expected step {lost.current.next_step}",
                    lost.current.next_step,
                ) from None
            self.metrics.sessions_used.labels("replayed").inc()
            return stored
        await self._observe_store()
        if committed is None:  # closed by its client while this step ran
            raise SessionNotFound()
        self.metrics.sessions_used.labels("computed").inc()
        self.metrics.observe_stages(timing_ms)
        if output.coordinate is not None:
            self.metrics.recent.coordinate(session.session_id, output.coordinate)
        return reply

    # ---- the dashboard ------------------------------------------------------------------------

    async def dashboard(self, caller: Caller) -> dict[str, Any]:
        """The policy, the caller's open sessions (most recently used first) and the server's
        last minute: what `GET /` shows."""
        if not self.ready:
            return {"ready": False, "policy": None, "sessions": [], "server": self._recent()}
        now = time.time()
        sessions = await self._store.sessions(caller, DASHBOARD_SESSIONS)
        return {
            "ready": True,
            "policy": self.metadata.to_dict(),
            "sessions": [
                {
                    "id": s.session_id[:8],
                    "instruction": s.instruction,
                    "step": s.next_step,
                    "memory_frames": s.memory_frames,
                    "coordinate": s.last_coordinate,
                    "trace": self.metrics.recent.trace(s.session_id),
                    "idle_s": max(0.0, now - s.last_used_at),
                }
                for s in sessions
            ],
            "server": self._recent(),
        }

    def _recent(self) -> dict[str, Any]:
        return self.metrics.recent.summary()

    # ---- helpers ------------------------------------------------------------------------------

    def _require_policy(self) -> Policy:
        if self._policy is None:
            raise NotReady()
        return self._policy

    async def _owned(self, session_id: str, caller: Caller) -> Session:
        session = await self._store.get(session_id)
        # Another key's session is answered as an unknown one: no reply tells that it exists.
        if session is None or session.owner != caller:
            raise SessionNotFound()
        return session

    def _lock(self, session_id: str) -> asyncio.Lock:
        # Weak values: a lock lives only while some call of its session holds or awaits it.
        lock = self._locks.get(session_id)
        if lock is None:
            lock = asyncio.Lock()
            self._locks[session_id] = lock
        return lock

    async def _observe_store(self) -> None:
        self.metrics.observe_store(await self._store.stats())


def _finite(output: PolicyOutput) -> bool:
    coordinate = 0.0 if output.coordinate is None else output.coordinate
    return bool(np.isfinite(output.actions).all()) and math.isfinite(coordinate)


def _stored_reply(session: Session, step: int, digest: str) -> StepReply | None:
    """None when `step` is the one to compute; the stored reply for a retry of the last step;
    otherwise a `StepConflict` naming the expected step."""
    expected = session.next_step
    if step == expected:
        return None
    last = session.last_reply
    if last is not None and step == last.step:
        if digest != session.last_observation_digest:
            raise StepConflict(
                f"step {step} was answered already for a different observation; a retry must "
                f"resend the same observation. The session expected step {expected}",
                expected,
            )
        return dataclasses.replace(last, replayed=True)
    raise StepConflict(
        f"step {step} is out of order: the session expected step {expected}", expected
    )
