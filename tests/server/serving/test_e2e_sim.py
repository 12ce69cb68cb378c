"""End to end: a MuJoCo episode of the suite against `taskanchor serve` in its own process, over
HTTP and over gRPC, gets the actions and coordinates of the in-process policy."""

from __future__ import annotations

import grpc
import httpx
import numpy as np
import pytest

from taskanchor_client import codec
from taskanchor_client.proto import policy_pb2, policy_pb2_grpc

SEED = 2024
MSGPACK = {"content-type": "application/msgpack"}


def _http_actor(client, box):
    def act(step, observation, instruction):
        if step == 0:
            body = codec.packb({"instruction": instruction, "seed": SEED})
            created = client.post("/v1/sessions", content=body, headers=MSGPACK)
            assert created.status_code == 201, created.content
            box["session_id"] = codec.unpackb(created.content)["session_id"]
        sid = box["session_id"]
        body = codec.packb({"step": step, "observation": observation})
        response = client.post(f"/v1/sessions/{sid}/act", content=body, headers=MSGPACK)
        assert response.status_code == 200, response.content
        return codec.unpackb(response.content)

    return act


def _grpc_actor(stub, to_proto, box):
    def act(step, observation, instruction):
        if step == 0:
            request = policy_pb2.CreateSessionRequest(instruction=instruction, seed=SEED)
            box["session_id"] = stub.CreateSession(request).session_id
        reply = stub.Act(
            policy_pb2.ActRequest(
                session_id=box["session_id"], step=step, observation=to_proto(observation)
            )
        )
        return {
            "actions": codec.array_from_tensor(reply.actions),
            "coordinate": reply.coordinate,
            "memory_frames": reply.memory_frames,
        }

    return act


def test_sim_episode_over_http_and_grpc_matches_the_in_process_policy(
    spawn_server, run_sim_episode, suite_checkpoint, suite_reference, to_proto
):
    argv = ["taskanchor", "serve", "--host", "127.0.0.1", "--checkpoint", str(suite_checkpoint)]
    with spawn_server(argv) as server:
        with httpx.Client(base_url=server.http_url, timeout=30) as client:
            execution = client.get("/v1/metadata").json()["execution_horizon"]
            over_http = run_sim_episode(_http_actor(client, {}), execution_horizon=execution)
        with grpc.insecure_channel(server.grpc_target) as channel:
            stub = policy_pb2_grpc.PolicyServiceStub(channel)
            over_grpc = run_sim_episode(
                _grpc_actor(stub, to_proto, {}), execution_horizon=execution
            )
        assert server.stop() == 0
    instruction, observations, replies = over_http
    assert len(replies) >= 20  # a whole episode: the task's horizon is 300 env steps
    expected = suite_reference(instruction, SEED, observations)
    for reply, output in zip(replies, expected, strict=True):
        np.testing.assert_allclose(reply["actions"], output.actions, atol=1e-5)
        assert reply["coordinate"] == pytest.approx(output.coordinate, abs=1e-5)
        assert reply["memory_frames"] == output.memory_frames
    # The same seeds give the same episode over gRPC: same observations, same replies.
    assert over_grpc[0] == instruction and len(over_grpc[2]) == len(replies)
    for sent, grpc_sent in zip(observations, over_grpc[1], strict=True):
        np.testing.assert_array_equal(sent["images"]["main"], grpc_sent["images"]["main"])
    for reply, grpc_reply in zip(replies, over_grpc[2], strict=True):
        np.testing.assert_allclose(grpc_reply["actions"], reply["actions"], atol=1e-5)
        assert grpc_reply["coordinate"] == pytest.approx(reply["coordinate"], abs=1e-5)
