"""Sessions are isolated: 16 sessions stepped concurrently, interleaved at random over HTTP and
gRPC, produce exactly the traces each produces alone."""

from __future__ import annotations

import asyncio
import random

import grpc
import httpx
import numpy as np
import pytest

from taskanchor.serving import BatchingConfig
from taskanchor_client import codec
from taskanchor_client.proto import policy_pb2, policy_pb2_grpc

SESSIONS, STEPS = 16, 4
MSGPACK = {"content-type": "application/msgpack"}


async def _http_episode(base_url, instruction, seed, observations, pause):
    async with httpx.AsyncClient(base_url=base_url, timeout=60) as client:
        body = codec.packb({"instruction": instruction, "seed": seed})
        sid = codec.unpackb(
            (await client.post("/v1/sessions", content=body, headers=MSGPACK)).content
        )["session_id"]
        trace = []
        for step, observation in enumerate(observations):
            await asyncio.sleep(pause())
            body = codec.packb({"step": step, "observation": observation})
            response = await client.post(f"/v1/sessions/{sid}/act", content=body, headers=MSGPACK)
            assert response.status_code == 200, response.content
            reply = codec.unpackb(response.content)
            trace.append((reply["coordinate"], np.array(reply["actions"])))
        return trace


async def _grpc_episode(target, instruction, seed, observations, pause, to_proto):
    async with grpc.aio.insecure_channel(target) as channel:
        stub = policy_pb2_grpc.PolicyServiceStub(channel)
        request = policy_pb2.CreateSessionRequest(instruction=instruction, seed=seed)
        sid = (await stub.CreateSession(request)).session_id
        trace = []
        for step, observation in enumerate(observations):
            await asyncio.sleep(pause())
            reply = await stub.Act(
                policy_pb2.ActRequest(session_id=sid, step=step, observation=to_proto(observation))
            )
            trace.append((reply.coordinate, codec.array_from_tensor(reply.actions)))
        return trace


@pytest.mark.parametrize("max_batch_size", [1, 16])
def test_interleaved_sessions_match_their_solo_traces(
    start_server, random_observation, reference, to_proto, max_batch_size
):
    rng = np.random.default_rng(31)
    episodes = [[random_observation(rng) for _ in range(STEPS)] for _ in range(SESSIONS)]
    jitter = random.Random(max_batch_size)

    def pause() -> float:
        return jitter.uniform(0.0, 0.02)

    batching = BatchingConfig(max_batch_size=max_batch_size, max_wait_ms=5)
    with start_server(batching=batching) as server:

        async def drive():
            runs = []
            for i in range(SESSIONS):
                args = (server.instruction, 500 + i, episodes[i], pause)
                if i % 2:
                    runs.append(_grpc_episode(server.grpc_target, *args, to_proto))
                else:
                    runs.append(_http_episode(server.http_url, *args))
            return await asyncio.gather(*runs)

        traces = asyncio.run(drive())
        forwards, single = server.batch_counts()
    if max_batch_size > 1:
        assert forwards - single > 0, "the load should have formed batches"
    for i, trace in enumerate(traces):
        alone = reference(server.instruction, 500 + i, episodes[i])
        coordinates = [coordinate for coordinate, _ in trace]
        if max_batch_size == 1:  # the same computation as alone: bit for bit
            assert coordinates == [output.coordinate for output in alone]
            for (_, actions), output in zip(trace, alone, strict=True):
                np.testing.assert_array_equal(actions, output.actions)
        else:  # batched products round differently; 10 flow steps amplify it to ~1e-5
            np.testing.assert_allclose(coordinates, [o.coordinate for o in alone], atol=1e-5)
            for (_, actions), output in zip(trace, alone, strict=True):
                np.testing.assert_allclose(actions, output.actions, rtol=1e-4, atol=1e-5)
    # The traces differ between sessions, so a mix-up could not go unnoticed.
    assert len({tuple(c for c, _ in trace) for trace in traces}) == SESSIONS
