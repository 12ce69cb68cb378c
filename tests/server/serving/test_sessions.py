"""The session stores' rules, each scenario run on the in-memory store and on the Redis store
(a real redis-server; its scripts read the test's clock in place of Redis's TIME): max sessions,
per-key quotas and the memory budget evict only inactive sessions (with quotas, only the
caller's own) and refuse otherwise with the same message; a step is refused before it outgrows
the budget, with nothing changed; a commit keeps its session past the budget; evictions are
reported with their reason. The idle TTL, which Redis enforces by key expiry on its own clock,
is checked here on the in-memory store and in real time on Redis in test_redis_store."""

from __future__ import annotations

import asyncio
import dataclasses
import time
from collections.abc import Awaitable, Callable, Iterator
from typing import Any

import pytest
from support.redis_process import RedisProcess, running_redis

from taskanchor.serving import EvictionReason, InMemorySessionStore, Session, SessionLimits
from taskanchor.serving.errors import MemoryBudgetExceeded, TooManySessions
from taskanchor.serving.redis_store import RedisSessionStore
from taskanchor.serving.sessions import SessionStore, StoreStats


class Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


class NoMemoryPolicy:
    """What the Redis store asks of a policy whose memory it need not store."""

    def new_memory(self) -> None:
        return None


@pytest.fixture(scope="module")
def redis_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RedisProcess]:
    with running_redis(tmp_path_factory.mktemp("redis")) as server:
        yield server


@pytest.fixture(params=["memory", "redis"])
def backend(request: pytest.FixtureRequest) -> str:
    """'memory', or the URL of an emptied redis-server: the store a scenario runs on."""
    if request.param == "memory":
        return "memory"
    server: RedisProcess = request.getfixturevalue("redis_server")
    server.client().flushall()
    return server.url


def _new_store(backend: str, limits: SessionLimits, clock: Clock, evicted: list) -> SessionStore:
    def listener(session_id: str, reason: EvictionReason) -> None:
        evicted.append((session_id, reason))

    if backend == "memory":
        return InMemorySessionStore(limits, clock=clock, on_evict=listener)
    return RedisSessionStore(backend, limits, 8, on_evict=listener, clock=clock)


Scenario = Callable[[SessionStore, Clock, list[tuple[str, EvictionReason]]], Awaitable[None]]


def _run(backend: str, scenario: Scenario, **limits: Any) -> None:
    """scenario(store, clock, evictions) on a new store on `backend` with these limits."""

    async def opened() -> None:
        clock, evicted = Clock(), []
        store = _new_store(backend, SessionLimits(**limits), clock, evicted)
        await store.bind(NoMemoryPolicy())  # type: ignore[arg-type]
        try:
            await scenario(store, clock, evicted)
        finally:
            await store.close()

    asyncio.run(opened())


def _session(session_id: str, nbytes: int = 10) -> Session:
    return Session(
        session_id=session_id,
        instruction="stack",
        seed=0,
        owner=None,
        memory=object(),
        memory_nbytes=nbytes,
    )


def test_idle_sessions_expire_after_the_ttl():
    async def scenario(store, clock, evicted):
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

    _run("memory", scenario, idle_ttl_s=60)


def test_max_sessions_evicts_the_least_recently_used_inactive_session(backend):
    async def scenario(store, clock, evicted):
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

    _run(backend, scenario, max_sessions=2, active_window_s=10)


def test_a_full_server_of_active_sessions_refuses_instead_of_evicting(backend):
    async def scenario(store, clock, evicted):
        await store.add(_session("a"))
        await store.add(_session("b"))
        clock.now += 5
        with pytest.raises(TooManySessions, match="limit of 2 sessions"):
            await store.add(_session("c"))
        assert evicted == [] and (await store.stats()).sessions == 2

    _run(backend, scenario, max_sessions=2, active_window_s=10)


def _owned(session_id: str, owner: str, nbytes: int = 10) -> Session:
    return dataclasses.replace(_session(session_id, nbytes), owner=owner)


def test_a_key_at_its_quota_evicts_only_its_own_inactive_sessions(backend):
    async def scenario(store, clock, evicted):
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

    _run(backend, scenario, max_sessions=4, max_sessions_per_key=2, active_window_s=10)


def test_with_quotas_the_server_limit_never_evicts_another_keys_session(backend):
    async def scenario(store, clock, evicted):
        await store.add(_owned("k1-a", "k1"))
        await store.add(_owned("k1-b", "k1"))
        clock.now += 1
        await store.add(_owned("k2-a", "k2"))
        clock.now += 60  # all inactive, k1's the least recently used
        with pytest.raises(TooManySessions, match="owned by other API keys"):
            await store.add(_owned("k3-a", "k3"))
        await store.add(_owned("k2-b", "k2"))  # k2 may make room with its own session
        assert evicted == [("k2-a", EvictionReason.MAX_SESSIONS)]

    _run(backend, scenario, max_sessions=3, max_sessions_per_key=2, active_window_s=10)


def test_memory_budget_evicts_inactive_sessions_and_refuses_when_it_cannot(backend):
    async def scenario(store, clock, evicted):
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

    _run(backend, scenario, memory_budget_bytes=100, active_window_s=10)


def test_preparing_a_step_marks_the_session_active(backend):
    async def scenario(store, clock, evicted):
        await store.add(_session("a"))
        await store.add(_session("b"))
        clock.now += 20
        await store.prepare_step("a", 10)  # a's step is being computed
        await store.add(_session("c"))
        assert evicted == [("b", EvictionReason.MAX_SESSIONS)]

    _run(backend, scenario, max_sessions=2, active_window_s=10)


def test_a_refused_step_changes_nothing(backend):
    async def scenario(store, clock, evicted):
        await store.add(_session("a", 40))
        await store.add(_session("b", 40))
        clock.now += 5  # both active: neither may go for a's step
        before = await store.get("a")
        with pytest.raises(MemoryBudgetExceeded, match="holds 80 bytes") as refused:
            await store.prepare_step("a", 70)
        assert refused.value.http_status == 507
        assert await store.get("a") == before
        assert evicted == [] and await store.stats() == StoreStats(sessions=2, memory_bytes=80)
        clock.now += 6  # had the refusal marked a used, b alone would be inactive now
        await store.add(_session("c", 30))
        assert evicted == [("a", EvictionReason.MEMORY_BUDGET)]
        await store.prepare_step("a", 70)  # gone: nothing to prepare, the commit finds it gone

    _run(backend, scenario, memory_budget_bytes=100, active_window_s=10)


def test_a_commit_keeps_its_session_past_the_budget(backend):
    async def scenario(store, clock, evicted):
        a = await store.add(_session("a", 30))
        await store.add(_session("b", 30))
        clock.now += 20  # a and b inactive
        await store.add(_session("c", 30))
        # Steps that overshot together: the commit sheds the overshoot among inactive others.
        a = await store.replace(dataclasses.replace(a, memory_nbytes=60, next_step=1))
        assert evicted == [("b", EvictionReason.MEMORY_BUDGET)]
        assert (await store.stats()).memory_bytes == 90
        # Past the budget by itself, c active: kept whole, nothing evicted.
        a = await store.replace(dataclasses.replace(a, memory_nbytes=150, next_step=2))
        assert a is not None and (await store.get("a")).memory_nbytes == 150
        assert await store.get("c") is not None and len(evicted) == 1
        assert (await store.stats()).memory_bytes == 180
        with pytest.raises(MemoryBudgetExceeded, match="smaller than one session"):
            await store.prepare_step("a", 150)

    _run(backend, scenario, memory_budget_bytes=100, active_window_s=10)


def test_with_quotas_the_budget_evicts_only_the_callers_own_sessions(backend):
    async def scenario(store, clock, evicted):
        await store.add(_owned("k1-a", "k1", 60))
        clock.now += 20  # k1-a inactive, but another key's
        with pytest.raises(MemoryBudgetExceeded, match="holds 60 bytes"):
            await store.add(_owned("k2-a", "k2", 60))
        await store.add(_owned("k2-a", "k2", 30))
        clock.now += 20
        await store.add(_owned("k2-b", "k2", 30))
        assert evicted == [("k2-a", EvictionReason.MEMORY_BUDGET)]  # not k1-a, older
        assert await store.get("k1-a") is not None

    _run(backend, scenario, max_sessions_per_key=2, memory_budget_bytes=100, active_window_s=10)


def test_every_store_words_its_refusals_alike(backend):
    async def scenario(store, clock, evicted):
        await store.add(_owned("k1-a", "k1"))
        with pytest.raises(TooManySessions) as quota:
            await store.add(_owned("k1-b", "k1"))
        await store.add(_owned("k2-a", "k2"))
        with pytest.raises(TooManySessions) as full:
            await store.add(_owned("k3-a", "k3"))
        await store.remove("k2-a")
        with pytest.raises(MemoryBudgetExceeded) as large:
            await store.add(_owned("k3-a", "k3", 101))
        with pytest.raises(MemoryBudgetExceeded) as step:
            await store.prepare_step("k1-a", 120)
        assert quota.value.http_status == full.value.http_status == 429
        assert quota.value.message == (
            "this API key holds its quota of 1 sessions (--max-sessions-per-key), each used in "
            "the last 10 s: close one (DELETE /v1/sessions/{id}) or retry once one has been idle "
            "that long"
        )
        assert full.value.message == (
            "the server holds its limit of 2 sessions (--max-sessions), each used in the last "
            "10 s, or owned by other API keys: close a session or retry later"
        )
        assert large.value.message == (
            "a new session needs 101 more bytes of session memory; the server's budget of 100 "
            "bytes (--memory-budget-mb) is smaller than one session of that size. Nothing was "
            "computed or changed: close the session and start a smaller episode"
        )
        assert step.value.message.startswith(
            "this step (the session would hold 120 bytes) needs 110 more bytes"
        )

    limits = dict(max_sessions=2, max_sessions_per_key=1, memory_budget_bytes=100)
    _run(backend, scenario, active_window_s=10, **limits)


def test_the_record_keeps_what_the_last_step_added(backend):
    async def scenario(store, clock, evicted):
        a = await store.add(_session("a", 10))
        grown = dataclasses.replace(a, memory_nbytes=74, step_growth_nbytes=64, next_step=1)
        await store.replace(grown)
        assert (await store.get("a")).step_growth_nbytes == 64

    _run(backend, scenario)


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


def test_a_callers_sessions_are_listed_most_recent_first(backend):
    async def scenario(store, clock, evicted):
        for name, owner in (("a", "k1"), ("b", "k2"), ("c", "k1")):
            await store.add(dataclasses.replace(_session(name), owner=owner))
            clock.now += 1
        a = await store.get("a")
        await store.replace(dataclasses.replace(a, next_step=1))  # a is now the most recent
        listed = await store.sessions("k1", 10)
        assert [(s.session_id, s.next_step) for s in listed] == [("a", 1), ("c", 0)]
        assert [s.session_id for s in await store.sessions("k1", 1)] == ["a"]
        assert [s.session_id for s in await store.sessions("k2", 10)] == ["b"]
        assert await store.sessions(None, 10) == []

    _run(backend, scenario)
