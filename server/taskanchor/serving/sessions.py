"""Episode sessions: plain records in one store, behind an interface a Redis store can implement.

A `Session` is plain data plus the policy's memory, an immutable value: committing a step stores a
new record, so a failed or repeated step never changes the memory a session holds. A commit names
the step it follows: a store refuses it (`StaleStep`) when another commit of that step came first,
which within one process the service's per-session lock rules out, and across replicas sharing a
store outside the process (`redis_store.RedisSessionStore`) the store's atomic commit decides.

The store stamps `created_at` and `last_used_at` with its own clock (unix seconds) and enforces
the limits: a session idle longer than the TTL is gone, and when the session count or the memory
total would exceed its limit the least recently used sessions are evicted.
"""

from __future__ import annotations

import dataclasses
import time
from collections import OrderedDict
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Protocol

import numpy as np

from taskanchor.policy import Policy


class EvictionReason(StrEnum):
    IDLE_TTL = "idle_ttl"
    MAX_SESSIONS = "max_sessions"
    MEMORY_BUDGET = "memory_budget"


@dataclass(frozen=True)
class SessionLimits:
    """idle_ttl_s: a session unused this long is evicted; max_sessions: the most open at once
    (the least recently used goes first); memory_budget_bytes: the most memory all sessions may
    hold together."""

    idle_ttl_s: float = 900.0
    max_sessions: int = 1024
    memory_budget_bytes: int = 2 * 2**30

    def __post_init__(self) -> None:
        if not self.idle_ttl_s > 0:
            raise ValueError(f"idle_ttl_s must be > 0, got {self.idle_ttl_s}")
        if self.max_sessions < 1:
            raise ValueError(f"max_sessions must be >= 1, got {self.max_sessions}")
        if self.memory_budget_bytes < 1:
            raise ValueError(f"memory_budget_bytes must be >= 1, got {self.memory_budget_bytes}")


@dataclass(frozen=True, eq=False)
class StepReply:
    """The answer to one act call, as every transport sends it."""

    session_id: str
    step: int
    actions: np.ndarray  # float32 (prediction_horizon, action_dim)
    coordinate: float | None  # None for the reactive variant
    memory_frames: int
    timing_ms: Mapping[str, float]
    replayed: bool = False


@dataclass(frozen=True)
class Session:
    session_id: str
    instruction: str
    seed: int  # seeds the action head's noise, step by step
    owner: str | None  # digest of the API key that created it; None without authentication
    memory: Any = field(repr=False)  # the policy's immutable memory value
    memory_nbytes: int
    memory_frames: int = 0
    next_step: int = 0
    last_coordinate: float | None = None
    last_reply: StepReply | None = field(default=None, repr=False)  # the reply to next_step - 1
    last_observation_digest: str | None = None  # of the observation that produced last_reply
    created_at: float = 0.0  # unix seconds, stamped by the store
    last_used_at: float = 0.0
    frame: bytes | None = field(default=None, repr=False)  # appended by the last step, to log


class StaleStep(Exception):
    """A commit lost: the stored session is no longer at the step the commit follows."""

    def __init__(self, current: Session) -> None:
        super().__init__(f"session {current.session_id!r} is at step {current.next_step}")
        self.current = current


@dataclass(frozen=True)
class StoreStats:
    sessions: int
    memory_bytes: int


EvictionListener = Callable[[str, EvictionReason], None]  # (session id, reason)


class SessionStore(Protocol):
    async def bind(self, policy: Policy) -> None:
        """Called once the policy is loaded, before the first session."""
        ...

    async def check(self) -> None:
        """Raise `StoreUnavailable` when the store cannot be reached (readiness)."""
        ...

    async def close(self) -> None: ...

    async def add(self, session: Session) -> Session | None:
        """Store a new session, evicting others if the limits require; returns it as stored,
        None when its memory alone exceeds the budget."""
        ...

    async def get(self, session_id: str) -> Session | None:
        """The session, or None when it is unknown, closed or expired."""
        ...

    async def replace(self, session: Session) -> Session | None:
        """Commit the record after step `session.next_step - 1`; None when the session is gone
        (closed or evicted meanwhile, or its memory alone exceeds the budget); `StaleStep` when
        the stored session is at another step (another commit of this step came first)."""
        ...

    async def remove(self, session_id: str) -> bool:
        """Close a session; False when there was none."""
        ...

    async def expire_idle(self) -> int:
        """Evict every session idle longer than the TTL; returns how many."""
        ...

    async def stats(self) -> StoreStats: ...


class InMemorySessionStore:
    """The store of one server process: an LRU-ordered dict."""

    def __init__(
        self,
        limits: SessionLimits,
        clock: Callable[[], float] = time.time,
        on_evict: EvictionListener | None = None,
    ) -> None:
        self.limits = limits
        self._clock = clock
        self._on_evict = on_evict
        self._sessions: OrderedDict[str, Session] = OrderedDict()  # least recently used first
        self._memory_bytes = 0

    async def bind(self, policy: Policy) -> None:
        return None

    async def check(self) -> None:
        return None

    async def close(self) -> None:
        return None

    async def add(self, session: Session) -> Session | None:
        if session.session_id in self._sessions:
            raise ValueError(f"session {session.session_id!r} exists already")
        await self.expire_idle()
        while len(self._sessions) >= self.limits.max_sessions:
            self._evict(next(iter(self._sessions)), EvictionReason.MAX_SESSIONS)
        now = self._clock()
        stored = dataclasses.replace(session, created_at=now, last_used_at=now)
        self._put(stored)
        self._enforce_budget(stored.session_id)
        return self._sessions.get(stored.session_id)

    async def get(self, session_id: str) -> Session | None:
        session = self._sessions.get(session_id)
        if session is not None and self._idle(session):
            self._evict(session_id, EvictionReason.IDLE_TTL)
            return None
        return session

    async def replace(self, session: Session) -> Session | None:
        current = await self.get(session.session_id)
        if current is None:
            return None
        if current.next_step != session.next_step - 1:
            raise StaleStep(current)
        # The frame is for stores that log frames; this one holds the memory itself.
        stored = dataclasses.replace(session, frame=None, last_used_at=self._clock())
        self._put(stored)
        self._enforce_budget(stored.session_id)
        return self._sessions.get(stored.session_id)

    async def remove(self, session_id: str) -> bool:
        session = self._sessions.pop(session_id, None)
        if session is None:
            return False
        self._memory_bytes -= session.memory_nbytes
        return True

    async def expire_idle(self) -> int:
        idle = [sid for sid, session in self._sessions.items() if self._idle(session)]
        for session_id in idle:
            self._evict(session_id, EvictionReason.IDLE_TTL)
        return len(idle)

    async def stats(self) -> StoreStats:
        return StoreStats(sessions=len(self._sessions), memory_bytes=self._memory_bytes)

    def _idle(self, session: Session) -> bool:
        return self._clock() - session.last_used_at > self.limits.idle_ttl_s

    def _put(self, session: Session) -> None:
        old = self._sessions.pop(session.session_id, None)
        if old is not None:
            self._memory_bytes -= old.memory_nbytes
        self._sessions[session.session_id] = session
        self._memory_bytes += session.memory_nbytes

    def _enforce_budget(self, stored: str) -> None:
        """After `stored` was put: evict it if its memory alone exceeds the budget, else the
        least recently used others until the total fits (`stored` is the most recent)."""
        budget = self.limits.memory_budget_bytes
        if self._sessions[stored].memory_nbytes > budget:
            self._evict(stored, EvictionReason.MEMORY_BUDGET)
        while self._memory_bytes > budget:
            self._evict(next(iter(self._sessions)), EvictionReason.MEMORY_BUDGET)

    def _evict(self, session_id: str, reason: EvictionReason) -> None:
        session = self._sessions.pop(session_id)
        self._memory_bytes -= session.memory_nbytes
        if self._on_evict is not None:
            self._on_evict(session_id, reason)
