"""The Redis session store against a real redis-server: a memory rebuilt by another replica from
snapshot + logged frames equals the one the steps returned, a commit that lost its race raises
`StaleStep`, the limits hold on Redis's clock and through a server's act, and an unreachable
Redis is a `StoreUnavailable`. The limits' rules, scenario by scenario, are in test_sessions."""

from __future__ import annotations

import asyncio
import dataclasses
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from support.redis_process import RedisProcess, running_redis
from support.tiny_policy import tiny_loader, tiny_observation

from taskanchor.policy import Policy, PolicyInput, load_policy
from taskanchor.serving import EvictionReason, Session, SessionLimits, step_noise_seed
from taskanchor.serving.errors import MemoryBudgetExceeded, StoreUnavailable, TooManySessions
from taskanchor.serving.redis_store import RedisSessionStore, memory_codec
from taskanchor.serving.sessions import StaleStep, StepReply, StoreStats
from taskanchor_client import codec

from .conftest import INSTRUCTION, make_observation


@pytest.fixture(scope="module")
def redis_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RedisProcess]:
    with running_redis(tmp_path_factory.mktemp("redis")) as server:
        yield server


@pytest.fixture(scope="module")
def policy() -> Policy:
    return load_policy("default", device="cpu")


@pytest.fixture(autouse=True)
def empty_redis(redis_server: RedisProcess) -> None:
    redis_server.client().flushall()


def _store(url: str, policy: Policy, snapshot_every: int = 3, **limits: Any) -> RedisSessionStore:
    evictions: list[tuple[str, EvictionReason]] = []
    store = RedisSessionStore(
        url,
        SessionLimits(**limits),
        snapshot_every,
        on_evict=lambda session_id, reason: evictions.append((session_id, reason)),
    )
    store.evictions = evictions  # type: ignore[attr-defined]
    return store


async def _bound(store: RedisSessionStore, policy: Policy) -> RedisSessionStore:
    await store.bind(policy)
    return store


def _new_session(policy: Policy, session_id: str = "a" * 32) -> Session:
    memory = policy.new_memory()
    return Session(
        session_id=session_id,
        instruction=INSTRUCTION,
        seed=7,
        owner=None,
        memory=memory,
        memory_nbytes=policy.memory_nbytes(memory),
    )


def _stepped(policy: Policy, session: Session, rng: np.random.Generator) -> Session:
    """The record the service commits after one step of `session`."""
    observation = make_observation(rng)
    (output,) = policy.act_batch(
        [
            PolicyInput(
                images=observation["images"],
                state=observation["state"],
                instruction=session.instruction,
                memory=session.memory,
                noise_seed=step_noise_seed(session.seed, session.next_step),
            )
        ]
    )
    reply = StepReply(
        session.session_id, session.next_step, output.actions, output.coordinate, 1, {"infer": 1.0}
    )
    return dataclasses.replace(
        session,
        memory=output.memory,
        memory_frames=output.memory_frames,
        next_step=session.next_step + 1,
        last_coordinate=output.coordinate,
        last_reply=reply,
        last_observation_digest=f"digest-{session.next_step}",
        frame=output.frame,
    )


@pytest.mark.parametrize("steps", [0, 2, 3, 7])
def test_another_replica_rebuilds_the_same_memory(redis_server, policy, steps):
    async def scenario() -> None:
        mine = await _bound(_store(redis_server.url, policy), policy)
        theirs = await _bound(_store(redis_server.url, policy), policy)  # an empty cache
        session = await mine.add(_new_session(policy))
        rng = np.random.default_rng(steps)
        for _ in range(steps):
            session = await mine.replace(_stepped(policy, session, rng))
        picked_up = await theirs.get(session.session_id)
        assert picked_up.next_step == steps == picked_up.memory_frames
        assert picked_up.memory.frames == steps
        assert torch.equal(picked_up.memory.s1, session.memory.s1)
        assert torch.equal(picked_up.memory.s2, session.memory.s2)
        assert picked_up.memory.tokens == session.memory.tokens
        if steps:
            assert np.array_equal(picked_up.last_reply.actions, session.last_reply.actions)
            assert picked_up.last_reply.coordinate == session.last_reply.coordinate
        # Snapshot at every third frame; the log holds the frames since.
        client = redis_server.client()
        record = f"taskanchor:{{{session.session_id}}}:"
        assert client.llen(record + "frames") == steps % 3
        assert client.exists(record + "snapshot") == (steps >= 3)
        await mine.close()
        await theirs.close()

    asyncio.run(scenario())


@pytest.fixture(scope="module")
def counted_policy() -> Policy:
    """The default architecture with a milestone counter, random weights that fire now and then."""
    from taskanchor.adapter import CounterConfig
    from taskanchor.backbone import BackboneConfig
    from taskanchor.policy import Variant, build_policy, small_adapter_config

    torch.manual_seed(0)
    backbone = BackboneConfig()
    adapter = dataclasses.replace(small_adapter_config(backbone), counter=CounterConfig(4))
    policy = build_policy(Variant.TASKANCHOR, backbone, adapter, trained=False, description="")
    first, last = policy.adapter.counter.net[0], policy.adapter.counter.net[-1]
    first.reset_parameters()
    torch.nn.init.normal_(last.weight, std=3.0)
    return policy.eval()


def test_another_replica_rebuilds_the_count_from_the_logged_frames(redis_server, counted_policy):
    policy = counted_policy

    async def scenario() -> None:
        mine = await _bound(_store(redis_server.url, policy), policy)
        theirs = await _bound(_store(redis_server.url, policy), policy)
        session = await mine.add(_new_session(policy))
        rng = np.random.default_rng(0)
        for _ in range(8):  # a snapshot at the sixth step, two frames logged since
            session = await mine.replace(_stepped(policy, session, rng))
        picked_up = await theirs.get(session.session_id)
        assert 0 < session.memory.counter.count < 8, "the test needs a count that rose and held"
        assert picked_up.memory.counter.count == session.memory.counter.count
        recent = zip(picked_up.memory.counter.recent, session.memory.counter.recent, strict=True)
        assert all(torch.equal(a, b) for a, b in recent)
        assert torch.equal(picked_up.memory.s1, session.memory.s1)
        await mine.close()
        await theirs.close()

    asyncio.run(scenario())


def test_the_commit_that_lost_its_race_raises_stale_step(redis_server, policy):
    async def scenario() -> None:
        a = await _bound(_store(redis_server.url, policy), policy)
        b = await _bound(_store(redis_server.url, policy), policy)
        session = await a.add(_new_session(policy))
        seen_by_b = await b.get(session.session_id)
        won = await a.replace(_stepped(policy, session, np.random.default_rng(0)))
        with pytest.raises(StaleStep) as lost:
            await b.replace(_stepped(policy, seen_by_b, np.random.default_rng(1)))
        assert lost.value.current.next_step == 1
        assert np.array_equal(lost.value.current.last_reply.actions, won.last_reply.actions)
        frames = redis_server.client().llen(f"taskanchor:{{{session.session_id}}}:frames")
        assert frames == 1  # one frame for step 0, the loser's never written
        await a.close()
        await b.close()

    asyncio.run(scenario())


def test_limits_hold_in_redis_time(redis_server, policy):
    """On Redis's own clock (TIME): active sessions are never evicted, the add is refused;
    preparing a step marks a session active; idle keys expire and the sweep drops them."""

    async def scenario() -> None:
        nbytes = policy.memory_nbytes(policy.new_memory())
        window = {"active_window_s": 0.2}
        store = await _bound(_store(redis_server.url, policy, max_sessions=2, **window), policy)
        ids = [f"{i:032x}" for i in range(3)]
        for session_id in ids[:2]:
            await store.add(_new_session(policy, session_id))
        with pytest.raises(TooManySessions, match="limit of 2 sessions"):
            await store.add(_new_session(policy, ids[2]))
        time.sleep(0.3)  # both inactive now
        await store.prepare_step(ids[0], nbytes)  # ids[0] steps: active again
        await store.add(_new_session(policy, ids[2]))
        assert store.evictions == [(ids[1], EvictionReason.MAX_SESSIONS)]
        assert await store.get(ids[1]) is None and await store.get(ids[0]) is not None
        assert await store.stats() == StoreStats(sessions=2, memory_bytes=2 * nbytes)
        await store.close()

        small = await _bound(
            _store(redis_server.url, policy, memory_budget_bytes=2 * nbytes, **window), policy
        )
        with pytest.raises(MemoryBudgetExceeded, match="may not be evicted"):
            await small.add(_new_session(policy, "b" * 32))
        time.sleep(0.3)
        await small.add(_new_session(policy, "b" * 32))
        assert small.evictions == [(ids[0], EvictionReason.MEMORY_BUDGET)]
        assert await small.remove(ids[2]) is True and await small.remove(ids[2]) is False
        await small.close()

        idle = await _bound(_store(redis_server.url, policy, idle_ttl_s=0.3), policy)
        await idle.add(_new_session(policy, "c" * 32))
        time.sleep(0.5)
        assert await idle.get("c" * 32) is None  # Redis expired its keys
        assert await idle.expire_idle() == 2  # ...and the sweep drops both from the index
        assert await idle.stats() == StoreStats(sessions=0, memory_bytes=0)
        assert redis_server.client().keys("taskanchor:owned:*") == []
        await idle.close()

    asyncio.run(scenario())


def test_a_redis_backed_server_refuses_a_step_beyond_the_budget_before_it(
    redis_server, start_server, tiny_checkpoint
):
    """`act` prepares each step in Redis: the growth the record keeps predicts the next step's."""
    # The reference path keeps one 64-byte frame a step: five frames fit, a sixth does not.
    limits = SessionLimits(memory_budget_bytes=5 * 64 + 10)
    loader = tiny_loader(tiny_checkpoint, memory_path="reference")
    in_redis = {"session_store": redis_server.url, "snapshot_every": 2}
    with start_server(loader=loader, sessions=limits, **in_redis) as live:
        client, rng = live.client, np.random.default_rng(4)
        sid = live.create(client, seed=1)
        for step in range(5):
            assert live.act(client, sid, step, tiny_observation(rng)).status_code == 200
        forwards = live.batch_counts()[0]
        refused = live.act(client, sid, 5, tiny_observation(rng))
        assert refused.status_code == 507, refused.content
        assert (
            f"budget of {5 * 64 + 10} bytes" in codec.unpackb(refused.content)["error"]["message"]
        )
        assert live.batch_counts()[0] == forwards  # refused before the forward
        session = live.session(client, sid)
        assert (session["next_step"], session["memory_frames"]) == (5, 5)


def test_an_unreachable_redis_is_a_store_unavailable(tmp_path: Path, policy):
    async def scenario(server: RedisProcess) -> None:
        store = await _bound(_store(server.url, policy), policy)
        session = await store.add(_new_session(policy))
        server.stop()
        for call in (store.check(), store.get(session.session_id), store.expire_idle()):
            with pytest.raises(StoreUnavailable, match="cannot be reached"):
                await call
        server.start()
        await store.check()
        assert (await store.get(session.session_id)).next_step == 0  # kept in its AOF
        await store.close()

    with running_redis(tmp_path / "redis") as server:
        asyncio.run(scenario(server))


def test_a_memory_without_codec_is_refused(policy):
    class Opaque:
        metadata = policy.metadata

        def new_memory(self) -> object:
            return object()

    with pytest.raises(TypeError, match="--session-store memory"):
        memory_codec(Opaque())  # type: ignore[arg-type]
