"""One act round trip per call, over each transport, with the client library's own codecs.

The same classes talk to the real server and to the echo server, so both sides of the
comparison run the same client code on the same bytes: encode the request (the observation
encoded anew each call, as `PolicySession.act` does), send it, wait, decode and parse the reply.
Each call sends the next step of the session. `capture()` is one such call that returns the
reply's raw bytes, which the echo server then sends back.
"""

from __future__ import annotations

from typing import Any, Protocol

import httpx
from websockets.sync.client import ClientConnection, connect

from taskanchor_client import ActResult, HttpPolicyClient, Metadata, Observation, codec
from taskanchor_client.grpc import GrpcPolicyClient, observation_to_proto
from taskanchor_client.proto import policy_pb2

TIMEOUT_S = 60.0
TRANSPORTS = ("http_msgpack", "http_json", "grpc", "websocket")
STATE_KEY, PROMPT_KEY = "observation/state", "prompt"


class RoundTrip(Protocol):
    request_bytes: int
    server_timing: list[dict[str, float]]  # the server's timing_ms of every reply

    def __call__(self) -> object: ...

    def capture(self) -> bytes: ...

    def close(self) -> None: ...


def openpi_frame(metadata: Metadata, observation: Observation, prompt: str) -> dict[str, Any]:
    """An observation keyed as openpi's examples key it (docs/protocol.md, WebSocket): the
    first camera is `observation/image`, the others `observation/<name>_image`."""
    main = metadata.cameras[0].name
    frame: dict[str, Any] = {
        ("observation/image" if name == main else f"observation/{name}_image"): image
        for name, image in observation.images.items()
    }
    return {**frame, STATE_KEY: observation.state, PROMPT_KEY: prompt}


class HttpRoundTrip:
    """`POST /v1/sessions/{id}/act` in msgpack or JSON through `HttpPolicyClient`."""

    def __init__(self, url: str, encoding: str, session_id: str, observation: Observation):
        self.client = HttpPolicyClient(url, encoding=encoding, timeout=TIMEOUT_S)
        self.path = f"/v1/sessions/{session_id}/act"
        self.observation = observation.to_wire()
        self.media_type = f"application/{encoding}"
        self.step = 0
        self.request_bytes = len(self._body())
        self.server_timing: list[dict[str, float]] = []

    def _body(self) -> bytes:
        return self.client.encode({"step": self.step, "observation": self.observation})

    def __call__(self) -> ActResult:
        reply = self.client.request("POST", self.path, content=self._body(), timeout_s=TIMEOUT_S)
        self.step += 1
        result = ActResult.from_http(reply)
        self.server_timing.append(result.timing_ms)
        return result

    def capture(self) -> bytes:
        headers = {"Content-Type": self.media_type, "Accept": self.media_type}
        url = self.client.base_url + self.path
        response = httpx.post(url, content=self._body(), headers=headers, timeout=TIMEOUT_S)
        response.raise_for_status()
        self.step += 1
        return response.content

    def close(self) -> None:
        self.client.close()


class GrpcRoundTrip:
    """Unary `Act` through `GrpcPolicyClient`."""

    def __init__(self, target: str, session_id: str, observation: Observation):
        self.client = GrpcPolicyClient(target, timeout=TIMEOUT_S)
        self.session_id = session_id
        self.observation = observation
        self.step = 0
        self.request_bytes = self._request().ByteSize()
        self.server_timing: list[dict[str, float]] = []

    def _request(self) -> policy_pb2.ActRequest:
        return policy_pb2.ActRequest(
            session_id=self.session_id,
            step=self.step,
            observation=observation_to_proto(self.observation),
        )

    def _reply(self) -> policy_pb2.ActReply:
        reply = self.client.call(self.client.stub.Act, self._request(), TIMEOUT_S)
        self.step += 1
        return reply

    def __call__(self) -> ActResult:
        result = ActResult.from_proto(self._reply())
        self.server_timing.append(result.timing_ms)
        return result

    def capture(self) -> bytes:
        return self._reply().SerializeToString()

    def close(self) -> None:
        self.client.close()


class WebSocketRoundTrip:
    """openpi's exchange at `/openpi`: one binary msgpack frame out, one back; the connection
    is the session (the server creates it on the first frame)."""

    def __init__(self, url: str, frame: dict[str, Any]):
        # As openpi's WebsocketClientPolicy connects: no compression, no size limit.
        self.connection: ClientConnection = connect(url, compression=None, max_size=None)
        self.metadata_frame = self._receive()
        self.frame = frame
        self.request_bytes = len(codec.packb(frame))
        self.server_timing: list[dict[str, float]] = []

    def _receive(self) -> bytes:
        message = self.connection.recv(timeout=TIMEOUT_S)
        if isinstance(message, str):  # openpi servers send errors as text frames
            raise RuntimeError(f"the WebSocket server answered an error: {message}")
        return message

    def _exchange(self) -> bytes:
        self.connection.send(codec.packb(self.frame))
        return self._receive()

    def __call__(self) -> dict[str, Any]:
        reply = codec.unpackb(self._exchange())
        if "actions" not in reply:
            raise RuntimeError(f"the WebSocket reply has no actions: {sorted(reply)}")
        self.server_timing.append(reply.get("timing_ms", {}))
        return reply

    def capture(self) -> bytes:
        return self._exchange()

    def close(self) -> None:
        self.connection.close()
