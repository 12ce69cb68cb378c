"""Micro-batching: concurrent calls of different sessions share a forward, and a batched reply
equals the one the session gets alone."""

from __future__ import annotations

import asyncio
import time
from concurrent.futures import ThreadPoolExecutor

import httpx
import numpy as np
import pytest

from taskanchor.policy import PolicyInput, PolicyOutput
from taskanchor.serving import BatchingConfig, MicroBatcher
from taskanchor.serving.batching import BatchedOutput
from taskanchor_client import codec

MSGPACK = {"content-type": "application/msgpack"}


def _input(seed: int) -> PolicyInput:
    return PolicyInput(images={}, state=np.zeros(1), instruction="", memory=None, noise_seed=seed)


class EchoPolicy:
    """act_batch that answers each input with its own noise seed, recording batch sizes."""

    def __init__(self, delay_s: float = 0.05, poison: int | None = None) -> None:
        self.batches: list[int] = []
        self.delay_s, self.poison = delay_s, poison

    def act_batch(self, inputs):
        self.batches.append(len(inputs))
        time.sleep(self.delay_s)
        if any(i.noise_seed == self.poison for i in inputs):
            raise ValueError("this input cannot be served")
        return [
            PolicyOutput(np.full((1, 1), i.noise_seed, np.float32), None, None, 0) for i in inputs
        ]


async def _submit_all(policy, config, seeds) -> list[BatchedOutput | BaseException]:
    with ThreadPoolExecutor(1) as executor:
        batcher = MicroBatcher(policy.act_batch, config, executor)
        batcher.start()
        try:
            return await asyncio.gather(
                *(batcher.submit(_input(s)) for s in seeds), return_exceptions=True
            )
        finally:
            await batcher.close()


def test_batcher_groups_concurrent_calls_and_routes_each_output_back():
    policy = EchoPolicy()
    results = asyncio.run(_submit_all(policy, BatchingConfig(4, max_wait_ms=20), range(10)))
    assert [r.output.actions[0, 0] for r in results] == list(range(10))
    assert sum(policy.batches) == 10 and max(policy.batches) == 4 and len(policy.batches) == 3
    assert [r.batch_size for r in results] == [4] * 8 + [2] * 2
    assert results[-1].queue_ms > results[0].queue_ms  # the last batch waited for a forward


def test_batcher_with_batch_size_one_runs_every_call_alone():
    policy = EchoPolicy(delay_s=0.0)
    asyncio.run(_submit_all(policy, BatchingConfig(1, max_wait_ms=0), range(5)))
    assert policy.batches == [1] * 5


def test_a_failing_input_fails_only_its_own_call():
    policy = EchoPolicy(poison=2)
    results = asyncio.run(_submit_all(policy, BatchingConfig(8, max_wait_ms=20), range(4)))
    assert isinstance(results[2], ValueError)
    assert [r.output.actions[0, 0] for i, r in enumerate(results) if i != 2] == [0, 1, 3]
    assert policy.batches == [4, 1, 1, 1, 1]  # the batch, then each call alone


@pytest.mark.parametrize("bad", [{"max_batch_size": 0}, {"max_wait_ms": -1}])
def test_batching_config_is_validated(bad):
    with pytest.raises(ValueError):
        BatchingConfig(**bad)


def test_batched_replies_equal_unbatched_ones(start_server, random_observation, reference):
    sessions, steps = 8, 3
    rng = np.random.default_rng(21)
    episodes = [[random_observation(rng) for _ in range(steps)] for _ in range(sessions)]
    with start_server(batching=BatchingConfig(max_batch_size=8, max_wait_ms=50)) as server:

        async def drive() -> list[list[dict]]:
            async with httpx.AsyncClient(base_url=server.http_url, timeout=60) as client:
                ids = []
                for i in range(sessions):
                    body = codec.packb({"instruction": server.instruction, "seed": 100 + i})
                    created = await client.post("/v1/sessions", content=body, headers=MSGPACK)
                    ids.append(codec.unpackb(created.content)["session_id"])
                replies: list[list[dict]] = [[] for _ in range(sessions)]
                for step in range(steps):
                    sent = [
                        client.post(
                            f"/v1/sessions/{sid}/act",
                            content=codec.packb({"step": step, "observation": episodes[i][step]}),
                            headers=MSGPACK,
                        )
                        for i, sid in enumerate(ids)
                    ]
                    for i, response in enumerate(await asyncio.gather(*sent)):
                        assert response.status_code == 200, response.content
                        replies[i].append(codec.unpackb(response.content))
                return replies

        replies = asyncio.run(drive())
        forwards, single = server.batch_counts()
    assert forwards < sessions * steps and forwards - single > 0  # batches larger than one
    for i in range(sessions):
        alone = reference(server.instruction, 100 + i, episodes[i])
        for reply, expected in zip(replies[i], alone, strict=True):
            # float32: a batched matmul rounds differently, and the flow head's steps amplify it
            np.testing.assert_allclose(reply["actions"], expected.actions, rtol=1e-4, atol=1e-4)
            assert reply["coordinate"] == pytest.approx(expected.coordinate, abs=1e-4)
            assert reply["memory_frames"] == expected.memory_frames


async def _back_to_back(config: BatchingConfig, clients: int, rounds: int, think_s: float):
    """`clients` sessions, client i calling again (i + 1) * `think_s` after its reply; the batch
    sizes."""
    policy = EchoPolicy(delay_s=0.03)
    with ThreadPoolExecutor(1) as executor:
        batcher = MicroBatcher(policy.act_batch, config, executor)
        batcher.start()

        async def client(i: int) -> None:
            for _ in range(rounds):
                await batcher.submit(_input(0), key=f"s{i}")
                await asyncio.sleep((i + 1) * think_s)

        try:
            await asyncio.gather(*(client(i) for i in range(clients)))
        finally:
            await batcher.close()
    return policy.batches


def test_back_to_back_sessions_are_waited_for_and_share_one_forward():
    # Without company each forward leaves the clients still thinking to the next one.
    config = BatchingConfig(max_batch_size=16, max_wait_ms=0.0, company_wait_ms=20.0)
    batches = asyncio.run(_back_to_back(config, clients=6, rounds=8, think_s=0.002))
    assert sum(batches) == 48
    # once every session has come back quickly once, the six move as one: a forward per round
    assert len(batches) <= 8 + 2 and batches.count(6) >= 6
    alone = BatchingConfig(max_batch_size=16, max_wait_ms=0.0, company_wait_ms=0.0)
    split = asyncio.run(_back_to_back(alone, clients=6, rounds=8, think_s=0.002))
    assert len(split) >= 2 * 8 - 2  # the first client back runs ahead: two forwards a round


def test_a_paced_session_is_not_waited_for():
    config = BatchingConfig(max_batch_size=16, max_wait_ms=0.0, company_wait_ms=200.0)

    async def scenario(batcher: MicroBatcher) -> list[float]:
        waits = []
        for _ in range(3):
            # "slow" comes back after 0.3 s: not eager, so "fast" never waits for it
            waits.append((await batcher.submit(_input(0), key="slow")).queue_ms)
            await asyncio.sleep(0.3)
        return waits

    waits = asyncio.run(_on_batcher(config, 0.01, scenario))
    assert max(waits) < 100  # far below the 200 ms it could have waited


async def _paced(config: BatchingConfig, offsets_s: dict[str, float], period_s: float, rounds: int):
    """Sessions calling every `period_s`, each `offsets_s[key]` into the period; every call's
    (key, queue_ms, batch_size)."""
    policy = EchoPolicy(delay_s=0.005)
    calls: list[tuple[str, float, int]] = []
    with ThreadPoolExecutor(1) as executor:
        batcher = MicroBatcher(policy.act_batch, config, executor)
        batcher.start()
        loop = asyncio.get_running_loop()
        begin = loop.time()

        async def client(key: str) -> None:
            for n in range(rounds):
                await asyncio.sleep(max(0.0, begin + n * period_s + offsets_s[key] - loop.time()))
                out = await batcher.submit(_input(0), key=key)
                calls.append((key, out.queue_ms, out.batch_size))

        try:
            await asyncio.gather(*(client(key) for key in offsets_s))
        finally:
            await batcher.close()
    return calls


def test_a_session_alone_does_not_wait_for_company_that_is_not_expected():
    config = BatchingConfig(max_batch_size=16, max_wait_ms=100.0, company_wait_ms=0.0)
    calls = asyncio.run(_paced(config, {"robot": 0.0}, period_s=0.05, rounds=6))
    assert max(queue_ms for _, queue_ms, _ in calls) < 50  # it could have waited 100 ms each


def test_a_session_expected_within_the_wait_is_waited_for():
    # "late" calls 20 ms after "early" in every period: from the third period on it is expected
    config = BatchingConfig(max_batch_size=16, max_wait_ms=60.0, company_wait_ms=0.0)
    calls = asyncio.run(_paced(config, {"early": 0.0, "late": 0.02}, period_s=0.15, rounds=6))
    shared = [size for key, _, size in calls if key == "early"]
    assert shared[0] == 1 and shared[-3:] == [2, 2, 2]


def test_a_session_that_paused_is_no_longer_waited_for():
    config = BatchingConfig(max_batch_size=16, max_wait_ms=100.0, company_wait_ms=0.0)

    async def scenario(batcher: MicroBatcher) -> list[float]:
        for _ in range(3):  # "gone" calls every 20 ms, then stops
            await batcher.submit(_input(0), key="gone")
            await asyncio.sleep(0.02)
        await asyncio.sleep(0.3)  # now later than the wait and than a gap
        return [(await batcher.submit(_input(1), key="robot")).queue_ms for _ in range(3)]

    assert max(asyncio.run(_on_batcher(config, 0.005, scenario))) < 50


async def _on_batcher(config: BatchingConfig, delay_s: float, scenario):
    """`scenario(batcher)` on a running batcher over an `EchoPolicy` of `delay_s`."""
    policy = EchoPolicy(delay_s=delay_s)
    with ThreadPoolExecutor(1) as executor:
        batcher = MicroBatcher(policy.act_batch, config, executor)
        batcher.start()
        try:
            return await scenario(batcher)
        finally:
            await batcher.close()
