"""Checks of what a client sends against what the model expects (`PolicyMetadata`).

Every failure raises with a message that says what was wrong and what was expected: an
observation problem is `InvalidObservation` (422 / INVALID_ARGUMENT), a malformed request field
(step, instruction, seed, session id) is `BadRequest` (400 / INVALID_ARGUMENT).
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from taskanchor.policy import CameraSpec, PolicyMetadata
from taskanchor.serving.errors import BadRequest, InvalidObservation
from taskanchor_client.codec import array_from_json, preview

MAX_INSTRUCTION_CHARS = 1000
MAX_SESSION_ID_CHARS = 128
SEED_LIMIT = 2**64  # seeds are proto uint64
STATE_LIMIT = 1e6  # no robot's state is larger; values near float32's limit overflow the model


@dataclass(frozen=True, eq=False)
class CheckedObservation:
    """An observation that matches the metadata: what the policy may be given."""

    images: Mapping[str, np.ndarray]  # camera -> uint8 (H, W, 3), every camera of the metadata
    state: np.ndarray  # float32 (state_dim,), finite
    digest: str  # sha256 of the content, so a retried step can be told from a different one


def check_observation(observation: object, metadata: PolicyMetadata) -> CheckedObservation:
    """`{"images": {camera: image}, "state": state}` with arrays (msgpack, gRPC) or nested lists
    (JSON), checked against the metadata's cameras, image sizes and state dimension."""
    if not isinstance(observation, Mapping):
        raise InvalidObservation(
            f"observation is {_kind(observation)}; expected a map with images and state"
        )
    fields = set(observation)
    if fields != {"images", "state"}:
        missing, unknown = {"images", "state"} - fields, fields - {"images", "state"}
        raise InvalidObservation(
            f"observation has {_listing(missing, 'missing')}{_listing(unknown, 'unknown')}"
            "fields; expected exactly images and state"
        )
    images = _check_images(observation["images"], metadata.cameras)
    state = _check_state(observation["state"], metadata.state_dim)
    return CheckedObservation(images=images, state=state, digest=_digest(images, state))


def _check_images(images: object, cameras: tuple[CameraSpec, ...]) -> dict[str, np.ndarray]:
    expected = [c.name for c in cameras]
    if not isinstance(images, Mapping):
        raise InvalidObservation(
            f"observation images are {_kind(images)}; expected a map camera -> image with "
            f"cameras {expected}"
        )
    missing = [name for name in expected if name not in images]
    unknown = sorted(str(name) for name in images if name not in expected)
    if missing or unknown:
        raise InvalidObservation(
            f"observation images have {_listing(missing, 'missing')}"
            f"{_listing(unknown, 'unknown')}cameras; expected exactly {expected}"
        )
    return {camera.name: _check_image(images[camera.name], camera) for camera in cameras}


def _check_image(image: object, camera: CameraSpec) -> np.ndarray:
    shape = (camera.height, camera.width, 3)
    expected = f"expected uint8 {shape}"
    if isinstance(image, list):
        try:
            image = array_from_json(image, np.uint8, ndim=3)
        except ValueError as error:
            raise InvalidObservation(f"image {camera.name!r}: {error}; {expected}") from None
    if not isinstance(image, np.ndarray):
        raise InvalidObservation(f"image {camera.name!r} is {_kind(image)}; {expected}")
    if image.dtype != np.uint8:
        raise InvalidObservation(
            f"image {camera.name!r} has dtype {image.dtype.name}; {expected} (RGB values 0..255)"
        )
    if image.shape != shape:
        raise InvalidObservation(f"image {camera.name!r} has shape {image.shape}; {expected}")
    return image


def _check_state(state: object, state_dim: int) -> np.ndarray:
    expected = f"expected float32 ({state_dim},)"
    if isinstance(state, list):
        try:
            state = array_from_json(state, np.float32, ndim=1)
        except ValueError as error:
            raise InvalidObservation(f"state: {error}; {expected}") from None
    if not isinstance(state, np.ndarray):
        raise InvalidObservation(f"state is {_kind(state)}; {expected}")
    # Integer and float64 states are converted; bool, string and the like are a client bug.
    if state.dtype.kind not in "iuf":
        raise InvalidObservation(f"state has dtype {state.dtype.name}; {expected}")
    if state.shape != (state_dim,):
        raise InvalidObservation(f"state has shape {state.shape}; {expected}")
    with np.errstate(over="ignore"):  # a float64 beyond float32 becomes inf, refused below
        converted = state.astype(np.float32)
    if not np.isfinite(converted).all():
        bad = np.flatnonzero(~np.isfinite(converted)).tolist()
        raise InvalidObservation(
            f"state has NaN or infinite values (or values beyond float32) at {preview(bad)}; "
            f"{expected} with finite values"
        )
    if np.abs(converted).max(initial=0.0) > STATE_LIMIT:
        raise InvalidObservation(
            f"state values must lie within +-{STATE_LIMIT:g} (larger ones overflow the model); "
            f"got {float(np.abs(converted).max()):g}; {expected}"
        )
    return converted


def _digest(images: Mapping[str, np.ndarray], state: np.ndarray) -> str:
    digest = hashlib.sha256()
    for name in sorted(images):
        digest.update(name.encode() + b"\0" + repr(images[name].shape).encode())
        digest.update(np.ascontiguousarray(images[name]).data)
    digest.update(np.ascontiguousarray(state).data)
    return digest.hexdigest()


def check_step(step: object) -> int:
    whole = _whole_number(step)
    if whole is None or whole < 0:
        raise BadRequest(
            f"step must be a non-negative integer (0 for the first call), got {preview(step)}"
        )
    return whole


def check_instruction(instruction: object) -> str:
    if not isinstance(instruction, str) or not instruction.strip():
        raise BadRequest(f"instruction must be a non-empty string, got {preview(instruction)}")
    if not instruction.isascii() and _unencodable(instruction):
        raise BadRequest("instruction must be Unicode text: it holds an unpaired surrogate")
    if len(instruction) > MAX_INSTRUCTION_CHARS:
        raise BadRequest(
            f"instruction has {len(instruction)} characters; at most {MAX_INSTRUCTION_CHARS}"
        )
    return instruction


def check_seed(seed: object) -> int | None:
    """None (the server picks one) or an integer in [0, 2**64)."""
    if seed is None:
        return None
    whole = _whole_number(seed)
    if whole is None or not 0 <= whole < SEED_LIMIT:
        raise BadRequest(f"seed must be an integer in [0, 2**64) or absent, got {preview(seed)}")
    return whole


def check_session_id(session_id: object) -> str:
    if not isinstance(session_id, str) or not 0 < len(session_id) <= MAX_SESSION_ID_CHARS:
        # Its kind and length only: a refused request's log line carries no session id.
        got = f"{len(session_id)} characters" if isinstance(session_id, str) else _kind(session_id)
        raise BadRequest(
            f"session_id must be the non-empty string POST /v1/sessions returned "
            f"(at most {MAX_SESSION_ID_CHARS} characters), got {got}"
        )
    return session_id


def _unencodable(text: str) -> bool:
    """JSON can spell a lone surrogate; msgpack and protobuf replies could not carry it."""
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        return True
    return False


def _whole_number(value: object) -> int | None:
    """An int, or a float with no fraction (JSON has one number type: 3.0 is the integer 3)."""
    if isinstance(value, int) and not isinstance(value, bool):
        return value
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return None


def _kind(value: Any) -> str:
    return "null" if value is None else f"a {type(value).__name__}"


def _listing(names: Iterable[object], what: str) -> str:
    listed = sorted(str(name) for name in names)
    return f"{what} {preview(listed)} " if listed else ""
