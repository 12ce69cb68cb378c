"""`taskanchor serve` with no arguments serves the shipped default policy: over HTTP, gRPC and
the WebSocket, says in its metadata whether the weights are trained, documents its API at /docs,
and exits cleanly on SIGTERM."""

from __future__ import annotations

import grpc
import httpx
import websockets.sync.client

from taskanchor.policy.checkpoint import CONFIG_FILE, DEFAULT_DIR, RANDOM_DESCRIPTION
from taskanchor_client import codec
from taskanchor_client.proto import policy_pb2, policy_pb2_grpc


def test_no_arguments_serve_the_default_policy(spawn_server):
    with spawn_server(["taskanchor", "serve"]) as server:
        metadata = httpx.get(f"{server.http_url}/v1/metadata").json()
        with grpc.insecure_channel(server.grpc_target) as channel:
            stub = policy_pb2_grpc.PolicyServiceStub(channel)
            over_grpc = stub.GetMetadata(policy_pb2.GetMetadataRequest())
        url = server.http_url.replace("http", "ws") + "/openpi"
        with websockets.sync.client.connect(url) as ws:
            over_websocket = codec.unpackb(ws.recv())
        assert server.stop() == 0
    shipped = (DEFAULT_DIR / CONFIG_FILE).is_file()
    assert metadata["trained"] is shipped
    if not shipped:  # until the trained default lands: a random model, and it says so
        assert metadata["description"] == RANDOM_DESCRIPTION
        assert "randomly initialised" in metadata["description"]
    assert metadata["model_name"] == "taskanchor-small" and metadata["variant"] == "taskanchor"
    assert [c["name"] for c in metadata["cameras"]] == ["main", "wrist"]
    assert metadata["protocol_version"] == "1"
    assert (over_grpc.trained, over_grpc.description) == (shipped, metadata["description"])
    assert over_websocket == metadata
    assert "listening: HTTP and ws://0.0.0.0:" in server.output()


def test_openapi_documents_both_encodings_and_the_request_schemas(live):
    document = live.client.get("/openapi.json").json()
    act = document["paths"]["/v1/sessions/{session_id}/act"]["post"]
    content = act["requestBody"]["content"]
    assert set(content) == {"application/json", "application/msgpack"}
    assert content["application/msgpack"]["schema"]["$ref"].endswith("/ActRequest")
    schemas = document["components"]["schemas"]
    assert {"ActRequest", "ActBySessionRequest", "CreateSessionRequest", "Observation"} <= set(
        schemas
    )
    assert {"ActReply", "Session", "Metadata", "ErrorReply"} <= set(schemas)
    assert {"409", "422", "404"} <= set(act["responses"])
    assert "/act" in document["paths"] and "/healthz" in document["paths"]
    docs = live.client.get("/docs")
    assert docs.status_code == 200 and "swagger" in docs.text.lower()
