"""What crosses the wire in the HTTP and WebSocket frontends: body encodings (msgpack with
openpi's array layout, or JSON with nested lists, both from `taskanchor_client.codec`) and the
map forms of metadata, sessions, replies and errors (docs/protocol.md)."""

from __future__ import annotations

from enum import Enum
from typing import Any

from taskanchor.policy import PolicyMetadata
from taskanchor.serving.errors import BadRequest, ServiceError, UnsupportedMediaType
from taskanchor.serving.sessions import Session, StepReply
from taskanchor_client import codec


class Encoding(Enum):
    MSGPACK = "application/msgpack"
    JSON = "application/json"

    @property
    def media_type(self) -> str:
        return self.value


_MEDIA_TYPES = {
    "application/msgpack": Encoding.MSGPACK,
    "application/x-msgpack": Encoding.MSGPACK,
    "application/vnd.msgpack": Encoding.MSGPACK,
    "application/json": Encoding.JSON,
}


def _media_type(header: str | None) -> str:
    return (header or "").split(";", 1)[0].strip().lower()


def request_encoding(content_type: str | None) -> Encoding:
    """The encoding a request body declares; anything else is refused (415)."""
    encoding = _MEDIA_TYPES.get(_media_type(content_type))
    if encoding is None:
        raise UnsupportedMediaType(
            f"unsupported Content-Type {content_type!r}: send application/msgpack or "
            "application/json"
        )
    return encoding


def reply_encoding(content_type: str | None, accept: str | None) -> Encoding:
    """The reply's encoding: the request body's, else the first known type in Accept, else JSON."""
    encoding = _MEDIA_TYPES.get(_media_type(content_type))
    if encoding is not None:
        return encoding
    for item in (accept or "").split(","):
        encoding = _MEDIA_TYPES.get(_media_type(item))
        if encoding is not None:
            return encoding
    return Encoding.JSON


def decode_map(body: bytes, encoding: Encoding) -> dict[str, Any]:
    """A request body as a map; malformed bodies are `BadRequest`."""
    try:
        value = codec.unpackb(body) if encoding is Encoding.MSGPACK else codec.json_loads(body)
    except ValueError as error:
        name = "msgpack" if encoding is Encoding.MSGPACK else "JSON"
        raise BadRequest(f"malformed {name} body: {error}") from None
    if not isinstance(value, dict):
        raise BadRequest(f"the body must be a map (an object), got a {type(value).__name__}")
    return value


def encode(value: Any, encoding: Encoding) -> bytes:
    return codec.packb(value) if encoding is Encoding.MSGPACK else codec.json_dumps(value)


def metadata_to_wire(metadata: PolicyMetadata) -> dict[str, Any]:
    return metadata.to_dict()


def session_to_wire(session: Session) -> dict[str, Any]:
    return {
        "session_id": session.session_id,
        "instruction": session.instruction,
        "next_step": session.next_step,
        "memory_frames": session.memory_frames,
        "last_coordinate": session.last_coordinate,
        "created_at": session.created_at,
        "last_used_at": session.last_used_at,
        "seed": session.seed,
    }


def reply_to_wire(reply: StepReply) -> dict[str, Any]:
    return {
        "session_id": reply.session_id,
        "step": reply.step,
        "actions": reply.actions,
        "coordinate": reply.coordinate,
        "memory_frames": reply.memory_frames,
        "timing_ms": dict(reply.timing_ms),
        "replayed": reply.replayed,
    }


def error_to_wire(error: ServiceError) -> dict[str, Any]:
    return {"error": {"code": error.code, "message": error.message, **error.details()}}
