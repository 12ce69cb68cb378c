"""Episode sessions: plain records in one store, behind an interface a Redis store can implement.

A `Session` is plain data plus the policy's memory, an immutable value: committing a step stores a
new record, so a failed or repeated step never changes the memory a session holds. A commit names
the step it follows: a store refuses it (`StaleStep`) when another commit of that step came first,
which within one process the service's per-session lock rules out, and across replicas sharing a
store outside the process (`redis_store.RedisSessionStore`) the store's atomic commit decides.

The store stamps `created_at` and `last_used_at` with its own clock (unix seconds) and enforces
the limits (`SessionLimits`): a session idle longer than the TTL is gone, and when the session
count, a key's quota or the memory total would exceed its limit the least recently used inactive
sessions are evicted; an active session is never evicted, the new request is refused instead.
"""

from __future__ import annotations

import dataclasses
import itertools
import time
from collections import OrderedDict
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Protocol

import numpy as np

from taskanchor.policy import Policy
from taskanchor.serving.errors import MemoryBudgetExceeded, TooManySessions


class EvictionReason(StrEnum):
    IDLE_TTL = "idle_ttl"
    MAX_SESSIONS = "max_sessions"
    KEY_QUOTA = "key_quota"
    MEMORY_BUDGET = "memory_budget"


@dataclass(frozen=True)
class SessionLimits:
    """idle_ttl_s: a session unused this long is evicted; max_sessions: the most open at once;
    memory_budget_bytes: the most memory all sessions may hold together; max_sessions_per_key:
    the most one API key (or, without keys, the anonymous caller) may hold, None for no quota;
    active_window_s: a session used this recently is active and is never evicted to make room.

    To make room the least recently used inactive session goes first; with a per-key quota only
    the caller's own sessions may go. When nothing may go the request is refused (429 or 507).
    """

    idle_ttl_s: float = 900.0
    max_sessions: int = 1024
    memory_budget_bytes: int = 2 * 2**30
    max_sessions_per_key: int | None = None
    active_window_s: float = 60.0

    def __post_init__(self) -> None:
        if not self.idle_ttl_s > 0:
            raise ValueError(f"idle_ttl_s must be > 0, got {self.idle_ttl_s}")
        if self.max_sessions < 1:
            raise ValueError(f"max_sessions must be >= 1, got {self.max_sessions}")
        if self.memory_budget_bytes < 1:
            raise ValueError(f"memory_budget_bytes must be >= 1, got {self.memory_budget_bytes}")
        if self.max_sessions_per_key is not None and self.max_sessions_per_key < 1:
            raise ValueError(
                f"max_sessions_per_key must be >= 1 or unset, got {self.max_sessions_per_key}"
            )
        if not self.active_window_s > 0:
            raise ValueError(f"active_window_s must be > 0, got {self.active_window_s}")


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
    step_growth_nbytes: int = 0  # what the last step added to memory_nbytes; the next adds as much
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

    async def add(self, session: Session) -> Session:
        """Store a new session, evicting inactive ones if the limits require; returns it as
        stored. Raises `TooManySessions` or `MemoryBudgetExceeded` (nothing evicted) when no
        session may go to make room."""
        ...

    async def get(self, session_id: str) -> Session | None:
        """The session, or None when it is unknown, closed or expired."""
        ...

    async def prepare_step(self, session_id: str, nbytes: int) -> None:
        """Before a step is computed: mark the session used now (active, so not evicted while
        it steps) and make the budget hold it at `nbytes`, evicting inactive others as `add`
        does; raises `MemoryBudgetExceeded` (nothing evicted or changed) if it cannot."""
        ...

    async def replace(self, session: Session) -> Session | None:
        """Commit the record after step `session.next_step - 1`; None when the session is gone
        (closed or evicted meanwhile); `StaleStep` when the stored session is at another step
        (another commit of this step came first)."""
        ...

    async def remove(self, session_id: str) -> bool:
        """Close a session; False when there was none."""
        ...

    async def expire_idle(self) -> int:
        """Evict every session idle longer than the TTL; returns how many."""
        ...

    async def stats(self) -> StoreStats: ...

    async def sessions(self, owner: str | None, limit: int) -> list[Session]:
        """`owner`'s open sessions, the most recently used first, at most `limit`, for showing
        (their `memory` may be left out)."""
        ...


# ---- the refusals, worded once: a client reads the same message from every store -------------

NEW_SESSION = "a new session"  # what `budget_full_message` names for an add


def step_needing(nbytes: int) -> str:
    """What `budget_full_message` names for a step after which the session holds `nbytes`."""
    return f"this step (the session would hold {nbytes} bytes)"


def quota_full_message(limits: SessionLimits) -> str:
    """The 429 when the caller's key holds its quota of active sessions."""
    return (
        f"this API key holds its quota of {limits.max_sessions_per_key} sessions "
        f"(--max-sessions-per-key), each used in the last {limits.active_window_s:g} s: close "
        "one (DELETE /v1/sessions/{id}) or retry once one has been idle that long"
    )


def server_full_message(limits: SessionLimits) -> str:
    """The 429 when the server holds its limit and none of the sessions may go."""
    others = ", or owned by other API keys" if limits.max_sessions_per_key else ""
    return (
        f"the server holds its limit of {limits.max_sessions} sessions "
        f"(--max-sessions), each used in the last {limits.active_window_s:g} s{others}: "
        "close a session or retry later"
    )


def budget_full_message(
    limits: SessionLimits, what: str, extra: int, held_bytes: int, alone: bool
) -> str:
    """The 507 when `what` needs `extra` more bytes the budget cannot give: `alone` when the
    session by itself would exceed it, else the store holds `held_bytes`, none of which may go."""
    budget = limits.memory_budget_bytes
    return (
        f"{what} needs {extra} more bytes of session memory; the server's budget of "
        f"{budget} bytes (--memory-budget-mb) "
        + (
            "is smaller than one session of that size"
            if alone
            else f"holds {held_bytes} bytes, of sessions that may not be evicted"
        )
        + ". Nothing was computed or changed: "
        + ("close the session and start a smaller episode" if alone else "retry later")
    )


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

    async def add(self, session: Session) -> Session:
        if session.session_id in self._sessions:
            raise ValueError(f"session {session.session_id!r} exists already")
        await self.expire_idle()
        owner, quota = session.owner, self.limits.max_sessions_per_key
        if quota is not None and sum(s.owner == owner for s in self._sessions.values()) >= quota:
            refusal = quota_full_message(self.limits)
            self._evict_or_refuse(owner, EvictionReason.KEY_QUOTA, refusal)
        if len(self._sessions) >= self.limits.max_sessions:
            refusal = server_full_message(self.limits)
            self._evict_or_refuse(owner, EvictionReason.MAX_SESSIONS, refusal)
        self._fit_budget(owner, session.memory_nbytes, None, NEW_SESSION)
        now = self._clock()
        stored = dataclasses.replace(session, created_at=now, last_used_at=now)
        self._put(stored)
        return stored

    async def get(self, session_id: str) -> Session | None:
        session = self._sessions.get(session_id)
        if session is not None and self._idle(session):
            self._evict(session_id, EvictionReason.IDLE_TTL)
            return None
        return session

    async def prepare_step(self, session_id: str, nbytes: int) -> None:
        session = await self.get(session_id)
        if session is None:
            return  # gone: the commit finds it gone too
        extra = nbytes - session.memory_nbytes
        self._fit_budget(session.owner, extra, session_id, step_needing(nbytes))
        self._put(dataclasses.replace(session, last_used_at=self._clock()))

    async def replace(self, session: Session) -> Session | None:
        current = await self.get(session.session_id)
        if current is None:
            return None
        if current.next_step != session.next_step - 1:
            raise StaleStep(current)
        # The frame is for stores that log frames; this one holds the memory itself.
        stored = dataclasses.replace(session, frame=None, last_used_at=self._clock())
        self._put(stored)
        # Concurrent steps each made room for themselves alone: shed what they overshot if
        # inactive sessions allow it, else keep the (at most a frame per step) overshoot.
        victims = self._budget_victims(stored.owner, 0, stored.session_id)
        for victim in victims or ():
            self._evict(victim, EvictionReason.MEMORY_BUDGET)
        return stored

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

    async def sessions(self, owner: str | None, limit: int) -> list[Session]:
        await self.expire_idle()
        mine = (s for s in reversed(self._sessions.values()) if s.owner == owner)
        return list(itertools.islice(mine, limit))

    # ---- the eviction rules -------------------------------------------------------------------

    def _idle(self, session: Session) -> bool:
        return self._clock() - session.last_used_at > self.limits.idle_ttl_s

    def _evictable(self, owner: str | None, keep: str | None) -> Iterator[Session]:
        """Sessions that may go to make room for `owner`, least recently used first: inactive
        ones, and with a per-key quota only the owner's own."""
        now, own_only = self._clock(), self.limits.max_sessions_per_key is not None
        for session in self._sessions.values():
            if now - session.last_used_at <= self.limits.active_window_s:
                return  # LRU order: every later session is active too
            if session.session_id != keep and (not own_only or session.owner == owner):
                yield session

    def _evict_or_refuse(self, owner: str | None, reason: EvictionReason, refusal: str) -> None:
        victim = next(self._evictable(owner, None), None)
        if victim is None:
            raise TooManySessions(refusal)
        self._evict(victim.session_id, reason)

    def _budget_victims(self, owner: str | None, extra: int, keep: str | None) -> list[str] | None:
        """The sessions to evict so that `extra` more bytes fit the budget; None if they cannot."""
        overflow = self._memory_bytes + extra - self.limits.memory_budget_bytes
        victims: list[str] = []
        for session in self._evictable(owner, keep):
            if overflow <= 0:
                break
            victims.append(session.session_id)
            overflow -= session.memory_nbytes
        return victims if overflow <= 0 else None

    def _fit_budget(self, owner: str | None, extra: int, keep: str | None, what: str) -> None:
        budget = self.limits.memory_budget_bytes
        held = 0 if keep is None else self._sessions[keep].memory_nbytes
        victims = None if held + extra > budget else self._budget_victims(owner, extra, keep)
        if victims is None:
            alone = held + extra > budget
            message = budget_full_message(self.limits, what, extra, self._memory_bytes, alone)
            raise MemoryBudgetExceeded(message)
        for victim in victims:
            self._evict(victim, EvictionReason.MEMORY_BUDGET)

    def _put(self, session: Session) -> None:
        old = self._sessions.pop(session.session_id, None)
        if old is not None:
            self._memory_bytes -= old.memory_nbytes
        self._sessions[session.session_id] = session
        self._memory_bytes += session.memory_nbytes

    def _evict(self, session_id: str, reason: EvictionReason) -> None:
        session = self._sessions.pop(session_id)
        self._memory_bytes -= session.memory_nbytes
        if self._on_evict is not None:
            self._on_evict(session_id, reason)
