"""API keys: required on every call but health and metrics (the API document and /docs too), a
session answers only to the key that created it, another key's session is answered exactly as an
unknown one (no existence oracle), and only digests of the keys are kept."""

from __future__ import annotations

import asyncio
import hashlib

import grpc
import numpy as np
import pytest
import websockets.sync.client

from taskanchor.serving import ApiKeys
from taskanchor.serving.errors import Unauthenticated
from taskanchor_client import codec
from taskanchor_client.proto import policy_pb2

ALPHA, BETA = "alpha-key-1234", "beta-key-5678"
MSGPACK = {"content-type": "application/msgpack"}


def _digest(key):
    return hashlib.sha256(key.encode()).hexdigest()


def test_keys_come_from_flags_and_the_environment_as_digests():
    keys = ApiKeys.from_flags_and_env([ALPHA], {"TASKANCHOR_API_KEY": f" {BETA} ,, gamma"})
    assert keys.digests == {_digest(ALPHA), _digest(BETA), _digest("gamma")}
    assert ALPHA not in repr(keys) and BETA not in repr(keys)
    assert keys.authenticate(f"Bearer {ALPHA}") == _digest(ALPHA)
    assert keys.authenticate(f"Api-Key {BETA}") == _digest(BETA)  # what openpi's client sends
    for header, message in [
        (None, "needs an API key"),
        ("", "needs an API key"),
        (f"Basic {ALPHA}", "malformed"),
        ("Bearer", "malformed"),
        ("Bearer wrong", "unknown API key"),
    ]:
        with pytest.raises(Unauthenticated, match=message):
            keys.authenticate(header)
    assert not ApiKeys.from_flags_and_env([], {}).enabled
    assert ApiKeys.from_flags_and_env([], {}).authenticate(None) is None


@pytest.fixture(scope="module")
def server(start_server):
    with start_server(api_keys=ApiKeys.from_keys([ALPHA, BETA])) as live:
        yield live


@pytest.fixture(scope="module")
def episode():
    rng = np.random.default_rng(8)
    return [
        {
            "images": {
                n: rng.integers(0, 256, (96, 96, 3), dtype=np.uint8) for n in ("main", "wrist")
            },
            "state": rng.standard_normal(5).astype(np.float32),
        }
        for _ in range(2)
    ]


def _bearer(key):
    return {"authorization": f"Bearer {key}"}


def _error(response, status, code):
    assert response.status_code == status, response.content
    error = (
        response.json()["error"]
        if "json" in response.headers["content-type"]
        else codec.unpackb(response.content)["error"]
    )
    assert error["code"] == code
    return error["message"]


def test_health_and_metrics_need_no_key(server):
    anonymous = server.http()
    for path in ("/healthz", "/readyz", "/metrics"):
        assert anonymous.get(path).status_code == 200


def test_the_api_document_and_docs_need_a_key(server):
    anonymous, alpha = server.http(), server.http(**_bearer(ALPHA))
    for path in ("/openapi.json", "/docs", "/docs/swagger-ui-bundle.js"):
        _error(anonymous.get(path), 401, "unauthenticated")
        assert alpha.get(path).status_code == 200, path
    document = alpha.get("/openapi.json").json()
    assert document["security"] == [{"apiKey": []}]
    assert document["paths"]["/healthz"]["get"]["security"] == []


def test_every_other_endpoint_needs_a_known_key(server):
    anonymous, wrong = server.http(), server.http(**_bearer("wrong"))
    assert "Authorization: Bearer" in _error(anonymous.get("/v1/metadata"), 401, "unauthenticated")
    assert "unknown API key" in _error(wrong.get("/v1/metadata"), 401, "unauthenticated")
    assert server.http(**_bearer(ALPHA)).get("/v1/metadata").status_code == 200
    body = codec.packb({"instruction": "stack"})
    _error(anonymous.post("/v1/sessions", content=body, headers=MSGPACK), 401, "unauthenticated")


def test_a_session_answers_only_to_its_key(server, episode):
    alpha, beta = server.http(**_bearer(ALPHA)), server.http(**_bearer(BETA))
    anonymous, wrong = server.http(), server.http(**_bearer("wrong"))
    sid = server.create(alpha, seed=3)
    assert server.act(alpha, sid, 0, episode[0]).status_code == 200
    stored = asyncio.run_coroutine_threadsafe(server.server.store.get(sid), server.loop).result()
    assert stored.owner == _digest(ALPHA)  # the digest, never the key

    act_body = codec.packb({"step": 1, "observation": episode[1]})
    by_body = codec.packb({"session_id": sid, "step": 1, "observation": episode[1]})
    for client, status, code in (
        (beta, 404, "session_not_found"),
        (anonymous, 401, "unauthenticated"),
        (wrong, 401, "unauthenticated"),
    ):
        _error(client.get(f"/v1/sessions/{sid}"), status, code)
        _error(
            client.post(f"/v1/sessions/{sid}/act", content=act_body, headers=MSGPACK), status, code
        )
        _error(client.post("/act", content=by_body, headers=MSGPACK), status, code)
        _error(client.delete(f"/v1/sessions/{sid}"), status, code)
    # Byte for byte the reply to a session that does not exist.
    unknown = "0" * 32
    for theirs, none in (
        (beta.get(f"/v1/sessions/{sid}"), beta.get(f"/v1/sessions/{unknown}")),
        (beta.delete(f"/v1/sessions/{sid}"), beta.delete(f"/v1/sessions/{unknown}")),
        (
            beta.post(f"/v1/sessions/{sid}/act", content=act_body, headers=MSGPACK),
            beta.post(f"/v1/sessions/{unknown}/act", content=act_body, headers=MSGPACK),
        ),
    ):
        assert (theirs.status_code, theirs.content) == (none.status_code, none.content)

    # Untouched: the next step equals that of a fresh session with the same seed.
    assert server.session(alpha, sid)["next_step"] == 1
    fresh = server.create(alpha, seed=3)
    server.act(alpha, fresh, 0, episode[0])
    mine = codec.unpackb(server.act(alpha, sid, 1, episode[1]).content)
    theirs = codec.unpackb(server.act(alpha, fresh, 1, episode[1]).content)
    np.testing.assert_array_equal(mine["actions"], theirs["actions"])
    assert alpha.delete(f"/v1/sessions/{sid}").status_code == 204
    assert alpha.get(f"/v1/sessions/{sid}").status_code == 404


def test_grpc_keys(server, episode, to_proto):
    stub = server.stub()
    alpha, beta = [("authorization", f"Bearer {ALPHA}")], [("authorization", f"Bearer {BETA}")]
    with pytest.raises(grpc.RpcError) as failure:
        stub.GetMetadata(policy_pb2.GetMetadataRequest())
    assert failure.value.code() == grpc.StatusCode.UNAUTHENTICATED
    session = stub.CreateSession(
        policy_pb2.CreateSessionRequest(instruction="stack", seed=1), metadata=alpha
    )
    request = policy_pb2.ActRequest(
        session_id=session.session_id, step=0, observation=to_proto(episode[0])
    )
    for call in (
        lambda: stub.Act(request, metadata=beta),
        lambda: list(stub.StreamAct(iter([request]), metadata=beta)),
        lambda: stub.GetSession(
            policy_pb2.GetSessionRequest(session_id=session.session_id), metadata=beta
        ),
        lambda: stub.CloseSession(
            policy_pb2.CloseSessionRequest(session_id=session.session_id), metadata=beta
        ),
    ):
        with pytest.raises(grpc.RpcError) as failure:
            call()
        assert failure.value.code() == grpc.StatusCode.NOT_FOUND
        with pytest.raises(grpc.RpcError) as unknown:
            stub.GetSession(policy_pb2.GetSessionRequest(session_id="0" * 32), metadata=beta)
        assert failure.value.details() == unknown.value.details()
    with pytest.raises(grpc.RpcError) as failure:
        stub.Act(request, metadata=[("authorization", "Bearer wrong")])
    assert failure.value.code() == grpc.StatusCode.UNAUTHENTICATED
    assert stub.Act(request, metadata=alpha).memory_frames == 1


def test_websocket_keys(server):
    url = server.http_url.replace("http", "ws") + "/openpi"
    with websockets.sync.client.connect(url) as ws:
        message = ws.recv()
        assert isinstance(message, str) and message.startswith("unauthenticated")
        with pytest.raises(websockets.ConnectionClosed) as closed:
            ws.recv()
    assert closed.value.rcvd.code == 1008
    headers = {"Authorization": f"Api-Key {ALPHA}"}
    with websockets.sync.client.connect(url, additional_headers=headers) as ws:
        assert codec.unpackb(ws.recv())["model_name"]
