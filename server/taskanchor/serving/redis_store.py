"""Sessions in Redis, shared by replicas: whichever replica a step reaches carries the episode on.

Keys of one session share the hash tag `{id}`, so a Redis Cluster keeps them on one shard:

    taskanchor:{id}:record    hash: next_step, the fixed fields (meta), the step's state and the
                              reply kept for a repeated step (JSON; its actions as raw float32)
    taskanchor:{id}:snapshot  the whole memory at a multiple of `snapshot_every` frames
    taskanchor:{id}:frames    list: the frames appended since that snapshot, oldest first

and, for the limits (no hash tag: they span sessions), `taskanchor:sessions` (zset: id -> last
use in ms), `taskanchor:memory` (hash: id -> memory bytes), `taskanchor:memory_total`,
`taskanchor:owners` (hash: id -> owner, the API key's digest or '' for none) and
`taskanchor:owned:<owner>` (zset: that owner's ids -> last use in ms, for per-key quotas).

The limits follow `InMemorySessionStore`'s rules exactly, each call one script: an add evicts
only inactive sessions (last use older than the active window), with a per-key quota only the
caller's own, least recently used first, and otherwise answers the refusal that becomes a 429 or
507 (the same message as the in-memory store's); `prepare_step` marks the session used and makes
room for its step or refuses with nothing changed; a commit keeps its session even past the
budget and sheds the overshoot only among inactive sessions.

A commit is one Lua script, so it is atomic and never half-written: it writes only if the
stored next_step is the step it followed (another replica that committed this step first wins,
and the loser answers with the stored reply), appends the step's frame to the log, and every
`snapshot_every` frames writes the whole memory instead and empties the log. A replica that
holds a session's memory for the stored step reads only the record; any other reads snapshot and
log in one transaction and folds the frames in (`MemoryCodec.fold_frames`).

Idle TTL: each key of a session expires when no step renewed it for the TTL; the sweep (or the
next script to meet the session) drops the index entries. Times come from Redis (TIME), the
clock every replica shares. Nothing is pickled: memories and frames are the codec's bytes, the
rest JSON.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import time
from collections import OrderedDict
from collections.abc import Callable, Iterator, Sequence
from typing import Any
from urllib.parse import urlsplit

import numpy as np
import redis.asyncio as redis
from redis.asyncio.retry import Retry
from redis.backoff import NoBackoff
from redis.commands.core import AsyncScript
from redis.exceptions import ConnectionError as RedisConnectionError
from redis.exceptions import TimeoutError as RedisTimeoutError

from taskanchor.policy import MemoryCodec, Policy
from taskanchor.serving.errors import MemoryBudgetExceeded, StoreUnavailable, TooManySessions
from taskanchor.serving.sessions import (
    NEW_SESSION,
    EvictionListener,
    EvictionReason,
    Session,
    SessionLimits,
    StaleStep,
    StepReply,
    StoreStats,
    budget_full_message,
    quota_full_message,
    server_full_message,
    step_needing,
)

PREFIX = "taskanchor"
_SOCKET_TIMEOUT_S = 2.0  # a store that does not answer within this fails the call with a 503
_STATS_MAX_AGE_S = 1.0  # the counts a script returned serve stats() this long
_NO_QUOTA = 0  # max_sessions_per_key unset, as the scripts read it (a quota is >= 1)

# Shared by the scripts. ARGV[1..6]: prefix, the clock in ms ('' for Redis's TIME), ttl_ms,
# active_window_ms, the per-key quota (0 for none), the memory budget; each script's own follow.
# `evicted` collects (id, reason) pairs; a reply is {status, now, sessions, bytes, detail, ...}.
_LUA_COMMON = """
local prefix, clock = ARGV[1], ARGV[2]
local ttl, window = tonumber(ARGV[3]), tonumber(ARGV[4])
local quota, budget = tonumber(ARGV[5]), tonumber(ARGV[6])
local index, sizes, total = prefix .. ':sessions', prefix .. ':memory', prefix .. ':memory_total'
local owners = prefix .. ':owners'
local evicted = {}
local function now_ms()
  if clock ~= '' then return tonumber(clock) end  -- a test's clock
  local t = redis.call('TIME')
  return tonumber(t[1]) * 1000 + math.floor(tonumber(t[2]) / 1000)
end
local function owned(owner) return prefix .. ':owned:' .. owner end
local function stored_bytes() return tonumber(redis.call('GET', total) or '0') end
local function drop(id, reason)
  local base = prefix .. ':{' .. id .. '}:'
  redis.call('DEL', base .. 'record', base .. 'snapshot', base .. 'frames')
  local removed = redis.call('ZREM', index, id)
  local owner = redis.call('HGET', owners, id)
  if owner then
    redis.call('ZREM', owned(owner), id)
    redis.call('HDEL', owners, id)
  end
  local size = redis.call('HGET', sizes, id)
  if size then
    redis.call('HDEL', sizes, id)
    redis.call('DECRBY', total, size)
  end
  if removed == 1 and reason ~= '' then
    table.insert(evicted, id)
    table.insert(evicted, reason)
  end
  return removed
end
local function drop_all(ids, reason)
  for _, id in ipairs(ids) do drop(id, reason) end
end
local function expire_idle(now)
  local idle = redis.call('ZRANGEBYSCORE', index, '-inf', '(' .. (now - ttl))
  drop_all(idle, 'idle_ttl')
  return #idle
end
local function owner_of(id, record)
  local owner = redis.call('HGET', owners, id)
  if owner then return owner end
  local meta = redis.call('HGET', record, 'meta')  -- a record stored before owners were indexed
  local decoded = meta and cjson.decode(meta).owner or cjson.null
  return decoded == cjson.null and '' or decoded
end
local function mark_used(id, owner, now)
  redis.call('ZADD', index, now, id)
  redis.call('ZADD', owned(owner), now, id)
  redis.call('HSET', owners, id, owner)
end
local function resize(id, nbytes)
  local old = tonumber(redis.call('HGET', sizes, id) or '0')
  redis.call('HSET', sizes, id, nbytes)
  redis.call('INCRBY', total, nbytes - old)
end
local function reply(status, now, detail)  -- with the counts, so stats() needs no call of its own
  return {status, now, redis.call('ZCARD', index), stored_bytes(), detail or 0, unpack(evicted)}
end
-- Sessions that may go to make room for `owner`, least recently used first: inactive ones, and
-- with a per-key quota only the owner's own; `offset` and `count` page them.
local function evictable(owner, now, offset, count)
  local from = quota > 0 and owned(owner) or index
  return redis.call('ZRANGEBYSCORE', from, '-inf', '(' .. (now - window), 'LIMIT', offset, count)
end
-- The sessions to drop so that `extra` more bytes fit the budget, never `keep`; nil if they cannot.
local function budget_victims(owner, now, extra, keep)
  local overflow = stored_bytes() + extra - budget
  local victims, offset = {}, 0
  while overflow > 0 do
    local page = evictable(owner, now, offset, 64)
    if #page == 0 then return nil end
    for _, id in ipairs(page) do
      if overflow <= 0 then break end
      if id ~= keep then
        table.insert(victims, id)
        overflow = overflow - tonumber(redis.call('HGET', sizes, id) or '0')
      end
    end
    offset = offset + #page
  end
  return victims
end
local function evict_one(owner, now, reason)  -- false when no session may go
  local victim = evictable(owner, now, 0, 1)[1]
  if victim then drop(victim, reason) end
  return victim ~= nil
end
"""

# KEYS: record. ARGV[7..]: id, owner ('' for none), max_sessions, nbytes, field, value, ...
_ADD = (
    _LUA_COMMON
    + """
local id, owner, max_sessions, nbytes = ARGV[7], ARGV[8], tonumber(ARGV[9]), tonumber(ARGV[10])
if redis.call('EXISTS', KEYS[1]) == 1 then return reply('exists', 0) end
local now = now_ms()
expire_idle(now)
if quota > 0 and redis.call('ZCARD', owned(owner)) >= quota then
  if not evict_one(owner, now, 'key_quota') then return reply('quota_full', now) end
end
if redis.call('ZCARD', index) >= max_sessions then
  if not evict_one(owner, now, 'max_sessions') then return reply('server_full', now) end
end
if nbytes > budget then return reply('too_large', now) end
local victims = budget_victims(owner, now, nbytes, nil)
if not victims then return reply('budget_full', now) end
drop_all(victims, 'memory_budget')
redis.call('HSET', KEYS[1], 'created_at', now, 'last_used_at', now, unpack(ARGV, 11))
redis.call('PEXPIRE', KEYS[1], ttl)
mark_used(id, owner, now)
resize(id, nbytes)
return reply('ok', now)
"""
)

# KEYS: record, snapshot, frames. ARGV[7..]: id, the bytes the session holds after the step.
# Refused: nothing changed, and `detail` is the bytes it holds now.
_PREPARE = (
    _LUA_COMMON
    + """
local id, nbytes = ARGV[7], tonumber(ARGV[8])
local now = now_ms()
if redis.call('EXISTS', KEYS[1]) == 0 then
  drop(id, 'idle_ttl')  -- Redis expired its keys: drop its index entries as the sweep would
  return reply('gone', now)
end
local held = tonumber(redis.call('HGET', sizes, id) or '0')
if nbytes > budget then return reply('too_large', now, held) end
local owner = owner_of(id, KEYS[1])
local victims = budget_victims(owner, now, nbytes - held, id)
if not victims then return reply('budget_full', now, held) end
drop_all(victims, 'memory_budget')
redis.call('HSET', KEYS[1], 'last_used_at', now)
for i = 1, 3 do redis.call('PEXPIRE', KEYS[i], ttl) end
mark_used(id, owner, now)
return reply('ok', now)
"""
)

# KEYS: record, snapshot, frames. ARGV[7..]: id, nbytes, the stored next_step the commit
# follows, frame ('' for none), snapshot ('' for none), field, value, ...
_COMMIT = (
    _LUA_COMMON
    + """
local id, nbytes = ARGV[7], tonumber(ARGV[8])
local stored = redis.call('HGET', KEYS[1], 'next_step')
local now = now_ms()
if not stored then
  drop(id, 'idle_ttl')  -- Redis expired its keys: drop its index entries as the sweep would
  return reply('gone', now)
end
if stored ~= ARGV[9] then return reply('stale', now) end
local owner = owner_of(id, KEYS[1])
redis.call('HSET', KEYS[1], 'last_used_at', now, unpack(ARGV, 12))
if ARGV[11] ~= '' then
  redis.call('SET', KEYS[2], ARGV[11])
  redis.call('DEL', KEYS[3])
elseif ARGV[10] ~= '' then
  redis.call('RPUSH', KEYS[3], ARGV[10])
end
for i = 1, 3 do redis.call('PEXPIRE', KEYS[i], ttl) end
mark_used(id, owner, now)
resize(id, nbytes)
-- Concurrent steps each made room for themselves alone: shed what they overshot if inactive
-- sessions allow it, else keep the (at most a frame per step) overshoot.
local victims = budget_victims(owner, now, 0, id)
if victims then drop_all(victims, 'memory_budget') end
return reply('ok', now)
"""
)

_EXPIRE = _LUA_COMMON + "\nexpire_idle(now_ms())\nreturn reply('ok', 0)"

# ARGV[7]: id. With the counts, as every script: stats() after a close reads them.
_REMOVE = _LUA_COMMON + "\nreturn reply(drop(ARGV[7], '') == 1 and 'ok' or 'gone', 0)"


def session_keys(session_id: str) -> tuple[str, str, str]:
    """(record, snapshot, frames) of one session."""
    base = f"{PREFIX}:{{{session_id}}}:"
    return base + "record", base + "snapshot", base + "frames"


class _NoMemory:
    """The codec of a policy without memory (the reactive variant, stubs): nothing to store."""

    def memory_to_bytes(self, memory: Any) -> bytes:
        return b""

    def memory_from_bytes(self, blob: bytes) -> Any:
        return None

    def fold_frames(self, memory: Any, frames: Sequence[bytes]) -> Any:
        return None


def memory_codec(policy: Policy) -> MemoryCodec:
    """How `policy`'s memory is stored; a TypeError for a memory that cannot leave the process."""
    if isinstance(policy, MemoryCodec):
        return policy
    if policy.new_memory() is None:
        return _NoMemory()
    raise TypeError(
        f"{type(policy).__name__} keeps a memory but implements no MemoryCodec: it cannot be "
        "served with a Redis session store (use --session-store memory)"
    )


class _MemoryCache:
    """The memories this replica computed or rebuilt, by session and step, least recently used
    first: while a session stays on its replica, a step reads no memory from Redis."""

    def __init__(self, max_entries: int, max_bytes: int) -> None:
        self._entries: OrderedDict[str, tuple[int, Any, int]] = OrderedDict()
        self._max_entries, self._max_bytes, self._bytes = max_entries, max_bytes, 0

    def get(self, session_id: str, next_step: int) -> tuple[Any] | None:
        """(memory,) after `next_step` steps, None when this replica does not hold that one."""
        entry = self._entries.get(session_id)
        if entry is None or entry[0] != next_step:
            return None
        self._entries.move_to_end(session_id)
        return (entry[1],)

    def put(self, session_id: str, next_step: int, memory: Any, nbytes: int) -> None:
        self.drop(session_id)
        self._entries[session_id] = (next_step, memory, nbytes)
        self._bytes += nbytes
        while len(self._entries) > self._max_entries or self._bytes > self._max_bytes:
            self.drop(next(iter(self._entries)))

    def drop(self, session_id: str) -> None:
        entry = self._entries.pop(session_id, None)
        if entry is not None:
            self._bytes -= entry[2]


@dataclasses.dataclass(frozen=True)
class _Outcome:
    """What a script answered, its evictions reported and its counts kept."""

    status: str
    now: float  # the script's clock, unix seconds
    memory_bytes: int  # held by all sessions once the script ran
    detail: int  # for a refused step: the bytes the session holds


class RedisSessionStore:
    """The `SessionStore` of replicas sharing one Redis: the rules of `InMemorySessionStore`,
    each call one atomic script. `clock` (unix seconds) replaces Redis's TIME, for tests."""

    def __init__(
        self,
        url: str,
        limits: SessionLimits,
        snapshot_every: int,
        on_evict: EvictionListener | None = None,
        clock: Callable[[], float] | None = None,
    ) -> None:
        parts = urlsplit(url)
        self.name = f"redis://{parts.hostname}:{parts.port or 6379}{parts.path or '/0'}"
        self.limits = limits
        self.snapshot_every = snapshot_every
        self._on_evict = on_evict
        self._clock = clock
        self._redis = redis.Redis.from_url(
            url,
            socket_timeout=_SOCKET_TIMEOUT_S,
            socket_connect_timeout=_SOCKET_TIMEOUT_S,
            retry=Retry(NoBackoff(), 1),  # once more at once: a connection dropped while idle
        )
        self._add = self._redis.register_script(_ADD)
        self._prepare = self._redis.register_script(_PREPARE)
        self._commit = self._redis.register_script(_COMMIT)
        self._expire = self._redis.register_script(_EXPIRE)
        self._remove = self._redis.register_script(_REMOVE)
        self._cache = _MemoryCache(limits.max_sessions, limits.memory_budget_bytes)
        self._policy: Policy | None = None
        self._codec: MemoryCodec = _NoMemory()
        self._stats: tuple[float, StoreStats] | None = None  # (monotonic time, counts)

    # ---- the SessionStore protocol ------------------------------------------------------------

    async def bind(self, policy: Policy) -> None:
        self._codec = memory_codec(policy)
        self._policy = policy

    async def check(self) -> None:
        with self._reachable():
            await self._redis.ping()

    async def close(self) -> None:
        await self._redis.aclose()

    async def add(self, session: Session) -> Session:
        record = session_keys(session.session_id)[0]
        meta = {"instruction": session.instruction, "seed": session.seed, "owner": session.owner}
        fields = {"next_step": session.next_step, "meta": json.dumps(meta), **_state(session)}
        nbytes = session.memory_nbytes
        args = [session.session_id, _owner(session.owner), self.limits.max_sessions, nbytes]
        outcome = await self._run(self._add, [record], [*args, *_flat(fields)])
        if outcome.status == "exists":
            raise ValueError(f"session {session.session_id!r} exists already")
        self._refuse(outcome, NEW_SESSION, nbytes)
        self._cache.put(session.session_id, session.next_step, session.memory, nbytes)
        return dataclasses.replace(session, created_at=outcome.now, last_used_at=outcome.now)

    async def get(self, session_id: str) -> Session | None:
        record = session_keys(session_id)[0]
        with self._reachable():
            fields = await self._redis.hgetall(record)
        if not fields:
            self._cache.drop(session_id)
            return None
        cached = self._cache.get(session_id, int(fields[b"next_step"]))
        if cached is not None:
            return _session(session_id, fields, cached[0])
        return await self._load(session_id)

    async def prepare_step(self, session_id: str, nbytes: int) -> None:
        outcome = await self._run(
            self._prepare, list(session_keys(session_id)), [session_id, nbytes]
        )
        if outcome.status == "gone":
            self._cache.drop(session_id)  # the commit finds it gone too
        self._refuse(outcome, step_needing(nbytes), nbytes - outcome.detail)

    async def replace(self, session: Session) -> Session | None:
        keys = session_keys(session.session_id)
        frames = session.memory_frames
        snapshot = b""
        if frames > 0 and frames % self.snapshot_every == 0:
            snapshot = self._codec.memory_to_bytes(session.memory)
        fields = {"next_step": session.next_step, **_state(session)}
        args = [
            session.session_id,
            session.memory_nbytes,
            session.next_step - 1,
            session.frame or b"",
            snapshot,
        ]
        outcome = await self._run(self._commit, list(keys), [*args, *_flat(fields)])
        if outcome.status == "stale":
            current = await self.get(session.session_id)
            if current is None:
                return None
            raise StaleStep(current)
        if outcome.status != "ok":
            self._cache.drop(session.session_id)
            return None
        self._cache.put(
            session.session_id, session.next_step, session.memory, session.memory_nbytes
        )
        return dataclasses.replace(session, frame=None, last_used_at=outcome.now)

    async def remove(self, session_id: str) -> bool:
        self._cache.drop(session_id)
        return (await self._run(self._remove, [], [session_id])).status == "ok"

    async def expire_idle(self) -> int:
        with self._reachable():
            reply = await self._expire(keys=[], args=self._common_args())
        self._outcome(reply)
        return (len(reply) - 5) // 2

    async def stats(self) -> StoreStats:
        if self._stats is not None and time.monotonic() - self._stats[0] < _STATS_MAX_AGE_S:
            return self._stats[1]
        with self._reachable():
            async with self._redis.pipeline(transaction=False) as pipe:
                sessions, total = (
                    await pipe.zcard(f"{PREFIX}:sessions").get(f"{PREFIX}:memory_total").execute()
                )
        return StoreStats(sessions=int(sessions), memory_bytes=int(total or 0))

    async def sessions(self, owner: str | None, limit: int) -> list[Session]:
        """From the owner's index and the records alone: the memories are not read."""
        with self._reachable():
            ids = await self._redis.zrevrange(f"{PREFIX}:owned:{_owner(owner)}", 0, limit - 1)
            async with self._redis.pipeline(transaction=False) as pipe:
                for session_id in ids:
                    pipe.hgetall(session_keys(session_id.decode())[0])
                records = await pipe.execute()
        return [
            _session(session_id.decode(), fields, None)
            for session_id, fields in zip(ids, records, strict=True)
            if fields  # expired since the index was read
        ]

    # ---- the pieces ---------------------------------------------------------------------------

    def _common_args(self) -> list[str | int]:
        """ARGV[1..6] of every script: prefix, clock, the limits in ms and bytes."""
        limits = self.limits
        clock = "" if self._clock is None else str(round(self._clock() * 1000))
        quota = _NO_QUOTA if limits.max_sessions_per_key is None else limits.max_sessions_per_key
        ttl_ms = max(1, round(limits.idle_ttl_s * 1000))
        window_ms = round(limits.active_window_s * 1000)
        return [PREFIX, clock, ttl_ms, window_ms, quota, limits.memory_budget_bytes]

    async def _run(self, script: AsyncScript, keys: list[str], args: list[Any]) -> _Outcome:
        with self._reachable():
            reply = await script(keys=keys, args=[*self._common_args(), *args])
        return self._outcome(reply)

    def _refuse(self, outcome: _Outcome, what: str, extra: int) -> None:
        """Raise the refusal a script answered with, worded as `InMemorySessionStore` words it."""
        if outcome.status == "quota_full":
            raise TooManySessions(quota_full_message(self.limits))
        if outcome.status == "server_full":
            raise TooManySessions(server_full_message(self.limits))
        if outcome.status in ("too_large", "budget_full"):
            alone = outcome.status == "too_large"
            message = budget_full_message(self.limits, what, extra, outcome.memory_bytes, alone)
            raise MemoryBudgetExceeded(message)

    async def _load(self, session_id: str) -> Session | None:
        """The record, snapshot and log read at one instant; the memory folded in a thread."""
        record, snapshot_key, frames_key = session_keys(session_id)
        with self._reachable():
            async with self._redis.pipeline(transaction=True) as pipe:
                fields, snapshot, frames = (
                    await pipe.hgetall(record).get(snapshot_key).lrange(frames_key, 0, -1).execute()
                )
        if not fields:
            return None
        memory = await asyncio.to_thread(self._rebuild, snapshot, frames)
        session = _session(session_id, fields, memory)
        self._cache.put(session_id, session.next_step, memory, session.memory_nbytes)
        return session

    def _rebuild(self, snapshot: bytes | None, frames: Sequence[bytes]) -> Any:
        assert self._policy is not None, "bind(policy) comes before the first session"
        base = (
            self._policy.new_memory()
            if snapshot is None
            else self._codec.memory_from_bytes(snapshot)
        )
        return self._codec.fold_frames(base, frames)

    def _outcome(self, reply: Sequence[Any]) -> _Outcome:
        """A script's reply: keeps its counts for stats() and reports its evictions."""
        counts = StoreStats(sessions=int(reply[2]), memory_bytes=int(reply[3]))
        self._stats = (time.monotonic(), counts)
        for session_id, reason in zip(reply[5::2], reply[6::2], strict=True):
            self._cache.drop(session_id.decode())
            if self._on_evict is not None:
                self._on_evict(session_id.decode(), EvictionReason(reason.decode()))
        return _Outcome(
            reply[0].decode(), int(reply[1]) / 1000.0, counts.memory_bytes, int(reply[4])
        )

    @contextlib.contextmanager
    def _reachable(self) -> Iterator[None]:
        try:
            yield
        except (RedisConnectionError, RedisTimeoutError) as error:
            raise StoreUnavailable(self.name, str(error) or type(error).__name__) from None


def _owner(owner: str | None) -> str:
    """The owner as the scripts index it: '' for the anonymous caller (a key's is a digest)."""
    return "" if owner is None else owner


def _state(session: Session) -> dict[str, str | bytes]:
    """The record's fields a step changes: JSON, and the reply's actions as raw float32."""
    reply = session.last_reply
    state = {
        "memory_nbytes": session.memory_nbytes,
        "memory_frames": session.memory_frames,
        "step_growth_nbytes": session.step_growth_nbytes,
        "last_coordinate": session.last_coordinate,
        "last_observation_digest": session.last_observation_digest,
        "reply": None if reply is None else _reply_meta(reply),
    }
    actions = b"" if reply is None else np.ascontiguousarray(reply.actions, "<f4").tobytes()
    return {"state": json.dumps(state), "actions": actions}


def _reply_meta(reply: StepReply) -> dict[str, Any]:
    return {
        "step": reply.step,
        "shape": list(reply.actions.shape),
        "coordinate": reply.coordinate,
        "memory_frames": reply.memory_frames,
        "timing_ms": dict(reply.timing_ms),
    }


def _session(session_id: str, fields: dict[bytes, bytes], memory: Any) -> Session:
    meta, state = json.loads(fields[b"meta"]), json.loads(fields[b"state"])
    reply = state["reply"]
    return Session(
        session_id=session_id,
        instruction=meta["instruction"],
        seed=meta["seed"],
        owner=meta["owner"],
        memory=memory,
        memory_nbytes=state["memory_nbytes"],
        memory_frames=state["memory_frames"],
        next_step=int(fields[b"next_step"]),
        last_coordinate=state["last_coordinate"],
        last_reply=None if reply is None else _reply(session_id, reply, fields[b"actions"]),
        last_observation_digest=state["last_observation_digest"],
        # A record committed before the field was stored predicts no growth, as a new session.
        step_growth_nbytes=state.get("step_growth_nbytes", 0),
        created_at=int(fields[b"created_at"]) / 1000.0,
        last_used_at=int(fields[b"last_used_at"]) / 1000.0,
    )


def _reply(session_id: str, meta: dict[str, Any], actions: bytes) -> StepReply:
    # np.frombuffer over bytes is read-only, as a stored reply must be.
    array = np.frombuffer(actions, dtype="<f4").reshape(meta["shape"])
    return StepReply(
        session_id=session_id,
        step=meta["step"],
        actions=array,
        coordinate=meta["coordinate"],
        memory_frames=meta["memory_frames"],
        timing_ms=meta["timing_ms"],
    )


def _flat(fields: dict[str, Any]) -> list[Any]:
    """HSET's field, value, field, value, ... with numbers as text."""
    return [item for name, value in fields.items() for item in (name, _text(value))]


def _text(value: Any) -> str | bytes:
    return value if isinstance(value, bytes | str) else str(value)
