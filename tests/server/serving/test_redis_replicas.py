"""Must-shows 2-4 of issue 26, with real processes (redis-server, `taskanchor serve` replicas,
HAProxy): the same step sent to two replicas at once, all replicas restarted, Redis stopped
mid-episode. Each time the session's steps equal the in-process policy's, one frame a step."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from support.fleet import RedisRecorder, Replica, running_fleet, serve_argv
from support.redis_process import RedisProcess, running_redis

from taskanchor_client import codec

from .conftest import INSTRUCTION, MSGPACK, make_observation

RACES = 200


@pytest.fixture
def redis_server(tmp_path: Path) -> RedisProcess:
    with running_redis(tmp_path / "redis") as server:
        yield server


def _create(client: httpx.Client, seed: int) -> str:
    body = codec.packb({"instruction": INSTRUCTION, "seed": seed})
    reply = client.post("/v1/sessions", content=body, headers=MSGPACK)
    assert reply.status_code == 201, reply.content
    return codec.unpackb(reply.content)["session_id"]


def _act(client: httpx.Client, session_id: str, step: int, observation: Any) -> httpx.Response:
    body = codec.packb({"step": step, "observation": observation})
    return client.post(f"/v1/sessions/{session_id}/act", content=body, headers=MSGPACK)


def _decoded(response: httpx.Response) -> dict[str, Any]:
    """A reply in its encoding: msgpack for a msgpack request, JSON for a GET."""
    if response.headers["content-type"].startswith("application/msgpack"):
        return codec.unpackb(response.content)
    return response.json()


def _ok(response: httpx.Response) -> dict[str, Any]:
    assert response.status_code == 200, response.content
    return _decoded(response)


def _wait_routed(proxy: httpx.Client, session_ids: list[str], timeout_s: float = 30.0) -> None:
    """Until the proxy routes every session to a replica it saw ready (its checks run each 1 s),
    as a client waits out 503s."""
    deadline = time.monotonic() + timeout_s
    for session_id in session_ids:
        while proxy.get(f"/v1/sessions/{session_id}").status_code != 200:
            assert time.monotonic() < deadline, "the proxy did not route to a ready replica"
            time.sleep(0.1)


def _assert_matches(replies: list[dict[str, Any]], expected: list[Any]) -> None:
    assert len(replies) == len(expected)
    for step, (reply, output) in enumerate(zip(replies, expected, strict=True)):
        np.testing.assert_allclose(reply["actions"], output.actions, rtol=1e-5, atol=1e-5)
        assert reply["coordinate"] == pytest.approx(output.coordinate, abs=1e-5)
        assert reply["step"] == step and reply["memory_frames"] == step + 1


def test_the_same_step_at_two_replicas_commits_once(redis_server, tmp_path, reference):
    argv = serve_argv("default", redis_server.url)
    replicas = [Replica(name=n, argv=argv, log=tmp_path / f"{n}.log") for n in ("a", "b")]
    for replica in replicas:
        replica.start(wait=False)
    recorder = RedisRecorder(redis_server.port)
    try:
        for replica in replicas:
            replica.wait_ready()
        clients = [httpx.Client(base_url=r.url, timeout=30) for r in replicas]
        session_id = _create(clients[0], seed=5)
        rng = np.random.default_rng(5)
        observations = [make_observation(rng) for _ in range(RACES)]
        barrier = threading.Barrier(2)
        answers: list[list[dict[str, Any]]] = [[], []]

        def send(side: int) -> None:
            for step, observation in enumerate(observations):
                barrier.wait()
                answers[side].append(_ok(_act(clients[side], session_id, step, observation)))

        threads = [threading.Thread(target=send, args=(side,)) for side in (0, 1)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(600)
        final = clients[1].get(f"/v1/sessions/{session_id}").json()
    finally:
        for replica in replicas:
            replica.kill()
        time.sleep(0.2)
        recorder.close()
    for a, b in zip(*answers, strict=True):
        assert np.array_equal(a["actions"], b["actions"]) and a["coordinate"] == b["coordinate"]
        assert a["step"] == b["step"] and a["memory_frames"] == b["memory_frames"]
    # One commit per step, whichever replica won it; the other answered with its reply.
    assert [s.step for s in recorder.steps[session_id]] == list(range(RACES))
    assert final["next_step"] == final["memory_frames"] == RACES
    replayed = sum(a["replayed"] + b["replayed"] for a, b in zip(*answers, strict=True))
    assert replayed == RACES
    _assert_matches(answers[0], reference(INSTRUCTION, 5, observations))


def test_sessions_continue_after_every_replica_restarts(redis_server, tmp_path, reference):
    rng = np.random.default_rng(11)
    observations = {seed: [make_observation(rng) for _ in range(8)] for seed in (1, 2, 3)}
    replies: dict[int, list[dict[str, Any]]] = {seed: [] for seed in observations}
    with running_fleet(redis_server, "default", tmp_path) as fleet:
        client = httpx.Client(base_url=fleet.proxy.url, timeout=30)
        sessions = {seed: _create(client, seed) for seed in observations}
        for seed, session_id in sessions.items():
            for step in range(4):
                replies[seed].append(_ok(_act(client, session_id, step, observations[seed][step])))
        for replica in fleet.replicas:
            replica.stop()
        for replica in fleet.replicas:
            replica.start(wait=False)
        for replica in fleet.replicas:
            replica.wait_ready()
        _wait_routed(client, list(sessions.values()))
        for seed, session_id in sessions.items():
            for step in range(4, 8):
                replies[seed].append(_ok(_act(client, session_id, step, observations[seed][step])))
    for seed in observations:
        _assert_matches(replies[seed], reference(INSTRUCTION, seed, observations[seed]))


def test_a_redis_outage_is_a_503_and_the_episode_goes_on(redis_server, tmp_path, reference):
    rng = np.random.default_rng(3)
    observations = [make_observation(rng) for _ in range(6)]
    with running_fleet(redis_server, "default", tmp_path) as fleet:
        proxy = httpx.Client(base_url=fleet.proxy.url, timeout=30)
        session_id = _create(proxy, seed=3)
        replies = [_ok(_act(proxy, session_id, step, observations[step])) for step in range(3)]
        redis_server.stop()
        direct = httpx.Client(base_url=fleet.replicas[0].url, timeout=30)
        for response in (
            _act(direct, session_id, 3, observations[3]),
            direct.get("/readyz"),
            direct.get(f"/v1/sessions/{session_id}"),
        ):
            assert response.status_code == 503, response.content
            error = _decoded(response)["error"]
            assert error["code"] == "store_unavailable"
            assert "cannot be reached" in error["message"] and "retry" in error["message"]
        # Through the proxy: a replica's 503, or the proxy's own once no replica is ready.
        through = _act(proxy, session_id, 3, observations[3])
        assert through.status_code == 503, through.content
        assert _decoded(through)["error"]["code"] in {"store_unavailable", "not_ready"}
        redis_server.start()
        _wait_routed(proxy, [session_id])
        replies += [_ok(_act(proxy, session_id, step, observations[step])) for step in range(3, 6)]
        assert proxy.get(f"/v1/sessions/{session_id}").json()["memory_frames"] == 6
        logs = "".join(r.log.read_text() for r in fleet.replicas)
    assert "Traceback" not in logs
    _assert_matches(replies, reference(INSTRUCTION, 3, observations))
