"""The openpi-compatible WebSocket at `/openpi`: an unmodified openpi-client
`WebsocketClientPolicy` drives a session (docs/protocol.md, "WebSocket").

One connection is one session at a time: the first observation creates it with its `prompt`,
the server numbers the steps, `{"endpoint": "reset"}` ends the episode and the next observation
starts a new one. Errors go out as a text frame (what openpi clients treat as an error) and the
connection closes with 1011 (1008 for authentication).
"""

from __future__ import annotations

import contextlib
import functools
import logging
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from starlette.websockets import WebSocket, WebSocketDisconnect

from taskanchor.policy import PolicyMetadata
from taskanchor.serving.auth import ApiKeys, Caller
from taskanchor.serving.errors import (
    BadRequest,
    InvalidObservation,
    ServiceError,
    SessionNotFound,
    Unauthenticated,
)
from taskanchor.serving.service import PolicyService, RequestTiming
from taskanchor.serving.sessions import StepReply
from taskanchor.serving.transports.wire import Encoding, decode_map, metadata_to_wire
from taskanchor_client import codec
from taskanchor_client.codec import preview

log = logging.getLogger(__name__)

PATH = "/openpi"
STATE_KEY, PROMPT_KEY, SEED_KEY = "observation/state", "prompt", "seed"
CLOSE_ERROR, CLOSE_POLICY = 1011, 1008


def image_key(metadata: PolicyMetadata, camera: str) -> str:
    """openpi's key of a camera: `observation/image` for the first (main) camera,
    `observation/<name>_image` for the others (`observation/wrist_image`)."""
    if camera == metadata.cameras[0].name:
        return "observation/image"
    return f"observation/{camera}_image"


@functools.lru_cache(maxsize=4)  # one policy per server: built once, not per frame
def _openpi_layout(metadata: PolicyMetadata) -> tuple[dict[str, str], list[str], frozenset[str]]:
    """openpi's key of each camera -> the camera; the keys a frame needs; those it may hold."""
    keys = {image_key(metadata, camera.name): camera.name for camera in metadata.cameras}
    expected = sorted([*keys, STATE_KEY])
    return keys, expected, frozenset([*expected, PROMPT_KEY, SEED_KEY])


def observation_from_openpi(frame: Mapping[str, Any], metadata: PolicyMetadata) -> dict[str, Any]:
    """The service's `{"images", "state"}` from an openpi observation dict."""
    keys, expected, allowed = _openpi_layout(metadata)
    unknown = sorted(set(frame) - allowed)
    missing = [key for key in expected if key not in frame]
    if unknown or missing:
        raise InvalidObservation(
            f"openpi observation has missing keys {missing} and unknown keys {unknown}; "
            f"expected {expected} and {PROMPT_KEY!r} (a {SEED_KEY!r} is optional)"
        )
    return {
        "images": {camera: frame[key] for key, camera in keys.items()},
        "state": frame[STATE_KEY],
    }


def reply_to_openpi(reply: StepReply) -> dict[str, Any]:
    timing = dict(reply.timing_ms)
    return {
        "actions": reply.actions,
        "coordinate": reply.coordinate,
        "step": reply.step,
        "memory_frames": reply.memory_frames,
        "session_id": reply.session_id,
        "server_timing": {
            "infer_ms": timing.get("infer", 0.0),
            "total_ms": timing.get("total", 0.0),
        },
        "timing_ms": timing,
        "replayed": reply.replayed,
    }


@dataclass
class _Episode:
    """The connection's current session; None until the first observation (or after a reset)."""

    session_id: str | None = None
    instruction: str | None = None
    next_step: int = 0
    prompt: object = None  # from a reset message, for the next session
    seed: object = None


class OpenpiWebSocket:
    def __init__(self, service: PolicyService, api_keys: ApiKeys) -> None:
        self.service = service
        self.api_keys = api_keys

    async def __call__(self, websocket: WebSocket) -> None:
        await websocket.accept()
        try:
            caller = self.api_keys.authenticate(websocket.headers.get("authorization"))
        except Unauthenticated as error:
            await _send_error(websocket, error, CLOSE_POLICY)
            return
        episode = _Episode()
        try:
            await websocket.send_bytes(codec.packb(metadata_to_wire(self.service.metadata)))
            while True:
                message = await websocket.receive()
                if message["type"] == "websocket.disconnect":
                    break
                await self._answer(websocket, message, episode, caller)
        except WebSocketDisconnect:
            pass
        except ServiceError as error:
            log.info("openpi WebSocket closed: %s %s", error.code, error.message)
            self.service.metrics.observe_request("websocket", PATH, error.code, 0.0)
            await _send_error(websocket, error, CLOSE_ERROR)
        except Exception:
            log.exception("openpi WebSocket connection failed")
            await _send_error(
                websocket, ServiceError("internal server error; see the server log"), CLOSE_ERROR
            )
        finally:
            await self._end_episode(episode, caller)

    async def _answer(
        self, websocket: WebSocket, message: Mapping[str, Any], episode: _Episode, caller: Caller
    ) -> None:
        received = time.perf_counter()
        if message.get("bytes") is None:
            raise BadRequest("send binary msgpack frames, as openpi's WebsocketClientPolicy does")
        frame = decode_map(message["bytes"], Encoding.MSGPACK)
        decode_ms = (time.perf_counter() - received) * 1000.0
        if frame.get("endpoint") == "reset":
            await self._end_episode(episode, caller)
            episode.prompt, episode.seed = frame.get(PROMPT_KEY), frame.get(SEED_KEY)
            await websocket.send_bytes(codec.packb({"reset": True}))
            self._observe(received)
            return
        observation = observation_from_openpi(frame, self.service.metadata)
        session_id = await self._session(episode, frame, caller)
        reply = await self.service.act(
            session_id, episode.next_step, observation, caller, RequestTiming(received, decode_ms)
        )
        episode.next_step += 1
        await websocket.send_bytes(codec.packb(reply_to_openpi(reply)))
        self._observe(received)

    async def _session(self, episode: _Episode, frame: Mapping[str, Any], caller: Caller) -> str:
        prompt = frame.get(PROMPT_KEY, episode.prompt)
        if episode.session_id is None:
            if prompt is None:
                raise BadRequest(
                    f"the first observation of an episode needs a {PROMPT_KEY!r}: the instruction"
                )
            seed = frame.get(SEED_KEY, episode.seed)
            session = await self.service.create_session(prompt, seed, caller)
            episode.session_id, episode.instruction = session.session_id, session.instruction
            episode.next_step = 0
        elif prompt is not None and prompt != episode.instruction:
            raise BadRequest(
                f"the prompt changed mid-episode from {preview(episode.instruction)} to "
                f"{preview(prompt)}; "
                'send {"endpoint": "reset"} to start a new episode with a new prompt'
            )
        return episode.session_id

    async def _end_episode(self, episode: _Episode, caller: Caller) -> None:
        if episode.session_id is not None:
            with contextlib.suppress(SessionNotFound):  # evicted already: nothing to free
                await self.service.close_session(episode.session_id, caller)
        episode.session_id, episode.instruction, episode.next_step = None, None, 0

    def _observe(self, received: float) -> None:
        seconds = time.perf_counter() - received
        self.service.metrics.observe_request("websocket", PATH, "ok", seconds)


async def _send_error(websocket: WebSocket, error: ServiceError, close_code: int) -> None:
    try:
        await websocket.send_text(f"{error.code}: {error.message}")
        await websocket.close(close_code, reason=error.code)
    except (WebSocketDisconnect, RuntimeError):
        pass  # the client has gone already
