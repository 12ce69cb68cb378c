"""The errors a policy-server call can raise, and their mapping from HTTP and gRPC failures.

Every error carries the server's own message. `code` is the protocol's error code
(`session_not_found`, `step_conflict`, ...) whichever transport reported it, `status` the HTTP
status (for gRPC, the HTTP status of the same error in docs/protocol.md) and `grpc_code` the gRPC
status name when gRPC reported it.

| class | HTTP | gRPC | retried by the client |
|---|---|---|---|
| `BadRequest` | 400, 415 | UNIMPLEMENTED | no |
| `Unauthenticated` | 401 | UNAUTHENTICATED | no |
| `Forbidden` | 403 | PERMISSION_DENIED | no |
| `SessionNotFound` | 404 | NOT_FOUND | no |
| `StepConflict` | 409 | FAILED_PRECONDITION | no |
| `RequestTooLarge` | 413 | RESOURCE_EXHAUSTED | no |
| `InvalidObservation` | 422 | INVALID_ARGUMENT | no |
| `ServerNotReady` | 503 | UNAVAILABLE (sent by the server) | yes |
| `TransportError` | timeout, lost connection | DEADLINE_EXCEEDED, UNAVAILABLE (no link) | yes |
| `BadReply` | a reply this client cannot read | the same | no |
| `PolicyServerError` | any other status | any other code | no |

This module does not import grpc: `error_from_grpc` takes the status code's name.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping
from typing import Any, ClassVar, TypeVar

T = TypeVar("T")


class PolicyServerError(Exception):
    """A call to the policy server failed; the base of every error this package raises for one.

    code: the protocol's error code, e.g. "step_conflict" ("error" when the server sent none).
    status: the HTTP status (gRPC: the equivalent HTTP status), None for transport failures.
    message: the server's message, verbatim.
    grpc_code: the gRPC status name ("NOT_FOUND", ...) when gRPC reported the error.
    """

    retryable: ClassVar[bool] = False
    default_code: ClassVar[str] = "error"

    def __init__(
        self,
        message: str,
        *,
        code: str | None = None,
        status: int | None = None,
        grpc_code: str | None = None,
    ) -> None:
        super().__init__(message)
        self.message = message
        self.code = code or self.default_code
        self.status = status
        self.grpc_code = grpc_code

    def __str__(self) -> str:
        where = self.grpc_code if self.grpc_code else self.status
        return f"{self.message} ({self.code}, {where})" if where is not None else self.message


class BadRequest(PolicyServerError):
    """The server could not read the request (400) or its content type (415)."""

    default_code = "bad_request"


class Unauthenticated(PolicyServerError):
    """No API key, or one the server does not know: pass `api_key=` to the client."""

    default_code = "unauthenticated"


class Forbidden(PolicyServerError):
    """The key is valid but may not use this session (a session answers only to its creator)."""

    default_code = "forbidden"


class SessionNotFound(PolicyServerError):
    """The session is unknown or expired: create a new session (its memory is gone)."""

    default_code = "session_not_found"


class StepConflict(PolicyServerError):
    """The step number is not the one the server expects, or a retry changed the observation.

    expected_step: the step the server expects next, when it said so (None otherwise).
    """

    default_code = "step_conflict"

    def __init__(self, message: str, *, expected_step: int | None = None, **kwargs: Any) -> None:
        super().__init__(message, **kwargs)
        self.expected_step = expected_step


class RequestTooLarge(PolicyServerError):
    """The request exceeds the server's size limit: send smaller or fewer images."""

    default_code = "too_large"


class InvalidObservation(PolicyServerError):
    """The observation does not match the model (cameras, image sizes, dtypes, state length)."""

    default_code = "invalid_observation"


class ServerNotReady(PolicyServerError):
    """The server runs but its model is not loaded and warmed up yet; retried by the client."""

    retryable = True
    default_code = "not_ready"


class TransportError(PolicyServerError):
    """The server could not be reached or did not answer in time, after all retries.

    connected: False when no connection was ever made, so the request cannot have reached the
    server (safe to repeat even a call that is not idempotent).
    attempts: how many attempts were made before giving up.
    """

    retryable = True
    default_code = "transport"

    def __init__(
        self, message: str, *, connected: bool = True, attempts: int = 1, **kwargs: Any
    ) -> None:
        super().__init__(message, **kwargs)
        self.connected = connected
        self.attempts = attempts


class BadReply(PolicyServerError):
    """The server's reply is malformed (missing fields, bad arrays, wrong step): a version
    mismatch between client and server, or a bug; compare `metadata().protocol_version`."""

    default_code = "bad_reply"


def parse_reply(parse: Callable[[Any], T], reply: Any, what: str) -> T:
    """`parse(reply)`; a reply that is not a mapping or fails to parse raises `BadReply`."""
    try:
        return parse(reply)
    except (ValueError, TypeError, AttributeError, KeyError) as error:
        raise BadReply(f"unreadable {what} reply: {error}") from error


_BY_HTTP_STATUS: dict[int, type[PolicyServerError]] = {
    400: BadRequest,
    401: Unauthenticated,
    403: Forbidden,
    404: SessionNotFound,
    409: StepConflict,
    413: RequestTooLarge,
    415: BadRequest,
    422: InvalidObservation,
    503: ServerNotReady,
}

# gRPC code name -> (class, equivalent HTTP status).
_BY_GRPC_CODE: dict[str, tuple[type[PolicyServerError], int | None]] = {
    "INVALID_ARGUMENT": (InvalidObservation, 422),
    "UNAUTHENTICATED": (Unauthenticated, 401),
    "PERMISSION_DENIED": (Forbidden, 403),
    "NOT_FOUND": (SessionNotFound, 404),
    "FAILED_PRECONDITION": (StepConflict, 409),
    "RESOURCE_EXHAUSTED": (RequestTooLarge, 413),
    "UNIMPLEMENTED": (BadRequest, 400),
    "UNAVAILABLE": (ServerNotReady, 503),
}

# gRPC reports a dead or unreachable server as UNAVAILABLE too; these phrases of the gRPC core
# (not of our server) tell the two apart. The first group means no connection was ever made.
_GRPC_NOT_CONNECTED = (
    "failed to connect",
    "connection refused",
    "dns resolution failed",
    "name resolution",
)
_GRPC_CONNECTION_LOST = (
    "socket closed",
    "connection reset",
    "broken pipe",
    "goaway",
    "end of tcp stream",
    "keepalive",
)

_EXPECTED_STEP = re.compile(r"expect\w*[\s_]+(?:next[\s_]+)?step\W{0,3}(\d+)", re.IGNORECASE)


def expected_step_from(message: str, body: Mapping[str, Any] | None = None) -> int | None:
    """The expected step of a step conflict: `body["expected_step"]` (top level or inside
    `body["error"]`), else a number after "expected step" in the message, else None."""
    if body is not None:
        error = body.get("error")
        for holder in (error if isinstance(error, Mapping) else {}, body):
            value = holder.get("expected_step")
            if isinstance(value, int) and not isinstance(value, bool):
                return value
    match = _EXPECTED_STEP.search(message)
    return int(match.group(1)) if match else None


def error_from_http(status: int, body: object) -> PolicyServerError:
    """The typed error of an HTTP error reply: `status` and the decoded body.

    The body is the protocol's `{"error": {"code", "message", "expected_step"?}}`; anything else
    (a proxy's HTML page, plain text) is kept as the message.
    """
    code: str | None = None
    message = f"HTTP {status}"
    error = body.get("error") if isinstance(body, Mapping) else None
    if isinstance(error, Mapping):
        code = error.get("code") if isinstance(error.get("code"), str) else None
        message = str(error.get("message", message))
    elif isinstance(body, str | bytes) and body:
        text = body.decode(errors="replace") if isinstance(body, bytes) else body
        message = f"HTTP {status}: {text[:500]}"
    cls = _BY_HTTP_STATUS.get(status, PolicyServerError)
    if cls is StepConflict:
        mapping = body if isinstance(body, Mapping) else None
        return StepConflict(
            message, code=code, status=status, expected_step=expected_step_from(message, mapping)
        )
    return cls(message, code=code, status=status)


def error_from_grpc(code: object, details: str | None) -> PolicyServerError:
    """The typed error of a failed gRPC call: its status code (a `grpc.StatusCode` or its name)
    and details (the server's message)."""
    name = str(getattr(code, "name", code))
    message = details or name
    if name == "DEADLINE_EXCEEDED":
        return TransportError(f"no reply before the deadline: {message}", grpc_code=name)
    if name == "CANCELLED":
        return TransportError(f"call cancelled: {message}", grpc_code=name)
    lowered = message.lower()
    if name == "UNAVAILABLE" and any(p in lowered for p in _GRPC_NOT_CONNECTED):
        return TransportError(message, connected=False, grpc_code=name)
    if name == "UNAVAILABLE" and any(p in lowered for p in _GRPC_CONNECTION_LOST):
        return TransportError(message, grpc_code=name)
    cls, status = _BY_GRPC_CODE.get(name, (PolicyServerError, None))
    if cls is StepConflict:
        return StepConflict(
            message, status=status, grpc_code=name, expected_step=expected_step_from(message)
        )
    return cls(message, status=status, grpc_code=name)
