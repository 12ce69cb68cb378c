"""The values that cross the wire: metadata, sessions, observations and act results.

Each has a constructor from the HTTP reply (a decoded JSON or msgpack dict whose keys are the
proto field names) and one from the proto message (duck-typed: this module does not import
protobuf). Malformed replies raise ValueError naming the missing or mistyped field.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np

from taskanchor_client.codec import array_from_json, array_from_tensor


def _get(body: Mapping[str, Any], key: str, kind: type | tuple[type, ...], where: str) -> Any:
    """body[key], checked to be of `kind` (bool is never accepted as a number)."""
    if not isinstance(body, Mapping):
        raise ValueError(f"{where} is not a mapping but {type(body).__name__}")
    if key not in body:
        raise ValueError(f"{where} lacks the field {key!r}")
    value = body[key]
    numeric = kind in (int, float) or (isinstance(kind, tuple) and int in kind)
    if (numeric and isinstance(value, bool)) or not isinstance(value, kind):
        raise ValueError(f"{where} field {key!r} has the wrong type: {value!r}")
    return value


def _optional_float(body: Mapping[str, Any], key: str, where: str) -> float | None:
    if body.get(key) is None:
        return None
    return float(_get(body, key, (int, float), where))


@dataclass(frozen=True)
class Camera:
    """One camera the model reads: its name in `Observation.images` and its image size."""

    name: str
    height: int
    width: int

    def __post_init__(self) -> None:
        if not self.name:
            raise ValueError("a camera needs a name")
        if self.height < 1 or self.width < 1:
            raise ValueError(f"camera {self.name!r} has size {self.height}x{self.width}")

    @classmethod
    def from_http(cls, body: Mapping[str, Any]) -> Camera:
        where = "camera"
        return cls(
            name=_get(body, "name", str, where),
            height=_get(body, "height", int, where),
            width=_get(body, "width", int, where),
        )

    @classmethod
    def from_proto(cls, message: Any) -> Camera:
        return cls(name=message.name, height=message.height, width=message.width)


@dataclass(frozen=True)
class PolicyEntry:
    """One policy of a server that routes each session by its instruction to one of several."""

    name: str
    variant: str
    trained: bool
    description: str
    instructions: tuple[str, ...]

    @classmethod
    def from_http(cls, body: Mapping[str, Any]) -> PolicyEntry:
        where = "metadata reply's policies"
        instructions = _get(body, "instructions", list, where)
        if not all(isinstance(text, str) for text in instructions):
            raise ValueError(f"{where} field 'instructions' must be a list of strings")
        return cls(
            name=_get(body, "name", str, where),
            variant=_get(body, "variant", str, where),
            trained=_get(body, "trained", bool, where),
            description=str(body.get("description") or ""),
            instructions=tuple(instructions),
        )

    @classmethod
    def from_proto(cls, message: Any) -> PolicyEntry:
        return cls(
            name=message.name,
            variant=message.variant,
            trained=message.trained,
            description=message.description,
            instructions=tuple(message.instructions),
        )


@dataclass(frozen=True)
class Metadata:
    """What the server's model is and what it expects (`GET /v1/metadata`, `GetMetadata`).

    variant: "reactive" | "taskanchor" | "coord-only" | "visual-only" ("mixed": a policy set's
    members differ).
    trained: False when the weights are randomly initialised.
    prediction_horizon / execution_horizon / replanning_horizon: the protocol the model was
    trained for (e.g. 30/30/30 or 20/10/10); `runtime.ExecutionProtocol.from_metadata` builds it.
    policies: a policy set's members, each session routed to the one that lists its
    instruction; empty for a server of one policy.
    """

    model_name: str
    model_version: str
    variant: str
    trained: bool
    description: str
    action_dim: int
    state_dim: int
    prediction_horizon: int
    execution_horizon: int
    replanning_horizon: int
    cameras: tuple[Camera, ...]
    instructions: tuple[str, ...]
    protocol_version: str
    policies: tuple[PolicyEntry, ...] = ()

    def __post_init__(self) -> None:
        for name in (
            "action_dim",
            "state_dim",
            "prediction_horizon",
            "execution_horizon",
            "replanning_horizon",
        ):
            if getattr(self, name) < 0:
                raise ValueError(f"metadata {name} is negative: {getattr(self, name)}")

    @classmethod
    def from_http(cls, body: Mapping[str, Any]) -> Metadata:
        where = "metadata reply"
        cameras = _get(body, "cameras", list, where)
        instructions = _get(body, "instructions", list, where)
        if not all(isinstance(text, str) for text in instructions):
            raise ValueError(f"{where} field 'instructions' must be a list of strings")
        return cls(
            model_name=_get(body, "model_name", str, where),
            model_version=_get(body, "model_version", str, where),
            variant=_get(body, "variant", str, where),
            trained=_get(body, "trained", bool, where),
            # description is informational; an older server may leave it out.
            description=str(body.get("description") or ""),
            action_dim=_get(body, "action_dim", int, where),
            state_dim=_get(body, "state_dim", int, where),
            prediction_horizon=_get(body, "prediction_horizon", int, where),
            execution_horizon=_get(body, "execution_horizon", int, where),
            replanning_horizon=_get(body, "replanning_horizon", int, where),
            cameras=tuple(Camera.from_http(camera) for camera in cameras),
            instructions=tuple(instructions),
            protocol_version=str(_get(body, "protocol_version", (str, int), where)),
            policies=tuple(PolicyEntry.from_http(p) for p in _policies(body, where)),
        )

    @classmethod
    def from_proto(cls, message: Any) -> Metadata:
        return cls(
            model_name=message.model_name,
            model_version=message.model_version,
            variant=message.variant,
            trained=message.trained,
            description=message.description,
            action_dim=message.action_dim,
            state_dim=message.state_dim,
            prediction_horizon=message.prediction_horizon,
            execution_horizon=message.execution_horizon,
            replanning_horizon=message.replanning_horizon,
            cameras=tuple(Camera.from_proto(camera) for camera in message.cameras),
            instructions=tuple(message.instructions),
            protocol_version=message.protocol_version,
            policies=tuple(PolicyEntry.from_proto(p) for p in message.policies),
        )


def _policies(body: Mapping[str, Any], where: str) -> list[Mapping[str, Any]]:
    """A policy set's members; an older server sends none."""
    policies = body.get("policies") or []
    if not isinstance(policies, list) or not all(isinstance(p, Mapping) for p in policies):
        raise ValueError(f"{where} field 'policies' must be a list of objects")
    return policies


@dataclass(frozen=True)
class SessionInfo:
    """A session as the server reports it (`GET /v1/sessions/{id}`, `GetSession`).

    next_step: the step number the next act call must carry.
    last_coordinate: the last predicted task-state coordinate p, None before the first step or
    for the reactive variant.
    created_at / last_used_at: unix seconds.
    seed: the seed of the action head's sampling noise (None if the server did not report it).
    """

    session_id: str
    instruction: str
    next_step: int
    memory_frames: int
    last_coordinate: float | None
    created_at: float
    last_used_at: float
    seed: int | None

    def __post_init__(self) -> None:
        if not self.session_id:
            raise ValueError("a session needs an id")
        if self.next_step < 0 or self.memory_frames < 0:
            raise ValueError(
                f"session {self.session_id}: next_step {self.next_step} and memory_frames "
                f"{self.memory_frames} must be non-negative"
            )

    @classmethod
    def from_http(cls, body: Mapping[str, Any]) -> SessionInfo:
        where = "session reply"
        seed = body.get("seed")
        return cls(
            session_id=_get(body, "session_id", str, where),
            instruction=_get(body, "instruction", str, where),
            next_step=_get(body, "next_step", int, where),
            memory_frames=_get(body, "memory_frames", int, where),
            last_coordinate=_optional_float(body, "last_coordinate", where),
            created_at=float(_get(body, "created_at", (int, float), where)),
            last_used_at=float(_get(body, "last_used_at", (int, float), where)),
            seed=None if seed is None else _get(body, "seed", int, where),
        )

    @classmethod
    def from_proto(cls, message: Any) -> SessionInfo:
        return cls(
            session_id=message.session_id,
            instruction=message.instruction,
            next_step=message.next_step,
            memory_frames=message.memory_frames,
            last_coordinate=(
                message.last_coordinate if message.HasField("last_coordinate") else None
            ),
            created_at=message.created_at,
            last_used_at=message.last_used_at,
            seed=message.seed,
        )


def _image_from_wire(image: object) -> object:
    """A camera image as received: nested lists (JSON) become uint8 arrays, strictly."""
    if isinstance(image, list):
        return array_from_json(image, np.uint8, ndim=3)
    return image


def _check_image(name: object, image: object) -> None:
    if not isinstance(name, str) or not name:
        raise ValueError(f"camera names must be non-empty strings, got {name!r}")
    if not isinstance(image, np.ndarray):
        raise ValueError(f"image {name!r} must be a uint8 array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        # A float image in [0, 1] cast to uint8 would be all zeros: refuse instead of guessing.
        raise ValueError(f"image {name!r} must be uint8 (H, W, 3), got dtype {image.dtype}")
    if image.ndim != 3 or image.shape[2] != 3 or 0 in image.shape:
        raise ValueError(f"image {name!r} must have shape (H, W, 3), got {image.shape}")


def _state(state: object) -> np.ndarray:
    """The state vector as float32 (S,); ints and float64 are converted, bools refused."""
    if isinstance(state, list):
        return array_from_json(state, np.float32, ndim=1)
    if not isinstance(state, np.ndarray) or state.dtype.kind not in "iuf":
        raise ValueError(f"state must be a numeric (S,) array, got {state!r:.80}")
    return state.astype(np.float32, copy=False)


@dataclass(frozen=True, eq=False)
class Observation:
    """What the policy sees at one replanning point.

    images: camera name -> uint8 (H, W, 3), the cameras and sizes `Metadata.cameras` lists.
    state: float32 (state_dim,), the proprioception.
    The images mapping is read-only; the arrays are not copied.
    """

    images: Mapping[str, np.ndarray]
    state: np.ndarray

    def __post_init__(self) -> None:
        for name, image in self.images.items():
            _check_image(name, image)
        if not isinstance(self.state, np.ndarray) or self.state.dtype != np.float32:
            raise ValueError("state must be a float32 array; Observation.from_mapping converts")
        if self.state.ndim != 1:
            raise ValueError(f"state must have shape (state_dim,), got {self.state.shape}")
        object.__setattr__(self, "images", MappingProxyType(dict(self.images)))

    @classmethod
    def from_mapping(cls, observation: Mapping[str, Any]) -> Observation:
        """From `{"images": {name: image}, "state": state}`: arrays or JSON nested lists.

        State values are converted to float32; images must already be uint8.
        """
        if isinstance(observation, Observation):
            return observation
        if not isinstance(observation, Mapping):
            raise ValueError(f"an observation is a mapping, got {type(observation).__name__}")
        missing = {"images", "state"} - set(observation)
        if missing:
            raise ValueError(f"observation lacks {sorted(missing)}; it needs images and state")
        images = observation["images"]
        if not isinstance(images, Mapping):
            raise ValueError("observation images must be a mapping camera name -> image")
        return cls(
            images={name: _image_from_wire(image) for name, image in images.items()},
            state=_state(observation["state"]),
        )

    @classmethod
    def from_proto(cls, message: Any) -> Observation:
        """From a `taskanchor.v1.Observation` message (same checks as the HTTP path)."""
        return cls(
            images={name: array_from_tensor(tensor) for name, tensor in message.images.items()},
            state=_state(array_from_tensor(message.state)),
        )

    def to_wire(self) -> dict[str, Any]:
        """The `observation` of an act request, before encoding (msgpack or JSON)."""
        return {"images": dict(self.images), "state": self.state}


@dataclass(frozen=True, eq=False)
class ActResult:
    """The reply to one act call.

    actions: float32 (prediction_horizon, action_dim), read-only; the client executes a prefix.
    coordinate: the predicted task-state coordinate p in (0, 1); None for the reactive variant.
    step: the step this reply answers; memory_frames: frames in the session's memory after it.
    timing_ms: server-side stage times (decode, queue, encode, adapter, action_head, infer,
    total; see docs/protocol.md).
    replayed: True when the server answered a repeated step from its stored reply.
    latency_ms: measured by the client around the whole `act` call: encoding, network, server,
    and any retries and backoff.
    attempts: how many requests the call took (1 = no retry).
    """

    session_id: str
    step: int
    actions: np.ndarray
    coordinate: float | None
    memory_frames: int
    timing_ms: dict[str, float] = field(default_factory=dict)
    replayed: bool = False
    latency_ms: float = 0.0
    attempts: int = 1

    def __post_init__(self) -> None:
        actions = self.actions
        if not isinstance(actions, np.ndarray) or actions.dtype.kind != "f" or actions.ndim != 2:
            raise ValueError(f"actions must be a float (H, A) array, got {actions!r:.80}")
        object.__setattr__(self, "actions", actions.astype(np.float32, copy=False))
        object.__setattr__(self, "timing_ms", {k: float(v) for k, v in self.timing_ms.items()})

    @classmethod
    def from_http(cls, body: Mapping[str, Any]) -> ActResult:
        """From the decoded reply of `POST /v1/sessions/{id}/act` (msgpack arrays or JSON lists)."""
        where = "act reply"
        actions = _get(body, "actions", (np.ndarray, list), where)
        if isinstance(actions, list):
            actions = array_from_json(actions, np.float32, ndim=2)
        timing = _get(body, "timing_ms", Mapping, where)
        if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in timing.values()):
            raise ValueError(f"{where} field 'timing_ms' must map stage names to numbers")
        return cls(
            session_id=_get(body, "session_id", str, where),
            step=_get(body, "step", int, where),
            actions=actions,
            coordinate=_optional_float(body, "coordinate", where),
            memory_frames=_get(body, "memory_frames", int, where),
            timing_ms=dict(timing),
            replayed=_get(body, "replayed", bool, where),
        )

    @classmethod
    def from_proto(cls, message: Any) -> ActResult:
        """From a `taskanchor.v1.ActReply` message."""
        return cls(
            session_id=message.session_id,
            step=message.step,
            actions=array_from_tensor(message.actions),
            coordinate=message.coordinate if message.HasField("coordinate") else None,
            memory_frames=message.memory_frames,
            timing_ms=dict(message.timing_ms),
            replayed=message.replayed,
        )
