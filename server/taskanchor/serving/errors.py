"""The errors a client can meet, each with its protocol code and its HTTP and gRPC status.

The service raises these; every transport maps them through the one table here
(docs/protocol.md, "Errors"), so a step conflict is a 409 over HTTP and FAILED_PRECONDITION over
gRPC with the same message.
"""

from __future__ import annotations

from typing import Any, ClassVar


class ServiceError(Exception):
    """An error the client caused or can act on; `message` says what was wrong and what to do."""

    code: ClassVar[str] = "internal"
    http_status: ClassVar[int] = 500
    grpc_status: ClassVar[str] = "INTERNAL"  # a `grpc.StatusCode` name; this module needs no grpc

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message

    def details(self) -> dict[str, Any]:
        """The fields of the error body beyond code and message."""
        return {}


class BadRequest(ServiceError):
    code, http_status, grpc_status = "bad_request", 400, "INVALID_ARGUMENT"


class Unauthenticated(ServiceError):
    code, http_status, grpc_status = "unauthenticated", 401, "UNAUTHENTICATED"


class SessionNotFound(ServiceError):
    """One answer for unknown, expired, evicted, closed and another key's sessions alike, so
    the reply tells nobody whether a session id exists; the message names no session."""

    code, http_status, grpc_status = "session_not_found", 404, "NOT_FOUND"

    def __init__(self) -> None:
        super().__init__(
            "no such session: it is unknown, expired, evicted or closed, and its memory is gone; "
            "create a new session (POST /v1/sessions) and start again from step 0"
        )


class StepConflict(ServiceError):
    code, http_status, grpc_status = "step_conflict", 409, "FAILED_PRECONDITION"

    def __init__(self, message: str, expected_step: int) -> None:
        super().__init__(message)
        self.expected_step = expected_step

    def details(self) -> dict[str, Any]:
        return {"expected_step": self.expected_step}


class TooLarge(ServiceError):
    code, http_status, grpc_status = "too_large", 413, "RESOURCE_EXHAUSTED"


class TooManySessions(ServiceError):
    """The session limit (the caller's quota or the server's) is reached and every session in
    it is active: nothing may be evicted for a new one."""

    code, http_status, grpc_status = "too_many_sessions", 429, "RESOURCE_EXHAUSTED"


class MemoryBudgetExceeded(ServiceError):
    """The session memory budget cannot hold what a new session or a step would add; nothing
    was computed or changed."""

    code, http_status, grpc_status = "memory_budget_exceeded", 507, "RESOURCE_EXHAUSTED"


class UnsupportedMediaType(ServiceError):
    code, http_status, grpc_status = "unsupported_media_type", 415, "INVALID_ARGUMENT"


class InvalidObservation(ServiceError):
    code, http_status, grpc_status = "invalid_observation", 422, "INVALID_ARGUMENT"


class NotReady(ServiceError):
    code, http_status, grpc_status = "not_ready", 503, "UNAVAILABLE"

    def __init__(self) -> None:
        super().__init__("the model is still loading; retry once GET /readyz answers 200")


class StoreUnavailable(ServiceError):
    code, http_status, grpc_status = "store_unavailable", 503, "UNAVAILABLE"

    def __init__(self, store: str, why: str) -> None:
        super().__init__(
            f"the session store {store} cannot be reached ({why}); nothing of this call was "
            "stored: retry the same call once GET /readyz answers 200"
        )
