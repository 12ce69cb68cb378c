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


class Forbidden(ServiceError):
    code, http_status, grpc_status = "forbidden", 403, "PERMISSION_DENIED"


class SessionNotFound(ServiceError):
    code, http_status, grpc_status = "session_not_found", 404, "NOT_FOUND"

    def __init__(self, session_id: str, why: str = "is unknown or expired") -> None:
        super().__init__(
            f"session {session_id!r} {why}; its memory is gone: create a new session "
            "(POST /v1/sessions) and start again from step 0"
        )
        self.session_id = session_id


class StepConflict(ServiceError):
    code, http_status, grpc_status = "step_conflict", 409, "FAILED_PRECONDITION"

    def __init__(self, message: str, expected_step: int) -> None:
        super().__init__(message)
        self.expected_step = expected_step

    def details(self) -> dict[str, Any]:
        return {"expected_step": self.expected_step}


class TooLarge(ServiceError):
    code, http_status, grpc_status = "too_large", 413, "RESOURCE_EXHAUSTED"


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
