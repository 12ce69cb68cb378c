"""HttpPolicyClient against a fake protocol server in place of the network, and on real sockets."""

import contextlib
import http.server
import sys
import threading
import time
from typing import ClassVar

import numpy as np
import pytest

from taskanchor_client import codec, errors
from taskanchor_client.http import HttpPolicyClient
from taskanchor_client.http_connection import HttpRequest, HttpResponse
from taskanchor_client.retry import RetryPolicy

FAST = RetryPolicy(attempts=3, base_delay_s=0.001, max_delay_s=0.002, timeout_s=1.5)
REFUSED = errors.TransportError("cannot connect to http://policy: refused", connected=False)


class FakeServer:
    """The protocol's session and step rules, enough to test the client.

    failures: per (method, path), a list of actions for the next requests: a `TransportError`
    to raise *before* handling, ("after", error) to handle the request and then lose the reply,
    or an int status to answer with an error body.
    """

    def __init__(self, wire, content_type="application/msgpack"):
        self.wire = wire
        self.content_type = content_type
        self.sessions: dict[str, dict] = {}
        self.requests: list[HttpRequest] = []
        self.failures: dict[tuple[str, str], list] = {}
        self.ready = True

    def _reply(self, status, body=None):
        if body is None:
            return HttpResponse(status, "", b"")
        if self.content_type == "application/msgpack":
            return HttpResponse(status, self.content_type, codec.packb(body))
        return HttpResponse(status, self.content_type, codec.json_dumps(body))

    def _error(self, status, code, message, **extra):
        return self._reply(status, {"error": {"code": code, "message": message, **extra}})

    def _decode(self, request):
        if request.headers["Content-Type"] == "application/msgpack":
            return codec.unpackb(request.body)
        return codec.json_loads(request.body)

    def __call__(self, request: HttpRequest) -> HttpResponse:
        self.requests.append(request)
        key = (request.method, request.path)
        planned = self.failures.get(key)
        action = planned.pop(0) if planned else None
        if isinstance(action, Exception):
            raise action
        if isinstance(action, int):
            return self._error(action, "planned", f"planned failure {action}")
        response = self._handle(request)
        if isinstance(action, tuple):  # handled, then the reply is lost
            raise action[1]
        return response

    def _handle(self, request):
        path, method = request.path, request.method
        if path == "/readyz":
            return self._reply(200 if self.ready else 503, {"ready": self.ready})
        if path == "/healthz":
            return self._reply(200, {"status": "ok"})
        if path == "/v1/metadata":
            return self._reply(200, self.wire.metadata())
        if path == "/v1/sessions" and method == "POST":
            body = self._decode(request)
            session_id = f"s-{len(self.sessions) + 1}"
            self.sessions[session_id] = {
                "info": {**self.wire.session(session_id), "instruction": body["instruction"]},
                "replies": {},
                "bodies": {},
            }
            return self._reply(201, self.sessions[session_id]["info"])
        parts = path.split("/")  # ['', 'v1', 'sessions', id, ('act')]
        session = self.sessions.get(parts[3])
        if session is None:
            return self._error(404, "session_not_found", "unknown session: create a new session")
        info = session["info"]
        if method == "GET":
            return self._reply(200, info)
        if method == "DELETE":
            del self.sessions[parts[3]]
            return self._reply(204)
        body = self._decode(request)
        step = body["step"]
        if step in session["replies"]:
            if session["bodies"][step] != request.body:
                return self._error(409, "step_conflict", f"observation of step {step} differs")
            return self._reply(200, {**session["replies"][step], "replayed": True})
        if step != info["next_step"]:
            return self._error(
                409,
                "step_conflict",
                f"step {step} out of order: expected step {info['next_step']}",
                expected_step=info["next_step"],
            )
        state = np.asarray(body["observation"]["state"])
        if state.shape != (5,):
            return self._error(422, "invalid_observation", f"state has shape {state.shape}")
        reply = self.wire.act(parts[3], step)
        session["replies"][step], session["bodies"][step] = reply, request.body
        info["next_step"] += 1
        info["memory_frames"] += 1
        return self._reply(200, reply)


@pytest.fixture
def server(wire):
    return FakeServer(wire)


def _client(server, **kwargs):
    kwargs.setdefault("retry", FAST)
    return HttpPolicyClient("http://policy", send=server, **kwargs)


def _act_requests(server):
    return [r for r in server.requests if r.path.endswith("/act")]


def test_session_numbers_steps_and_closes(server, observation):
    with _client(server, api_key="k3y") as client:
        assert client.metadata().prediction_horizon == 20
        with client.create_session("put the block back", seed=3) as session:
            results = [session.act(observation) for _ in range(3)]
            info = session.info()
        assert session.session_id not in server.sessions  # DELETE on exit
    assert [r.step for r in results] == [0, 1, 2]
    assert all(not r.replayed and r.attempts == 1 and r.latency_ms > 0 for r in results)
    assert results[2].actions.dtype == np.float32 and results[2].actions.shape == (20, 5)
    np.testing.assert_array_equal(results[2].actions, np.full((20, 5), 2, np.float32))
    assert info.next_step == 3 and info.memory_frames == 3
    assert [codec.unpackb(r.body)["step"] for r in _act_requests(server)] == [0, 1, 2]
    create = codec.unpackb(server.requests[1].body)
    assert create == {"instruction": "put the block back", "seed": 3}
    assert all(r.headers["Authorization"] == "Bearer k3y" for r in server.requests)
    assert all(r.headers["Content-Type"] == "application/msgpack" for r in _act_requests(server))


def test_timeout_before_the_server_answers_retries_the_same_step(server, observation):
    client = _client(server)
    session = client.create_session("task")
    session.act(observation)
    server.failures[("POST", f"/v1/sessions/{session.session_id}/act")] = [
        errors.TransportError("no reply within 1.5 s")
    ]
    result = session.act(observation)
    acts = _act_requests(server)
    assert result.step == 1 and result.attempts == 2 and not result.replayed
    assert [codec.unpackb(r.body)["step"] for r in acts] == [0, 1, 1]
    assert acts[1].body == acts[2].body  # the same bytes, encoded once
    assert session.next_step == 2


def test_lost_reply_is_replayed_without_a_second_memory_frame(server, observation):
    client = _client(server)
    session = client.create_session("task")
    path = f"/v1/sessions/{session.session_id}/act"
    server.failures[("POST", path)] = [("after", errors.TransportError("connection dropped"))]
    result = session.act(observation)
    assert result.step == 0 and result.replayed and result.attempts == 2
    assert server.sessions[session.session_id]["info"]["memory_frames"] == 1
    assert session.act(observation).step == 1


def test_exhausted_retries_raise_transport_error_and_keep_the_step(server, observation):
    client = _client(server)
    session = client.create_session("task")
    path = f"/v1/sessions/{session.session_id}/act"
    server.failures[("POST", path)] = [REFUSED] * FAST.attempts
    with pytest.raises(errors.TransportError, match="gave up after 3 attempt") as info:
        session.act(observation)
    assert info.value.attempts == 3 and not info.value.connected
    assert len(_act_requests(server)) == 3
    assert session.next_step == 0
    assert session.act(observation).step == 0  # the server is back: the same step goes


def test_not_ready_is_retried(server, observation):
    client = _client(server)
    session = client.create_session("task")
    server.failures[("POST", f"/v1/sessions/{session.session_id}/act")] = [503]
    assert session.act(observation).attempts == 2


@pytest.mark.parametrize(
    ("setup", "error_cls", "message"),
    [
        ("unknown", errors.SessionNotFound, "unknown session: create a new session"),
        ("ahead", errors.StepConflict, "step 5 out of order: expected step 0"),
        ("bad_state", errors.InvalidObservation, "state has shape (4,)"),
    ],
)
def test_server_errors_are_typed_and_not_retried(server, wire, setup, error_cls, message):
    client = _client(server)
    session = client.create_session("task")
    observation = wire.observation()
    if setup == "unknown":
        del server.sessions[session.session_id]
    if setup == "ahead":
        session = client.get_session(session.session_id)
        session._next_step = 5  # a client that lost track of its steps
    if setup == "bad_state":
        observation["state"] = observation["state"][:4]
    with pytest.raises(error_cls) as info:
        session.act(observation)
    assert info.value.message == message
    assert len(_act_requests(server)) == 1
    if setup == "ahead":
        assert info.value.expected_step == 0 and info.value.status == 409


def test_changed_observation_on_a_finished_step_is_a_conflict(server, wire):
    client = _client(server)
    session = client.create_session("task")
    session.act(wire.observation(0))
    session._next_step = 0  # replay step 0 with another observation
    with pytest.raises(errors.StepConflict, match="differs"):
        session.act(wire.observation(1))


def test_get_session_resumes_at_the_servers_next_step(server, observation):
    client = _client(server)
    first = client.create_session("task")
    first.act(observation)
    first.act(observation)
    resumed = client.get_session(first.session_id)
    assert resumed.next_step == 2
    assert resumed.act(observation).step == 2


def test_json_encoding(wire, observation):
    server = FakeServer(wire, content_type="application/json")
    client = _client(server, encoding="json")
    session = client.create_session("task")
    result = session.act(observation)
    request = _act_requests(server)[0]
    assert request.headers["Content-Type"] == "application/json"
    body = codec.json_loads(request.body)
    assert body["observation"]["images"]["main"] == observation["images"]["main"].tolist()
    assert result.actions.dtype == np.float32 and result.actions.shape == (20, 5)


def test_create_session_is_retried_only_when_unsent(server):
    client = _client(server)
    server.failures[("POST", "/v1/sessions")] = [REFUSED]
    assert client.create_session("task").session_id == "s-1"
    server.failures[("POST", "/v1/sessions")] = [("after", errors.TransportError("no reply"))]
    with pytest.raises(errors.TransportError):
        client.create_session("task")  # it may exist now: a retry could make a second one
    assert len(server.sessions) == 2


def test_timeout_is_applied_per_attempt(server):
    client = _client(server, retry=RetryPolicy(timeout_s=0.25))
    client.metadata()
    assert server.requests[-1].timeout_s == 0.25
    assert _client(server, retry=None, timeout=3.0).retry.timeout_s == 3.0


def test_health_and_readiness(server):
    client = _client(server, api_key="k3y")
    server.ready = False
    assert client.healthy() and not client.ready()
    with pytest.raises(errors.ServerNotReady):
        client.wait_until_ready(timeout_s=0.05, poll_s=0.01)
    server.failures[("GET", "/readyz")] = [503, 503]
    server.ready = True
    client.wait_until_ready(timeout_s=5, poll_s=0.01)
    probes = [r for r in server.requests if r.path in ("/readyz", "/healthz")]
    assert probes and all("Authorization" not in r.headers for r in probes)


def test_unreachable_server_is_a_transport_error():
    def refuse(request):
        raise REFUSED

    client = HttpPolicyClient("http://nowhere", retry=FAST, send=refuse)
    assert not client.ready()
    with pytest.raises(errors.TransportError, match="not reachable") as info:
        client.wait_until_ready(timeout_s=0.02, poll_s=0.01)
    assert not info.value.connected


def test_close_is_idempotent_and_tolerates_a_gone_session(server):
    client = _client(server)
    session = client.create_session("task")
    del server.sessions[session.session_id]
    session.close()
    session.close()
    deletes = [r for r in server.requests if r.method == "DELETE"]
    assert len(deletes) == 1
    with pytest.raises(RuntimeError, match="closed"):
        session.act({"images": {}, "state": np.zeros(5, np.float32)})


def test_malformed_reply_is_bad_reply(server, observation):
    client = _client(server)
    session = client.create_session("task")
    original = server._handle

    def broken(request):
        if request.path.endswith("/act"):
            return HttpResponse(200, "application/msgpack", b"\xc1")
        return original(request)

    server._handle = broken
    with pytest.raises(errors.BadReply, match="malformed msgpack"):
        session.act(observation)


def test_error_body_that_is_not_the_protocols(server):
    def proxy(request):
        return HttpResponse(502, "text/html", b"<html>bad gateway</html>")

    client = HttpPolicyClient("http://p", retry=FAST, send=proxy)
    with pytest.raises(errors.PolicyServerError, match="HTTP 502: <html>bad gateway"):
        client.metadata()


def test_observation_is_checked_before_sending(server):
    client = _client(server)
    session = client.create_session("task")
    with pytest.raises(ValueError, match="must be uint8"):
        session.act({"images": {"main": np.zeros((4, 4, 3))}, "state": np.zeros(5)})
    assert not _act_requests(server)


class _SlowOnce(http.server.BaseHTTPRequestHandler):
    """A real HTTP server whose first act reply comes after the client's timeout."""

    calls: ClassVar[list[int]] = []

    def do_POST(self):
        body = codec.unpackb(self.rfile.read(int(self.headers["content-length"])))
        self.calls.append(body["step"])
        if len(self.calls) == 1:
            time.sleep(1.2)
        reply = codec.packb(
            {
                "session_id": "s-1",
                "step": body["step"],
                "actions": np.zeros((20, 5), np.float32),
                "coordinate": None,
                "memory_frames": 1,
                "timing_ms": {},
                "replayed": len(self.calls) > 1,
            }
        )
        with contextlib.suppress(BrokenPipeError, ConnectionResetError):  # the client gave up
            self.send_response(200)
            self.send_header("content-type", "application/msgpack")
            self.send_header("content-length", str(len(reply)))
            self.end_headers()
            self.wfile.write(reply)

    def log_message(self, *args):
        pass


class _QuietServer(http.server.ThreadingHTTPServer):
    """Says nothing when the client hangs up first (the timed-out reply's flush)."""

    def handle_error(self, request, client_address):
        if not isinstance(sys.exc_info()[1], ConnectionError):
            super().handle_error(request, client_address)


def test_real_socket_timeout_is_retried(observation):
    server = _QuietServer(("127.0.0.1", 0), _SlowOnce)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        client = HttpPolicyClient(
            f"http://127.0.0.1:{server.server_address[1]}",
            retry=RetryPolicy(attempts=3, base_delay_s=0.01, timeout_s=0.6),
        )
        from taskanchor_client.http import HttpPolicySession

        result = HttpPolicySession(client, "s-1").act(observation)
    finally:
        server.shutdown()
        server.server_close()
    assert _SlowOnce.calls == [0, 0] and result.attempts == 2 and result.replayed
