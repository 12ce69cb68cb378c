"""Steps are idempotent: a repeated step is answered from the stored reply without touching the
memory; any other step than the next one is refused, naming the expected step."""

from __future__ import annotations

import threading

import grpc
import numpy as np
import pytest

from taskanchor_client import codec
from taskanchor_client.proto import policy_pb2


@pytest.fixture
def observations(random_observation):
    rng = np.random.default_rng(11)
    return [random_observation(rng) for _ in range(3)]


def _reply(response):
    assert response.status_code == 200, response.content
    return codec.unpackb(response.content)


def _assert_conflict(response, expected_step):
    assert response.status_code == 409, response.content
    error = codec.unpackb(response.content)["error"]
    assert error["code"] == "step_conflict"
    assert error["expected_step"] == expected_step
    assert f"expected step {expected_step}" in error["message"]


def test_http_repeated_step_returns_the_stored_reply(live, observations, reference):
    client = live.client
    sid = live.create(client, seed=5)
    first = _reply(live.act(client, sid, 0, observations[0]))
    again = _reply(live.act(client, sid, 0, observations[0]))
    assert first["replayed"] is False and again["replayed"] is True
    np.testing.assert_array_equal(again["actions"], first["actions"])
    assert again["coordinate"] == first["coordinate"]
    assert again["memory_frames"] == first["memory_frames"] == 1
    assert again["timing_ms"] == first["timing_ms"]
    session = live.session(client, sid)
    assert (session["next_step"], session["memory_frames"]) == (1, 1)
    # The next step runs on the memory of one frame, as if the retry never happened.
    second = _reply(live.act(client, sid, 1, observations[1]))
    expected = reference(live.instruction, 5, observations[:2])[1]
    assert second["memory_frames"] == 2
    np.testing.assert_allclose(second["actions"], expected.actions, atol=1e-6)
    assert second["coordinate"] == pytest.approx(expected.coordinate, abs=1e-6)


def test_http_skipped_old_and_changed_steps_are_refused(live, observations):
    client = live.client
    sid = live.create(client, seed=6)
    _assert_conflict(live.act(client, sid, 1, observations[0]), expected_step=0)
    _reply(live.act(client, sid, 0, observations[0]))
    _reply(live.act(client, sid, 1, observations[1]))
    _assert_conflict(live.act(client, sid, 3, observations[2]), expected_step=2)  # skipped
    _assert_conflict(live.act(client, sid, 0, observations[0]), expected_step=2)  # old
    # A retry of the finished step with another observation is not a retry.
    _assert_conflict(live.act(client, sid, 1, observations[2]), expected_step=2)
    session = live.session(client, sid)
    assert (session["next_step"], session["memory_frames"]) == (2, 2)


def test_http_racing_retries_get_one_forward_and_the_replay(
    start_server, slow_loader, observations
):
    loader = slow_loader(0.4)
    with start_server(loader=loader) as server:
        client = server.client
        sid = server.create(client, seed=7)
        replies = [None, None]

        def send(index):
            replies[index] = _reply(server.act(client, sid, 0, observations[0]))

        threads = [threading.Thread(target=send, args=(i,)) for i in range(2)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        assert sorted(r["replayed"] for r in replies) == [False, True]
        np.testing.assert_array_equal(replies[0]["actions"], replies[1]["actions"])
        assert server.session(client, sid)["memory_frames"] == 1
        assert loader.policy.forwards == 1


def _act_request(sid, step, observation, to_proto):
    return policy_pb2.ActRequest(session_id=sid, step=step, observation=to_proto(observation))


def test_grpc_repeated_step_and_conflicts(live, observations, to_proto):
    stub = live.stub()
    sid = stub.CreateSession(
        policy_pb2.CreateSessionRequest(instruction="stack", seed=8)
    ).session_id
    first = stub.Act(_act_request(sid, 0, observations[0], to_proto))
    again = stub.Act(_act_request(sid, 0, observations[0], to_proto))
    assert (first.replayed, again.replayed) == (False, True)
    assert again.actions.data == first.actions.data and again.coordinate == first.coordinate
    assert again.memory_frames == first.memory_frames == 1
    for step, observation in ((2, observations[1]), (0, observations[1])):
        with pytest.raises(grpc.RpcError) as failure:
            stub.Act(_act_request(sid, step, observation, to_proto))
        assert failure.value.code() == grpc.StatusCode.FAILED_PRECONDITION
        assert "expected step 1" in failure.value.details()
    session = stub.GetSession(policy_pb2.GetSessionRequest(session_id=sid))
    assert (session.next_step, session.memory_frames) == (1, 1)


def test_grpc_stream_replays_a_repeated_step(live, observations, to_proto):
    stub = live.stub()
    sid = stub.CreateSession(
        policy_pb2.CreateSessionRequest(instruction="stack", seed=9)
    ).session_id
    steps = [0, 1, 1, 2]
    requests = [_act_request(sid, s, observations[min(s, 2)], to_proto) for s in steps]
    replies = list(stub.StreamAct(iter(requests)))
    assert [r.step for r in replies] == steps
    assert [r.replayed for r in replies] == [False, False, True, False]
    assert [r.memory_frames for r in replies] == [1, 2, 2, 3]
    assert replies[1].actions.data == replies[2].actions.data
    with pytest.raises(grpc.RpcError) as failure:
        list(stub.StreamAct(iter([_act_request(sid, 5, observations[0], to_proto)])))
    assert failure.value.code() == grpc.StatusCode.FAILED_PRECONDITION
    assert "expected step 3" in failure.value.details()
