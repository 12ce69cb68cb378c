"""GrpcPolicyClient against a tiny in-test PolicyService (generated stubs, real sockets)."""

import threading
import time
from concurrent import futures

import grpc
import numpy as np
import pytest
from grpc_health.v1 import health, health_pb2, health_pb2_grpc

from taskanchor_client import codec, connect, errors
from taskanchor_client.grpc import (
    SERVICE_NAME,
    GrpcPolicyClient,
    GrpcPolicySession,
    GrpcStreamingSession,
)
from taskanchor_client.proto import policy_pb2, policy_pb2_grpc
from taskanchor_client.retry import RetryPolicy
from taskanchor_client.types import Observation

FAST = RetryPolicy(attempts=3, base_delay_s=0.001, max_delay_s=0.002, timeout_s=1.0)


class FakePolicyService(policy_pb2_grpc.PolicyServiceServicer):
    """Session and step rules of the protocol, plus planned misbehaviour.

    slow_steps: steps whose first reply is delayed past the client's timeout.
    drop_stream_at: steps at which StreamAct ends the stream instead of replying (once each).
    """

    def __init__(self, wire):
        self.wire = wire
        self.sessions: dict[str, dict] = {}
        self.metadata_seen: list[dict] = []
        self.act_steps: list[int] = []
        self.streams_opened = 0
        self.slow_steps: set[int] = set()
        self.drop_stream_at: set[int] = set()
        self.lock = threading.Lock()

    def _note(self, context):
        self.metadata_seen.append(dict(context.invocation_metadata()))

    def GetMetadata(self, request, context):
        self._note(context)
        body = self.wire.metadata()
        cameras = [policy_pb2.Camera(**camera) for camera in body.pop("cameras")]
        return policy_pb2.Metadata(**body, cameras=cameras)

    def CreateSession(self, request, context):
        self._note(context)
        with self.lock:
            session_id = f"g-{len(self.sessions) + 1}"
            info = {**self.wire.session(session_id), "instruction": request.instruction}
            info["seed"] = request.seed if request.HasField("seed") else 99
            self.sessions[session_id] = {"info": info, "replies": {}}
        return self._session_message(session_id)

    def _session_message(self, session_id):
        info = self.sessions[session_id]["info"]
        return policy_pb2.Session(**{k: v for k, v in info.items() if v is not None})

    def GetSession(self, request, context):
        self._note(context)
        if request.session_id not in self.sessions:
            context.abort(grpc.StatusCode.NOT_FOUND, "unknown session: create a new session")
        return self._session_message(request.session_id)

    def CloseSession(self, request, context):
        self._note(context)
        if self.sessions.pop(request.session_id, None) is None:
            context.abort(grpc.StatusCode.NOT_FOUND, "unknown session")
        return policy_pb2.CloseSessionReply()

    def _act(self, request, context):
        """The reply to one request, or abort with the protocol's status."""
        with self.lock:
            self.act_steps.append(request.step)
            session = self.sessions.get(request.session_id)
            if session is None:
                context.abort(grpc.StatusCode.NOT_FOUND, "unknown session: create a new session")
            info, step = session["info"], request.step
            if step in session["replies"]:
                return policy_pb2.ActReply(**{**session["replies"][step], "replayed": True}), False
            if step != info["next_step"]:
                context.abort(
                    grpc.StatusCode.FAILED_PRECONDITION,
                    f"step {step} out of order: expected step {info['next_step']}",
                )
            try:
                observation = Observation.from_proto(request.observation)
            except ValueError as error:
                context.abort(grpc.StatusCode.INVALID_ARGUMENT, str(error))
            if observation.state.shape != (5,):
                context.abort(grpc.StatusCode.INVALID_ARGUMENT, "state must have 5 values")
            body = self.wire.act(request.session_id, step)
            fields = {**body, "actions": codec.array_to_tensor(body["actions"])}
            session["replies"][step] = fields
            info["next_step"] += 1
            info["memory_frames"] += 1
            slow = step in self.slow_steps
            self.slow_steps.discard(step)
        if slow:
            time.sleep(FAST.timeout_s * 1.6)
        return policy_pb2.ActReply(**fields), slow

    def Act(self, request, context):
        self._note(context)
        return self._act(request, context)[0]

    def StreamAct(self, request_iterator, context):
        self._note(context)
        with self.lock:
            self.streams_opened += 1
        for request in request_iterator:
            if request.step in self.drop_stream_at:
                self.drop_stream_at.discard(request.step)
                return  # the stream ends with no reply: the client must reopen it
            yield self._act(request, context)[0]


@pytest.fixture
def service(wire):
    return FakePolicyService(wire)


@pytest.fixture
def target(service):
    server = grpc.server(futures.ThreadPoolExecutor(max_workers=8))
    policy_pb2_grpc.add_PolicyServiceServicer_to_server(service, server)
    health_servicer = health.HealthServicer()
    health_servicer.set(SERVICE_NAME, health_pb2.HealthCheckResponse.NOT_SERVING)
    health_pb2_grpc.add_HealthServicer_to_server(health_servicer, server)
    port = server.add_insecure_port("127.0.0.1:0")
    server.start()
    service.health = health_servicer
    yield f"127.0.0.1:{port}"
    server.stop(grace=None)


def _steps(results):
    return [r.step for r in results]


@pytest.mark.parametrize("stream", [False, True])
def test_act_metadata_and_session_lifecycle(service, target, observation, stream):
    with GrpcPolicyClient(target, api_key="k3y", retry=FAST, stream=stream) as client:
        metadata = client.metadata()
        assert metadata.cameras[0].name == "main" and metadata.execution_horizon == 10
        with client.create_session("put the block back", seed=5) as session:
            assert isinstance(session, GrpcStreamingSession if stream else GrpcPolicySession)
            results = [session.act(observation) for _ in range(3)]
            info = session.info()
        assert session.session_id not in service.sessions
    assert _steps(results) == [0, 1, 2] and info.next_step == 3 and info.seed == 5
    assert results[1].actions.shape == (20, 5) and results[1].actions.dtype == np.float32
    np.testing.assert_array_equal(results[1].actions, np.ones((20, 5), np.float32))
    assert results[0].coordinate == 0.25 and results[0].timing_ms["infer"] == 3.0
    assert all(seen.get("authorization") == "Bearer k3y" for seen in service.metadata_seen)
    assert service.streams_opened == (1 if stream else 0)


def test_unary_deadline_retries_the_same_step(service, target, observation):
    client = GrpcPolicyClient(target, retry=FAST)
    session = client.create_session("task")
    service.slow_steps = {1}
    session.act(observation)
    result = session.act(observation)
    assert result.step == 1 and result.attempts == 2 and result.replayed
    assert service.act_steps == [0, 1, 1]
    assert service.sessions[session.session_id]["info"]["memory_frames"] == 2


def test_broken_stream_is_reopened_and_the_step_retried(service, target, observation):
    client = GrpcPolicyClient(target, retry=FAST, stream=True)
    session = client.create_session("task")
    service.drop_stream_at = {1}
    results = [session.act(observation) for _ in range(3)]
    assert _steps(results) == [0, 1, 2]
    assert results[1].attempts == 2 and not results[1].replayed
    assert service.streams_opened == 2
    assert service.act_steps == [0, 1, 2]


def test_stream_reply_timeout_reopens_and_replays(service, target, observation):
    client = GrpcPolicyClient(target, retry=FAST, stream=True)
    session = client.create_session("task")
    service.slow_steps = {0}
    first = session.act(observation)
    second = session.act(observation)
    assert (first.step, first.attempts, first.replayed) == (0, 2, True)
    assert second.step == 1 and service.streams_opened == 2


@pytest.mark.parametrize("stream", [False, True])
def test_status_codes_map_to_typed_errors(service, target, wire, stream):
    client = GrpcPolicyClient(target, retry=FAST, stream=stream)
    session = client.create_session("task")
    bad = wire.observation()
    bad["state"] = np.zeros(3, np.float32)
    with pytest.raises(errors.InvalidObservation, match="state must have 5 values") as info:
        session.act(bad)
    assert info.value.grpc_code == "INVALID_ARGUMENT" and info.value.status == 422
    session.act(wire.observation())
    session._next_step = 4
    with pytest.raises(errors.StepConflict) as conflict:
        session.act(wire.observation())
    assert conflict.value.expected_step == 1
    assert conflict.value.message == "step 4 out of order: expected step 1"
    del service.sessions[session.session_id]
    session._next_step = 1
    with pytest.raises(errors.SessionNotFound, match="create a new session"):
        session.act(wire.observation())
    with pytest.raises(errors.SessionNotFound):
        client.get_session("nope")
    assert service.act_steps.count(4) == 1  # errors the server answered are not retried


def test_get_session_resumes_and_close_tolerates_a_gone_session(service, target, observation):
    client = GrpcPolicyClient(target, retry=FAST)
    session = client.create_session("task")
    session.act(observation)
    resumed = client.get_session(session.session_id)
    assert resumed.next_step == 1 and resumed.act(observation).step == 1
    session.close()
    resumed.close()  # already gone on the server: still fine


def test_health_readiness(service, target):
    client = GrpcPolicyClient(target, retry=FAST)
    assert not client.ready()
    with pytest.raises(errors.ServerNotReady, match="NOT_SERVING"):
        client.wait_until_ready(timeout_s=0.05, poll_s=0.01)
    service.health.set(SERVICE_NAME, health_pb2.HealthCheckResponse.SERVING)
    client.wait_until_ready(timeout_s=2, poll_s=0.01)


def test_unreachable_target_is_a_transport_error():
    client = GrpcPolicyClient("127.0.0.1:1", retry=RetryPolicy(attempts=2, timeout_s=0.5))
    with pytest.raises(errors.TransportError) as info:
        client.metadata()
    assert info.value.attempts == 2 and not info.value.connected


def test_connect_picks_grpc(target):
    client = connect(f"grpc://{target}", retry=FAST)
    assert isinstance(client, GrpcPolicyClient) and client.target == target
    assert client.metadata().model_name == "taskanchor-toy"
