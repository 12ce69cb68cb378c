"""taskanchor-client: the thin client of the TaskAnchor policy server (numpy, msgpack).

    connect(url) -> PolicyClient            HTTP ("http://host:8000") or gRPC ("grpc://host:50051")
    client.create_session(instruction) -> PolicySession
    session.act({"images": {...}, "state": ...}) -> ActResult
    RobotLoop(protocol, max_steps).run(env, session) -> EpisodeRecord

The gRPC transport (`GrpcPolicyClient`) needs `pip install "taskanchor-client[grpc]"`; it is
imported only when asked for, so this package imports without grpcio.
"""

from __future__ import annotations

from typing import Any

from taskanchor_client.connection import connect
from taskanchor_client.errors import (
    BadReply,
    BadRequest,
    Forbidden,
    InvalidObservation,
    PolicyServerError,
    RequestTooLarge,
    ServerNotReady,
    SessionNotFound,
    StepConflict,
    TransportError,
    Unauthenticated,
)
from taskanchor_client.http import HttpPolicyClient, HttpPolicySession
from taskanchor_client.retry import RetryPolicy
from taskanchor_client.runtime import (
    RMBENCH,
    ROBOMEMARENA,
    EpisodeRecord,
    ExecutionProtocol,
    ReplyEvent,
    RobotLoop,
    StepEvent,
)
from taskanchor_client.session import PolicyClient, PolicySession
from taskanchor_client.types import (
    ActResult,
    Camera,
    Metadata,
    Observation,
    PolicyEntry,
    SessionInfo,
)

# Provided on first access (and left out of __all__), so that a star import needs no grpcio.
_GRPC_NAMES = ("GrpcPolicyClient", "GrpcPolicySession", "GrpcStreamingSession")


def __getattr__(name: str) -> Any:
    if name in _GRPC_NAMES:
        from taskanchor_client import grpc  # needs the optional grpc extra

        return getattr(grpc, name)
    raise AttributeError(f"module 'taskanchor_client' has no attribute {name!r}")


__all__ = [
    "RMBENCH",
    "ROBOMEMARENA",
    "ActResult",
    "BadReply",
    "BadRequest",
    "Camera",
    "EpisodeRecord",
    "ExecutionProtocol",
    "Forbidden",
    "HttpPolicyClient",
    "HttpPolicySession",
    "InvalidObservation",
    "Metadata",
    "Observation",
    "PolicyClient",
    "PolicyEntry",
    "PolicyServerError",
    "PolicySession",
    "ReplyEvent",
    "RequestTooLarge",
    "RetryPolicy",
    "RobotLoop",
    "ServerNotReady",
    "SessionInfo",
    "SessionNotFound",
    "StepConflict",
    "StepEvent",
    "TransportError",
    "Unauthenticated",
    "connect",
]
