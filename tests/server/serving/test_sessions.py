"""The in-memory session store: idle TTL on an injected clock, max sessions, per-key quotas and
the memory budget, which evict only inactive sessions (with quotas, only the caller's own) and
refuse otherwise; evictions reported with their reason."""

from __future__ import annotations

import asyncio
import dataclasses
import time

import pytest

from taskanchor.serving import EvictionReason, InMemorySessionStore, Session, SessionLimits
from taskanchor.serving.errors import MemoryBudgetExceeded, TooManySessions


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


def test_max_sessions_evicts_the_least_recently_used_inactive_session():
    async def scenario():
        store, clock, evicted = _store(max_sessions=2, active_window_s=10)
        a = await store.add(_session("a"))
        clock.now += 1
        await store.add(_session("b"))
        clock.now += 1
        await store.replace(dataclasses.replace(a, next_step=1))  # a is the most recently used
        clock.now += 10  # b idle 11 s: inactive; a idle 10 s: still active
        await store.add(_session("c"))
        assert evicted == [("b", EvictionReason.MAX_SESSIONS)]
        assert await store.get("b") is None
        assert await store.get("a") is not None and await store.get("c") is not None
        assert (await store.stats()).sessions == 2

    asyncio.run(scenario())


def test_a_full_server_of_active_sessions_refuses_instead_of_evicting():
    async def scenario():
        store, clock, evicted = _store(max_sessions=2, active_window_s=10)
        await store.add(_session("a"))
        await store.add(_session("b"))
        clock.now += 5
        with pytest.raises(TooManySessions, match="limit of 2 sessions"):
            await store.add(_session("c"))
        assert evicted == [] and (await store.stats()).sessions == 2

    asyncio.run(scenario())


def _owned(session_id: str, owner: str, nbytes: int = 10) -> Session:
    return dataclasses.replace(_session(session_id, nbytes), owner=owner)


def test_a_key_at_its_quota_evicts_only_its_own_inactive_sessions():
    async def scenario():
        store, clock, evicted = _store(max_sessions=4, max_sessions_per_key=2, active_window_s=10)
        await store.add(_owned("k1-a", "k1"))  # k1's sessions are the least recently used
        await store.add(_owned("k1-b", "k1"))
        clock.now += 1
        await store.add(_owned("k2-a", "k2"))
        await store.add(_owned("k2-b", "k2"))
        with pytest.raises(TooManySessions, match="quota of 2 sessions"):
            await store.add(_owned("k2-c", "k2"))  # k2's two are active
        clock.now += 20  # every session inactive now
        await store.add(_owned("k2-c", "k2"))
        assert evicted == [("k2-a", EvictionReason.KEY_QUOTA)]  # not k1's older sessions
        for sid in ("k1-a", "k1-b", "k2-b", "k2-c"):
            assert await store.get(sid) is not None

    asyncio.run(scenario())


def test_with_quotas_the_server_limit_never_evicts_another_keys_session():
    async def scenario():
        store, clock, evicted = _store(max_sessions=3, max_sessions_per_key=2, active_window_s=10)
        await store.add(_owned("k1-a", "k1"))
        await store.add(_owned("k1-b", "k1"))
        clock.now += 1
        await store.add(_owned("k2-a", "k2"))
        clock.now += 60  # all inactive, k1's the least recently used
        with pytest.raises(TooManySessions, match="owned by other API keys"):
            await store.add(_owned("k3-a", "k3"))
        await store.add(_owned("k2-b", "k2"))  # k2 may make room with its own session
        assert evicted == [("k2-a", EvictionReason.MAX_SESSIONS)]

    asyncio.run(scenario())


def test_memory_budget_evicts_inactive_sessions_and_refuses_when_it_cannot():
    async def scenario():
        store, clock, evicted = _store(memory_budget_bytes=100, active_window_s=10)
        a = await store.add(_session("a", 30))
        await store.add(_session("b", 30))
        assert (await store.stats()).memory_bytes == 60
        clock.now += 20
        grown = await store.replace(dataclasses.replace(a, memory_nbytes=60, next_step=1))
        assert grown is not None and (await store.stats()).memory_bytes == 90
        await store.add(_session("c", 30))  # 120 > 100: b, inactive and least recent, goes
        assert evicted == [("b", EvictionReason.MEMORY_BUDGET)]
        assert (await store.stats()).memory_bytes == 90
        # a and c are active: a step that would grow a past the budget is refused up front,
        # and the session stays as it was.
        with pytest.raises(MemoryBudgetExceeded, match="budget of 100 bytes") as refused:
            await store.prepare_step("a", 80)
        assert "retry later" in refused.value.message
        assert (await store.get("a")).memory_nbytes == 60
        with pytest.raises(MemoryBudgetExceeded, match="smaller than one session"):
            await store.prepare_step("a", 101)
        with pytest.raises(MemoryBudgetExceeded, match="smaller than one session"):
            await store.add(_session("d", 101))
        assert len(evicted) == 1 and (await store.stats()).memory_bytes == 90
        assert await store.remove("c") is True and await store.remove("c") is False
        await store.prepare_step("a", 80)  # room now
        assert (await store.stats()).memory_bytes == 60
        assert await store.remove("a") is True
        assert (await store.stats()).memory_bytes == 0

    asyncio.run(scenario())


def test_preparing_a_step_marks_the_session_active():
    async def scenario():
        store, clock, evicted = _store(max_sessions=2, active_window_s=10)
        await store.add(_session("a"))
        await store.add(_session("b"))
        clock.now += 20
        await store.prepare_step("a", 10)  # a's step is being computed
        await store.add(_session("c"))
        assert evicted == [("b", EvictionReason.MAX_SESSIONS)]

    asyncio.run(scenario())


def test_limits_are_validated():
    for bad in (
        {"idle_ttl_s": 0},
        {"max_sessions": 0},
        {"memory_budget_bytes": 0},
        {"max_sessions_per_key": 0},
        {"active_window_s": 0},
    ):
        with pytest.raises(ValueError, match=next(iter(bad))):
            SessionLimits(**bad)


def test_evictions_are_counted_in_the_metrics(start_server):
    with start_server(sessions=SessionLimits(max_sessions=2, active_window_s=0.05)) as server:
        client = server.client
        ids = [server.create(client, seed=i) for i in range(2)]
        time.sleep(0.1)  # both inactive now
        ids.append(server.create(client, seed=2))
        assert client.get(f"/v1/sessions/{ids[0]}").status_code == 404
        metrics = server.metrics()
    assert 'taskanchor_sessions_evicted_total{reason="max_sessions"} 1.0' in metrics
    assert "taskanchor_sessions_created_total 3.0" in metrics
    assert "taskanchor_active_sessions 2.0" in metrics
