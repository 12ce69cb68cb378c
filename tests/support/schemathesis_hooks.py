"""Schemathesis hooks (SCHEMATHESIS_HOOKS=support.schemathesis_hooks): msgpack request bodies and
replies, so every operation is also tested in the server's other encoding. Each msgpack body
sent adds a line to the file named by MSGPACK_BODIES_LOG, so a test can tell they were sent."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import schemathesis

from taskanchor_client import codec

MSGPACK_INTS = range(-(2**63), 2**64)  # what msgpack can carry as an integer
BODIES_LOG = "MSGPACK_BODIES_LOG"


def _packable(value: Any) -> Any:
    """`value` with integers msgpack cannot carry as floats, as a msgpack client must send them."""
    if isinstance(value, dict):
        return {key: _packable(item) for key, item in value.items()}
    if isinstance(value, list):
        return [_packable(item) for item in value]
    if isinstance(value, int) and not isinstance(value, bool) and value not in MSGPACK_INTS:
        return float(value) if abs(value) < 2**1023 else float("inf") * (1 if value > 0 else -1)
    return value


@schemathesis.serializer("application/msgpack")
def msgpack_body(ctx: schemathesis.SerializationContext, value: Any) -> bytes:
    with Path(os.environ[BODIES_LOG]).open("a") as log:
        log.write("msgpack\n")
    return codec.packb(_packable(value))


@schemathesis.deserializer("application/msgpack")
def msgpack_reply(ctx: schemathesis.DeserializationContext, response: schemathesis.Response) -> Any:
    """The reply as the document describes it: arrays as nested lists."""
    return codec.to_jsonable(codec.unpackb(response.content))
