"""Sessions in Redis, shared by replicas: whichever replica a step reaches carries the episode on.

Keys of one session share the hash tag `{id}`, so a Redis Cluster keeps them on one shard:

    taskanchor:{id}:record    hash: next_step, the fixed fields (meta), the step's state and the
                              reply kept for a repeated step (JSON; its actions as raw float32)
    taskanchor:{id}:snapshot  the whole memory at a multiple of `snapshot_every` frames
    taskanchor:{id}:frames    list: the frames appended since that snapshot, oldest first

and, for the limits, `taskanchor:sessions` (zset: id -> last use in ms), `taskanchor:memory`
(hash: id -> memory bytes) and `taskanchor:memory_total`.

A commit is one Lua script, so it is atomic and never half-written: it writes only if the
stored next_step is the step it followed (another replica that committed this step first wins,
and the loser answers with the stored reply), appends the step's frame to the log, and every
`snapshot_every` frames writes the whole memory instead and empties the log. A replica that
holds a session's memory for the stored step reads only the record; any other reads snapshot and
log in one transaction and folds the frames in (`MemoryCodec.fold_frames`).

Idle TTL: each key of a session expires when no commit renewed it for the TTL; the sweep drops
the index entries. Times come from Redis (TIME), the clock every replica shares. Nothing is
pickled: memories and frames are the codec's bytes, the rest JSON.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import time
from collections import OrderedDict
from collections.abc import Iterator, Sequence
from typing import Any
from urllib.parse import urlsplit

import numpy as np
import redis.asyncio as redis
from redis.asyncio.retry import Retry
from redis.backoff import NoBackoff
from redis.exceptions import ConnectionError as RedisConnectionError
from redis.exceptions import TimeoutError as RedisTimeoutError

from taskanchor.policy import MemoryCodec, Policy
from taskanchor.serving.errors import StoreUnavailable
from taskanchor.serving.sessions import (
    EvictionListener,
    EvictionReason,
    Session,
    SessionLimits,
    StaleStep,
    StepReply,
    StoreStats,
)

PREFIX = "taskanchor"
_SOCKET_TIMEOUT_S = 2.0  # a store that does not answer within this fails the call with a 503
_STATS_MAX_AGE_S = 1.0  # the counts a script returned serve stats() this long

# Shared by the scripts: ARGV[1] is the key prefix; `evicted` collects (id, reason) pairs.
_LUA_COMMON = """
local prefix = ARGV[1]
local index, sizes, total = prefix .. ':sessions', prefix .. ':memory', prefix .. ':memory_total'
local evicted = {}
local function now_ms()
  local t = redis.call('TIME')
  return tonumber(t[1]) * 1000 + math.floor(tonumber(t[2]) / 1000)
end
local function drop(id, reason)
  local base = prefix .. ':{' .. id .. '}:'
  redis.call('DEL', base .. 'record', base .. 'snapshot', base .. 'frames')
  local removed = redis.call('ZREM', index, id)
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
local function expire_idle(now, ttl)
  local idle = redis.call('ZRANGEBYSCORE', index, '-inf', '(' .. (now - ttl))
  for _, id in ipairs(idle) do drop(id, 'idle_ttl') end
  return #idle
end
local function touch(id, now, nbytes)
  redis.call('ZADD', index, now, id)
  local old = tonumber(redis.call('HGET', sizes, id) or '0')
  redis.call('HSET', sizes, id, nbytes)
  redis.call('INCRBY', total, nbytes - old)
end
local function reply(status, now)  -- with the counts, so stats() needs no call of its own
  local bytes = tonumber(redis.call('GET', total) or '0')
  return {status, now, redis.call('ZCARD', index), bytes, unpack(evicted)}
end
local function enforce_budget(id, nbytes, budget)
  if nbytes > budget then drop(id, 'memory_budget') end
  while tonumber(redis.call('GET', total) or '0') > budget do
    drop(redis.call('ZRANGE', index, 0, 0)[1], 'memory_budget')
  end
end
"""

# KEYS: record. ARGV: prefix, id, ttl_ms, max_sessions, budget, nbytes, field, value, ...
_ADD = (
    _LUA_COMMON
    + """
local id, ttl, nbytes = ARGV[2], tonumber(ARGV[3]), tonumber(ARGV[6])
if redis.call('EXISTS', KEYS[1]) == 1 then return redis.error_reply('session exists') end
local now = now_ms()
expire_idle(now, ttl)
while redis.call('ZCARD', index) >= tonumber(ARGV[4]) do
  drop(redis.call('ZRANGE', index, 0, 0)[1], 'max_sessions')
end
redis.call('HSET', KEYS[1], 'created_at', now, 'last_used_at', now, unpack(ARGV, 7))
redis.call('PEXPIRE', KEYS[1], ttl)
touch(id, now, nbytes)
enforce_budget(id, nbytes, tonumber(ARGV[5]))
return reply(redis.call('EXISTS', KEYS[1]) == 1 and 'ok' or 'gone', now)
"""
)

# KEYS: record, snapshot, frames. ARGV: prefix, id, ttl_ms, budget, nbytes, the stored next_step
# the commit follows, frame ('' for none), snapshot ('' for none), field, value, ...
_COMMIT = (
    _LUA_COMMON
    + """
local id, ttl, nbytes = ARGV[2], tonumber(ARGV[3]), tonumber(ARGV[5])
local stored = redis.call('HGET', KEYS[1], 'next_step')
if not stored then return reply('gone', 0) end
if stored ~= ARGV[6] then return reply('stale', 0) end
local now = now_ms()
redis.call('HSET', KEYS[1], 'last_used_at', now, unpack(ARGV, 9))
if ARGV[8] ~= '' then
  redis.call('SET', KEYS[2], ARGV[8])
  redis.call('DEL', KEYS[3])
elseif ARGV[7] ~= '' then
  redis.call('RPUSH', KEYS[3], ARGV[7])
end
for i = 1, 3 do redis.call('PEXPIRE', KEYS[i], ttl) end
touch(id, now, nbytes)
enforce_budget(id, nbytes, tonumber(ARGV[4]))
return reply(redis.call('EXISTS', KEYS[1]) == 1 and 'ok' or 'gone', now)
"""
)

# ARGV: prefix, ttl_ms.
_EXPIRE = _LUA_COMMON + "\nexpire_idle(now_ms(), tonumber(ARGV[2]))\nreturn reply('ok', 0)"

# ARGV: prefix, id.
_REMOVE = _LUA_COMMON + "\nreturn drop(ARGV[2], '')"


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


class RedisSessionStore:
    def __init__(
        self,
        url: str,
        limits: SessionLimits,
        snapshot_every: int,
        on_evict: EvictionListener | None = None,
    ) -> None:
        parts = urlsplit(url)
        self.name = f"redis://{parts.hostname}:{parts.port or 6379}{parts.path or '/0'}"
        self.limits = limits
        self.snapshot_every = snapshot_every
        self._on_evict = on_evict
        self._redis = redis.Redis.from_url(
            url,
            socket_timeout=_SOCKET_TIMEOUT_S,
            socket_connect_timeout=_SOCKET_TIMEOUT_S,
            retry=Retry(NoBackoff(), 1),  # once more at once: a connection dropped while idle
        )
        self._add = self._redis.register_script(_ADD)
        self._commit = self._redis.register_script(_COMMIT)
        self._expire = self._redis.register_script(_EXPIRE)
        self._remove = self._redis.register_script(_REMOVE)
        self._cache = _MemoryCache(limits.max_sessions, limits.memory_budget_bytes)
        self._policy: Policy | None = None
        self._codec: MemoryCodec = _NoMemory()
        self._stats: tuple[float, StoreStats] | None = None  # (monotonic time, counts)

    @property
    def _ttl_ms(self) -> int:
        return max(1, round(self.limits.idle_ttl_s * 1000))

    # ---- the SessionStore protocol ------------------------------------------------------------

    async def bind(self, policy: Policy) -> None:
        self._codec = memory_codec(policy)
        self._policy = policy

    async def check(self) -> None:
        with self._reachable():
            await self._redis.ping()

    async def close(self) -> None:
        await self._redis.aclose()

    async def add(self, session: Session) -> Session | None:
        record = session_keys(session.session_id)[0]
        meta = {"instruction": session.instruction, "seed": session.seed, "owner": session.owner}
        fields = {"next_step": session.next_step, "meta": json.dumps(meta), **_state(session)}
        args = [self.limits.max_sessions, self.limits.memory_budget_bytes, session.memory_nbytes]
        with self._reachable():
            reply = await self._add(
                keys=[record],
                args=[PREFIX, session.session_id, self._ttl_ms, *args, *_flat(fields)],
            )
        status, now = self._outcome(reply)
        if status != "ok":
            return None
        self._cache.put(
            session.session_id, session.next_step, session.memory, session.memory_nbytes
        )
        return dataclasses.replace(session, created_at=now, last_used_at=now)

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

    async def replace(self, session: Session) -> Session | None:
        keys = session_keys(session.session_id)
        frames = session.memory_frames
        snapshot = b""
        if frames > 0 and frames % self.snapshot_every == 0:
            snapshot = self._codec.memory_to_bytes(session.memory)
        fields = {"next_step": session.next_step, **_state(session)}
        args = [
            self.limits.memory_budget_bytes,
            session.memory_nbytes,
            session.next_step - 1,
            session.frame or b"",
            snapshot,
        ]
        with self._reachable():
            reply = await self._commit(
                keys=list(keys),
                args=[PREFIX, session.session_id, self._ttl_ms, *args, *_flat(fields)],
            )
        status, now = self._outcome(reply)
        if status == "stale":
            current = await self.get(session.session_id)
            if current is None:
                return None
            raise StaleStep(current)
        if status != "ok":
            self._cache.drop(session.session_id)
            return None
        self._cache.put(
            session.session_id, session.next_step, session.memory, session.memory_nbytes
        )
        return dataclasses.replace(session, frame=None, last_used_at=now)

    async def remove(self, session_id: str) -> bool:
        self._cache.drop(session_id)
        with self._reachable():
            return bool(await self._remove(keys=[], args=[PREFIX, session_id]))

    async def expire_idle(self) -> int:
        with self._reachable():
            reply = await self._expire(keys=[], args=[PREFIX, self._ttl_ms])
        self._outcome(reply)
        return (len(reply) - 4) // 2

    async def stats(self) -> StoreStats:
        if self._stats is not None and time.monotonic() - self._stats[0] < _STATS_MAX_AGE_S:
            return self._stats[1]
        with self._reachable():
            async with self._redis.pipeline(transaction=False) as pipe:
                sessions, total = (
                    await pipe.zcard(f"{PREFIX}:sessions").get(f"{PREFIX}:memory_total").execute()
                )
        return StoreStats(sessions=int(sessions), memory_bytes=int(total or 0))

    # ---- the pieces ---------------------------------------------------------------------------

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

    def _outcome(self, reply: Sequence[Any]) -> tuple[str, float]:
        """(status, Redis's time in unix seconds) of a script's reply; keeps its counts for
        stats() and reports its evictions."""
        counts = StoreStats(sessions=int(reply[2]), memory_bytes=int(reply[3]))
        self._stats = (time.monotonic(), counts)
        for session_id, reason in zip(reply[4::2], reply[5::2], strict=True):
            self._cache.drop(session_id.decode())
            if self._on_evict is not None:
                self._on_evict(session_id.decode(), EvictionReason(reason.decode()))
        return reply[0].decode(), int(reply[1]) / 1000.0

    @contextlib.contextmanager
    def _reachable(self) -> Iterator[None]:
        try:
            yield
        except (RedisConnectionError, RedisTimeoutError) as error:
            raise StoreUnavailable(self.name, str(error) or type(error).__name__) from None


def _state(session: Session) -> dict[str, str | bytes]:
    """The record's fields a step changes: JSON, and the reply's actions as raw float32."""
    reply = session.last_reply
    state = {
        "memory_nbytes": session.memory_nbytes,
        "memory_frames": session.memory_frames,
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
