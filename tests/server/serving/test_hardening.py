"""The cases of an independent attack on a running server, one regression test each: deep
nesting, clients that leave mid-body, corrupt protobuf, 405 without Allow, the API document
against what the server accepts, quotas, the memory budget, the docs page, and log lines.

Each failed before the fix: a 500 with two tracebacks, a 500 counted for a dropped client,
UNKNOWN, no Allow, a refused float step, an evicted live session, a misleading 404, a CDN page,
a session id at INFO."""

from __future__ import annotations

import dataclasses
import http.client
import json
import logging
import re
import socket
import time

import grpc
import numpy as np
import pytest
from support.tiny_policy import CAMERA, tiny_loader, tiny_observation

from taskanchor.serving import ApiKeys, SessionLimits
from taskanchor_client import codec
from taskanchor_client.proto import policy_pb2

MSGPACK = {"content-type": "application/msgpack"}
JSON = {"content-type": "application/json"}
K1, K2 = "key-one-1234", "key-two-5678"


@pytest.fixture(scope="module")
def server(start_server, tiny_checkpoint):
    with start_server(loader=tiny_loader(tiny_checkpoint)) as live:
        yield live


def _error(response, status):
    assert response.status_code == status, response.content
    kind = response.headers["content-type"]
    body = codec.unpackb(response.content) if "msgpack" in kind else response.json()
    assert body["error"]["message"], body  # never an empty message
    return body["error"]


def _no_tracebacks(records):
    bad = [r for r in records if r.exc_info or r.levelno >= logging.ERROR]
    assert not bad, [r.getMessage() for r in bad]


def _deep(levels: int) -> str:
    return "[" * levels + "]" * levels


# ---- 1. nesting beyond the parsers' limits, in the body and inside the observation ------------


def _deep_bodies(session_id: str) -> dict[str, tuple[str, bytes]]:
    deep = _deep(2000)
    observation = f'{{"step": 0, "observation": {{"images": {{"main": {deep}}}, "state": []}}}}'
    return {
        "create": ("/v1/sessions", deep.encode()),
        "act by body": ("/act", deep.encode()),
        "act": (f"/v1/sessions/{session_id}/act", deep.encode()),
        "inside observation": (f"/v1/sessions/{session_id}/act", observation.encode()),
    }


@pytest.mark.parametrize("case", ["create", "act by body", "act", "inside observation"])
def test_json_nested_2000_deep_is_a_400_and_the_connection_stays_usable(server, case, caplog):
    sid = server.create(server.client, seed=1)
    path, body = _deep_bodies(sid)[case]
    connection = http.client.HTTPConnection("127.0.0.1", int(server.http_url.rsplit(":", 1)[1]))
    with caplog.at_level(logging.INFO):
        connection.request("POST", path, body=body, headers=JSON)
        reply = connection.getresponse()
        error = json.loads(reply.read())["error"]
        assert reply.status == 400 and error["code"] == "bad_request"
        assert "nested deeper" in error["message"]
        connection.request("GET", "/healthz")  # the same keep-alive connection
        assert connection.getresponse().status == 200
    connection.close()
    _no_tracebacks(caplog.records)


def test_deep_but_parsable_values_are_refused_with_a_short_message(server, caplog):
    deep = json.loads(_deep(600))
    rng = np.random.default_rng(1)
    observation = codec.to_jsonable(tiny_observation(rng))
    observation["images"]["main"] = deep
    sid = server.create(server.client, seed=2)
    client = server.client
    with caplog.at_level(logging.INFO):
        for path, body in (
            ("/v1/sessions", {"instruction": deep}),
            ("/v1/sessions", {"instruction": "stack", "seed": deep}),
            (f"/v1/sessions/{sid}/act", {"step": deep, "observation": observation}),
            (f"/v1/sessions/{sid}/act", {"step": 0, "observation": observation}),
            ("/act", {"session_id": deep, "step": 0, "observation": observation}),
        ):
            response = client.post(path, content=json.dumps(body), headers=JSON)
            assert response.status_code in (400, 422), response.text
            assert 0 < len(response.json()["error"]["message"]) < 500
    _no_tracebacks(caplog.records)


def test_msgpack_nested_100000_deep_is_a_400_with_a_message(server):
    sid = server.create(server.client, seed=3)
    body = b"\x91" * 100_000 + b"\x00"
    for path in ("/v1/sessions", f"/v1/sessions/{sid}/act", "/act"):
        error = _error(server.client.post(path, content=body, headers=MSGPACK), 400)
        assert "nested deeper" in error["message"]


# ---- 2. a client that leaves mid-body ----------------------------------------------------------


def _counted(metrics: str, status: str) -> float:
    total = 0.0
    for line in metrics.splitlines():
        if line.startswith("taskanchor_requests_total{") and f'status="{status}"' in line:
            total += float(line.split()[-1])
    return total


def test_a_client_that_leaves_mid_body_is_counted_as_client_closed_not_500(server, caplog):
    sid = server.create(server.client, seed=4)
    body = codec.packb({"step": 0, "observation": tiny_observation(np.random.default_rng(2))})
    head = (
        f"POST /v1/sessions/{sid}/act HTTP/1.1\r\nHost: test\r\n"
        f"Content-Type: application/msgpack\r\nContent-Length: {len(body)}\r\n\r\n"
    )
    before = _counted(server.metrics(), "client_closed")
    with caplog.at_level(logging.INFO):
        with socket.create_connection(("127.0.0.1", int(server.http_url.rsplit(":", 1)[1]))) as s:
            s.sendall(head.encode() + body[: len(body) // 2])
        deadline = time.monotonic() + 10
        while _counted(server.metrics(), "client_closed") == before:
            assert time.monotonic() < deadline, "the dropped request was never counted"
            time.sleep(0.05)
    metrics = server.metrics()
    assert _counted(metrics, "500") == 0
    assert 'endpoint="/v1/sessions/{session_id}/act",status="client_closed"' in metrics
    closed = [r for r in caplog.records if "closed the connection" in r.getMessage()]
    assert len(closed) == 1 and closed[0].levelno == logging.INFO
    assert sid not in closed[0].getMessage()
    _no_tracebacks(caplog.records)
    assert server.session(server.client, sid)["next_step"] == 0  # nothing happened to it


# ---- 3. corrupt protobuf -----------------------------------------------------------------------


@pytest.mark.parametrize("method", ["Act", "CreateSession", "GetSession", "CloseSession"])
def test_malformed_protobuf_is_invalid_argument_with_a_message(server, method):
    channel = grpc.insecure_channel(server.grpc_target)
    call = channel.unary_unary(f"/taskanchor.v1.PolicyService/{method}")
    with pytest.raises(grpc.RpcError) as failure:
        call(b"\xff" * 1000)
    assert failure.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert "not a valid" in failure.value.details() and "protobuf" in failure.value.details()
    stream = channel.stream_stream("/taskanchor.v1.PolicyService/StreamAct")
    with pytest.raises(grpc.RpcError) as failure:
        list(stream(iter([b"\xff" * 10])))
    assert failure.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    channel.close()
    assert _counted(server.metrics(), "INTERNAL") == 0


# ---- 6. 405 carries Allow ----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("method", "path", "allowed"),
    [
        ("PUT", "/v1/sessions", "POST"),
        ("PATCH", "/v1/sessions/" + "0" * 32, "DELETE, GET"),
        ("GET", "/act", "POST"),
        ("POST", "/healthz", "GET"),
        ("DELETE", "/v1/sessions/" + "0" * 32 + "/act", "POST"),
    ],
)
def test_405_lists_every_allowed_method(server, method, path, allowed):
    response = server.client.request(method, path)
    assert response.status_code == 405
    assert response.headers["allow"] == allowed
    assert response.json()["error"]["code"] == "method_not_allowed"


# ---- 7. the API document says what the server enforces ---------------------------------------


def test_the_api_document_states_the_observation_the_model_needs(server):
    document = server.client.get("/openapi.json").json()
    schemas = document["components"]["schemas"]
    images = schemas["Observation"]["properties"]["images"]
    assert images["required"] == ["main", "wrist"] and images["additionalProperties"] is False
    main = images["properties"]["main"]
    assert (main["minItems"], main["maxItems"]) == (CAMERA, CAMERA)
    assert main["items"]["items"]["items"] == {"type": "integer", "minimum": 0, "maximum": 255}
    state = schemas["Observation"]["properties"]["state"]
    assert (state["minItems"], state["maxItems"]) == (5, 5)
    instruction = schemas["CreateSessionRequest"]["properties"]["instruction"]
    assert instruction["minLength"] == 1 and instruction["pattern"] == r"\S"
    assert schemas["ActRequest"]["properties"]["step"]["type"] == "integer"


def test_a_json_step_with_no_fraction_is_the_integer_it_spells(server):
    """JSON has one number type: 1835.0 is a valid `integer` by the document."""
    client, rng = server.client, np.random.default_rng(3)
    sid = server.create(client, seed=5)
    for step in (0.0, 1.0):
        body = codec.json_dumps({"step": step, "observation": tiny_observation(rng)})
        response = client.post(f"/v1/sessions/{sid}/act", content=body, headers=JSON)
        assert response.status_code == 200, response.text
        assert response.json()["step"] == int(step)
    body = json.dumps({"instruction": "stack", "seed": 7.0})
    assert client.post("/v1/sessions", content=body, headers=JSON).json()["seed"] == 7


def test_an_instruction_of_only_whitespace_or_a_lone_surrogate_is_refused(server):
    for text in ('"   "', '"\\u2003"', '"\\ud800"'):
        body = f'{{"instruction": {text}}}'
        _error(server.client.post("/v1/sessions", content=body, headers=JSON), 400)


# ---- 5. quotas: a key making room evicts only its own sessions; active ones are never evicted --


def test_a_key_at_its_quota_never_evicts_another_keys_session(start_server, tiny_checkpoint):
    limits = SessionLimits(max_sessions=4, max_sessions_per_key=2, active_window_s=0.5)
    keys = ApiKeys.from_keys([K1, K2])
    with start_server(loader=tiny_loader(tiny_checkpoint), api_keys=keys, sessions=limits) as live:
        one = live.http(authorization=f"Bearer {K1}")
        two = live.http(authorization=f"Bearer {K2}")
        mine = [live.create(one, seed=i) for i in range(2)]
        time.sleep(0.6)  # K1's sessions are inactive now, and the least recently used
        theirs = [live.create(two, seed=i) for i in range(2)]
        body = codec.packb({"instruction": "stack"})
        error = _error(two.post("/v1/sessions", content=body, headers=MSGPACK), 429)
        assert error["code"] == "too_many_sessions" and "quota of 2" in error["message"]
        with pytest.raises(grpc.RpcError) as refused:
            live.stub().CreateSession(
                policy_pb2.CreateSessionRequest(instruction="stack"),
                metadata=[("authorization", f"Bearer {K2}")],
            )
        assert refused.value.code() == grpc.StatusCode.RESOURCE_EXHAUSTED
        time.sleep(0.6)  # now K2's own sessions may go, and only they
        third = live.create(two, seed=9)
        for sid in mine:
            assert one.get(f"/v1/sessions/{sid}").status_code == 200
        alive = [two.get(f"/v1/sessions/{sid}").status_code for sid in [*theirs, third]]
        assert sorted(alive) == [200, 200, 404]
        assert 'taskanchor_sessions_evicted_total{reason="key_quota"} 1.0' in live.metrics()


def test_without_keys_a_full_server_refuses_instead_of_flushing_live_sessions(
    start_server, tiny_checkpoint
):
    limits = SessionLimits(max_sessions=2)
    with start_server(loader=tiny_loader(tiny_checkpoint), sessions=limits) as live:
        client = live.client
        live_ids = [live.create(client, seed=i) for i in range(2)]
        body = codec.packb({"instruction": "stack"})
        error = _error(client.post("/v1/sessions", content=body, headers=MSGPACK), 429)
        assert "limit of 2 sessions" in error["message"]
        for sid in live_ids:
            assert client.get(f"/v1/sessions/{sid}").status_code == 200


# ---- 8. the memory budget, the docs page, log lines ------------------------------------------


def test_a_step_beyond_the_memory_budget_is_refused_before_it_is_computed(
    start_server, tiny_checkpoint
):
    # The reference path keeps one 64-byte frame a step: five frames fit, a sixth does not.
    limits = SessionLimits(memory_budget_bytes=5 * 64 + 10)
    loader = tiny_loader(tiny_checkpoint, memory_path="reference")
    with start_server(loader=loader, sessions=limits) as live:
        client, rng = live.client, np.random.default_rng(4)
        sid = live.create(client, seed=1)
        for step in range(5):
            assert live.act(client, sid, step, tiny_observation(rng)).status_code == 200
        forwards = live.batch_counts()[0]
        error = _error(live.act(client, sid, 5, tiny_observation(rng)), 507)
        assert error["code"] == "memory_budget_exceeded"
        assert f"budget of {5 * 64 + 10} bytes" in error["message"]
        assert live.batch_counts()[0] == forwards  # refused before the forward
        session = live.session(client, sid)  # kept, at its step
        assert (session["next_step"], session["memory_frames"]) == (5, 5)


def test_docs_are_served_from_the_package(server):
    page = server.client.get("/docs")
    assert page.status_code == 200 and "swagger" in page.text.lower()
    urls = re.findall(r'(?:src|href)="([^"]+)"', page.text)
    assert urls and all(url.startswith("/docs/") for url in urls), urls
    for url in urls:
        assert server.client.get(url).status_code == 200, url
    assert "https://" not in page.text
    assert server.client.get("/redoc").status_code == 404


def test_refused_requests_log_no_session_id(server, caplog):
    client, rng = server.client, np.random.default_rng(5)
    sid = server.create(client, seed=6)
    assert client.delete(f"/v1/sessions/{sid}").status_code == 204
    with caplog.at_level(logging.INFO):
        assert server.act(client, sid, 0, tiny_observation(rng)).status_code == 404
        assert client.get(f"/v1/sessions/{sid}").status_code == 404
        observation = tiny_observation(rng)
        body = codec.packb({"session_id": sid + "x" * 200, "step": 0, "observation": observation})
        assert client.post("/act", content=body, headers=MSGPACK).status_code == 400
        with pytest.raises(grpc.RpcError):
            server.stub().GetSession(policy_pb2.GetSessionRequest(session_id=sid))
    lines = [r.getMessage() for r in caplog.records if r.name.startswith("taskanchor")]
    assert len(lines) == 4 and not [line for line in lines if sid in line]


class NonFinitePolicy:
    """The tiny policy, its actions replaced by NaN: what a model may do on an odd input."""

    def __init__(self, policy):
        self.policy, self.metadata = policy, policy.metadata

    def __getattr__(self, name):
        return getattr(self.policy, name)

    def act_batch(self, inputs):
        outputs = self.policy.act_batch(inputs)
        return [dataclasses.replace(o, actions=np.full_like(o.actions, np.nan)) for o in outputs]


def test_non_finite_actions_never_reach_the_client(start_server, tiny_checkpoint):
    loader = tiny_loader(tiny_checkpoint)
    with start_server(loader=lambda: NonFinitePolicy(loader())) as live:
        sid = live.create(live.client, seed=1)
        error = _error(
            live.act(live.client, sid, 0, tiny_observation(np.random.default_rng(6))), 422
        )
        assert "not finite" in error["message"]
        assert live.session(live.client, sid)["next_step"] == 0  # not committed
