"""Liveness, readiness and failures: /healthz answers during a forward, readiness waits for the
model, a failing forward is a 500 / INTERNAL with a message (no traceback) and no harm done,
shutdown lets in-flight calls finish, and /metrics reports every stage."""

from __future__ import annotations

import threading
import time

import grpc
import numpy as np
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc

from taskanchor.policy import load_policy
from taskanchor.serving.metrics import STAGES
from taskanchor_client import codec
from taskanchor_client.proto import policy_pb2

MSGPACK = {"content-type": "application/msgpack"}


def _health(server, service="", timeout_s=None):
    channel = grpc.insecure_channel(server.grpc_target)
    try:
        stub = health_pb2_grpc.HealthStub(channel)
        request = health_pb2.HealthCheckRequest(service=service)
        return stub.Check(request, timeout=timeout_s).status
    finally:
        channel.close()


def _wait_until(condition, timeout_s=10.0):
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.005)


def test_healthz_answers_while_a_slow_forward_runs(start_server, slow_loader, random_observation):
    release = threading.Event()  # the forward is held until the health checks have answered
    loader = slow_loader(60.0, release)
    with start_server(loader=loader) as server:
        sid = server.create(server.client, seed=1)
        observation = random_observation(np.random.default_rng(0))
        result = {}
        act = threading.Thread(
            target=lambda: result.update(r=server.act(server.http(), sid, 0, observation))
        )
        act.start()
        try:
            _wait_until(lambda: loader.policy.forwards == 1)  # the forward is running now
            assert server.client.get("/healthz", timeout=10).json() == {"status": "ok"}
            assert server.client.get("/readyz", timeout=10).status_code == 200
            assert _health(server, timeout_s=10) == health_pb2.HealthCheckResponse.SERVING
            assert act.is_alive(), "the forward should still be running"
        finally:
            release.set()
            act.join()
    assert result["r"].status_code == 200


def test_ready_only_after_the_model_loaded(start_server):
    release = threading.Event()

    def loader():
        release.wait(30)
        return load_policy("default", device="cpu")

    with start_server(loader=loader, wait_ready=False) as server:
        client = server.client
        assert client.get("/healthz").status_code == 200
        for response in (
            client.get("/readyz"),
            client.get("/v1/metadata"),
            client.post("/v1/sessions", json={"instruction": "stack"}),
        ):
            assert response.status_code == 503
            assert response.json()["error"]["code"] == "not_ready"
            assert "retry" in response.json()["error"]["message"]
        for service in ("", "taskanchor.v1.PolicyService"):
            assert _health(server, service) == health_pb2.HealthCheckResponse.NOT_SERVING
        with pytest.raises(grpc.RpcError) as failure:
            server.stub().GetMetadata(policy_pb2.GetMetadataRequest())
        assert failure.value.code() == grpc.StatusCode.UNAVAILABLE
        assert "taskanchor_ready 0.0" in server.metrics()
        release.set()
        server.wait_ready()
        assert _health(server) == health_pb2.HealthCheckResponse.SERVING
        assert "taskanchor_ready 1.0" in server.metrics()


class FailingPolicy:
    def __init__(self):
        self.policy = load_policy("default", device="cpu")
        self.metadata = self.policy.metadata
        self.fail = True

    def new_memory(self):
        return self.policy.new_memory()

    def memory_nbytes(self, memory):
        return self.policy.memory_nbytes(memory)

    def check_instruction(self, instruction):
        self.policy.check_instruction(instruction)

    def act_batch(self, inputs):
        if self.fail:
            raise RuntimeError("CUDA error: an illegal memory access (secret internals)")
        return self.policy.act_batch(inputs)

    def warmup(self):
        self.policy.warmup()


def test_a_failing_forward_is_an_internal_error_and_harms_nothing(
    start_server, random_observation, to_proto
):
    policy = FailingPolicy()
    observation = random_observation(np.random.default_rng(3))
    with start_server(loader=lambda: policy) as server:
        client = server.client
        sid = server.create(client, seed=1)
        response = server.act(client, sid, 0, observation)
        assert response.status_code == 500
        error = codec.unpackb(response.content)["error"]
        assert error == {"code": "internal", "message": "internal server error; see the server log"}
        with pytest.raises(grpc.RpcError) as failure:
            server.stub().Act(
                policy_pb2.ActRequest(session_id=sid, step=0, observation=to_proto(observation))
            )
        assert failure.value.code() == grpc.StatusCode.INTERNAL
        assert (
            "secret" not in failure.value.details() and "Traceback" not in failure.value.details()
        )
        assert server.session(client, sid)["next_step"] == 0
        policy.fail = False
        reply = codec.unpackb(server.act(client, sid, 0, observation).content)
        assert (reply["step"], reply["memory_frames"], reply["replayed"]) == (0, 1, False)


def test_shutdown_lets_in_flight_calls_finish(start_server, slow_loader, random_observation):
    loader = slow_loader(1.0)
    observation = random_observation(np.random.default_rng(4))
    result = {}
    with start_server(loader=loader) as server:
        sid = server.create(server.client, seed=1)
        act = threading.Thread(
            target=lambda: result.update(r=server.act(server.http(), sid, 0, observation))
        )
        act.start()
        _wait_until(lambda: loader.policy.forwards == 1)
    act.join()
    assert result["r"].status_code == 200


def test_metrics_report_every_stage_and_the_requests(live, random_observation):
    client = live.client
    sid = live.create(client, seed=1)
    assert live.act(client, sid, 0, random_observation(np.random.default_rng(5))).status_code == 200
    metrics = live.metrics()
    for stage in STAGES:
        assert f'taskanchor_stage_seconds_count{{stage="{stage}"}}' in metrics, stage
    assert (
        'taskanchor_requests_total{endpoint="/v1/sessions/{session_id}/act",status="200",'
        'transport="http"}' in metrics
    )
    assert 'taskanchor_sessions_used_total{outcome="computed"}' in metrics
    assert "taskanchor_batch_size_bucket" in metrics
    busy = next(line for line in metrics.splitlines() if line.startswith("taskanchor_model_busy"))
    assert float(busy.split()[1]) > 0  # the forward's seconds
    assert "taskanchor_active_sessions" in metrics
    assert live.client.get("/metrics").headers["content-type"].startswith("text/plain")
