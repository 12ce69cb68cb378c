"""The in-memory session store: idle TTL on an injected clock, max sessions, memory budget,
evictions reported with their reason."""

from __future__ import annotations

import asyncio
import dataclasses

import pytest

from taskanchor.serving import EvictionReason, InMemorySessionStore, Session, SessionLimits


class Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def _session(session_id: str, nbytes: int = 10) -> Session:
    return Session(
        session_id=session_id,
        instruction="stack",
        seed=0,
        owner=None,
        memory=object(),
        memory_nbytes=nbytes,
    )


def _store(**limits):
    clock, evicted = Clock(), []
    store = InMemorySessionStore(
        SessionLimits(**limits),
        clock=clock,
        on_evict=lambda session_id, reason: evicted.append((session_id, reason)),
    )
    return store, clock, evicted


def test_idle_sessions_expire_after_the_ttl():
    async def scenario():
        store, clock, evicted = _store(idle_ttl_s=60)
        a = await store.add(_session("a"))
        await store.add(_session("b"))
        assert (a.created_at, a.last_used_at) == (1000.0, 1000.0)
        clock.now += 50
        used = await store.replace(dataclasses.replace(a, next_step=1))  # a is used, b is not
        assert used.last_used_at == 1050.0 and used.next_step == 1
        clock.now += 20  # b idle 70 s, a idle 20 s
        assert await store.get("b") is None
        assert (await store.get("a")).next_step == 1
        assert evicted == [("b", EvictionReason.IDLE_TTL)]
        clock.now += 61
        assert await store.expire_idle() == 1
        assert evicted[-1] == ("a", EvictionReason.IDLE_TTL)
        assert (await store.stats()).sessions == 0
        assert await store.replace(used) is None  # gone: the service answers 404

    asyncio.run(scenario())


def test_max_sessions_evicts_the_least_recently_used():
    async def scenario():
        store, clock, evicted = _store(max_sessions=2)
        a = await store.add(_session("a"))
        clock.now += 1
        await store.add(_session("b"))
        clock.now += 1
        await store.replace(dataclasses.replace(a, next_step=1))  # a is the most recently used
        await store.add(_session("c"))
        assert evicted == [("b", EvictionReason.MAX_SESSIONS)]
        assert await store.get("b") is None
        assert await store.get("a") is not None and await store.get("c") is not None
        assert (await store.stats()).sessions == 2

    asyncio.run(scenario())


def test_memory_budget_evicts_least_recently_used_and_counts_bytes():
    async def scenario():
        store, _, evicted = _store(memory_budget_bytes=100)
        a = await store.add(_session("a", 30))
        await store.add(_session("b", 30))
        assert (await store.stats()).memory_bytes == 60
        grown = await store.replace(dataclasses.replace(a, memory_nbytes=60, next_step=1))  # grows
        assert grown is not None and (await store.stats()).memory_bytes == 90
        await store.add(_session("c", 30))  # 120 > 100: b, the least recently used, goes
        assert evicted == [("b", EvictionReason.MEMORY_BUDGET)]
        assert (await store.stats()).memory_bytes == 90
        # A session whose memory alone exceeds the budget cannot be kept; the others stay.
        too_big = dataclasses.replace(grown, memory_nbytes=101, next_step=2)
        assert await store.replace(too_big) is None
        assert evicted[-1] == ("a", EvictionReason.MEMORY_BUDGET)
        assert await store.add(_session("d", 101)) is None
        assert evicted[-1] == ("d", EvictionReason.MEMORY_BUDGET)
        assert (await store.stats()).memory_bytes == 30
        assert await store.remove("c") is True and await store.remove("c") is False
        assert (await store.stats()).memory_bytes == 0

    asyncio.run(scenario())


def test_limits_are_validated():
    for bad in ({"idle_ttl_s": 0}, {"max_sessions": 0}, {"memory_budget_bytes": 0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            SessionLimits(**bad)


def test_evictions_are_counted_in_the_metrics(start_server):
    with start_server(sessions=SessionLimits(max_sessions=2)) as server:
        client = server.client
        ids = [server.create(client, seed=i) for i in range(3)]
        assert client.get(f"/v1/sessions/{ids[0]}").status_code == 404
        metrics = server.metrics()
    assert 'taskanchor_sessions_evicted_total{reason="max_sessions"} 1.0' in metrics
    assert "taskanchor_sessions_created_total 3.0" in metrics
    assert "taskanchor_active_sessions 2.0" in metrics
