"""The transport floor: the server's stack with nothing behind it.

FastAPI on uvicorn (HTTP at `POST /v1/sessions/{id}/act`, the WebSocket at `/openpi`) and a
`grpc.aio` `PolicyService` (`Act`) in one event loop, configured as `taskanchor serve` configures
them. Each act request is read in full and answered with a stored reply: the bytes the real
server sent for the same observation (stored with `PUT /echo/replies/{kind}`), so request and
reply sizes match the real call exactly and only the server's own work is missing.

    python -m taskanchor_bench.latency.echo_server --http-port 8100 --grpc-port 50151
"""

from __future__ import annotations

import argparse
import asyncio
from collections.abc import Sequence
from typing import Any

import grpc
import uvicorn
from fastapi import FastAPI, Request, Response, WebSocket

from taskanchor_client.proto import policy_pb2, policy_pb2_grpc

MAX_MESSAGE_BYTES = 16 * 2**20  # the server's default --max-request-mb
REPLY_KINDS = ("msgpack", "json", "websocket", "websocket_metadata", "grpc")
_MEDIA_TYPES = {"application/msgpack": "msgpack", "application/json": "json"}


class StoredReplies:
    """The reply bytes of each kind, as the real server sent them."""

    def __init__(self) -> None:
        self.bodies: dict[str, bytes] = {}
        self.grpc_reply: policy_pb2.ActReply | None = None

    def store(self, kind: str, body: bytes) -> None:
        if kind not in REPLY_KINDS:
            raise ValueError(f"unknown reply kind {kind!r}; choose from {REPLY_KINDS}")
        self.bodies[kind] = body
        if kind == "grpc":
            self.grpc_reply = policy_pb2.ActReply.FromString(body)


def build_app(replies: StoredReplies) -> FastAPI:
    app = FastAPI(title="transport floor")

    @app.get("/readyz")
    async def readyz() -> dict[str, str]:
        return {"status": "ready"}

    @app.put("/echo/replies/{kind}", status_code=204)
    async def store(kind: str, request: Request) -> Response:
        replies.store(kind, await request.body())
        return Response(status_code=204)

    @app.post("/v1/sessions/{session_id}/act")
    async def act(session_id: str, request: Request) -> Response:
        await request.body()
        media_type = request.headers.get("content-type", "application/msgpack")
        return Response(replies.bodies[_MEDIA_TYPES[media_type]], media_type=media_type)

    @app.websocket("/openpi")
    async def openpi(websocket: WebSocket) -> None:
        await websocket.accept()
        await websocket.send_bytes(replies.bodies["websocket_metadata"])
        while True:
            message = await websocket.receive()
            if message["type"] == "websocket.disconnect":
                return
            await websocket.send_bytes(replies.bodies["websocket"])

    return app


class EchoPolicyService(policy_pb2_grpc.PolicyServiceServicer):
    def __init__(self, replies: StoredReplies) -> None:
        self.replies = replies

    async def Act(self, request: Any, context: grpc.aio.ServicerContext) -> Any:
        return self.replies.grpc_reply


async def serve(host: str, http_port: int, grpc_port: int) -> None:
    replies = StoredReplies()
    grpc_server = grpc.aio.server(
        options=[
            ("grpc.max_receive_message_length", MAX_MESSAGE_BYTES),
            ("grpc.max_send_message_length", MAX_MESSAGE_BYTES),
        ]
    )
    policy_pb2_grpc.add_PolicyServiceServicer_to_server(EchoPolicyService(replies), grpc_server)
    grpc_server.add_insecure_port(f"{host}:{grpc_port}")
    await grpc_server.start()
    config = uvicorn.Config(
        build_app(replies),
        host=host,
        port=http_port,
        lifespan="off",
        log_config=None,
        access_log=False,
        ws_max_size=MAX_MESSAGE_BYTES,
    )
    try:
        await uvicorn.Server(config).serve()
    finally:
        await grpc_server.stop(0)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--http-port", type=int, required=True)
    parser.add_argument("--grpc-port", type=int, required=True)
    args = parser.parse_args(argv)
    asyncio.run(serve(args.host, args.http_port, args.grpc_port))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
