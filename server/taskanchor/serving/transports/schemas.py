"""The request and reply schemas of the HTTP API, for /docs and /openapi.json.

The handlers do not parse bodies with these models: a body may be msgpack, which pydantic cannot
read, and `taskanchor.serving.validation` checks both encodings alike. These models, and the
observation schema built from the loaded policy's metadata, tell a reader (or schemathesis) what
the server accepts: a body valid by the document is accepted, an invalid one refused with a 4xx.
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi
from pydantic import BaseModel, Field
from pydantic.json_schema import models_json_schema

from taskanchor.policy import CameraSpec, PolicyMetadata
from taskanchor.serving.validation import MAX_INSTRUCTION_CHARS, SEED_LIMIT, STATE_LIMIT

SESSION_ID_PATTERN = "^[0-9a-f]{32}$"  # the ids PolicyService issues (secrets.token_hex(16))
PUBLIC_PATHS = ("/healthz", "/readyz", "/metrics")  # answered without an API key

ARRAYS = (
    "JSON: nested lists. msgpack: openpi's array map "
    '{"__ndarray__": true, "data": <raw C-order bytes>, "dtype": "|u1", "shape": [H, W, 3]}.'
)


class Health(BaseModel):
    status: str = Field(examples=["ok"])


class Camera(BaseModel):
    name: str = Field(examples=["main"])
    height: int
    width: int


class PolicyEntry(BaseModel):
    name: str
    variant: str
    trained: bool
    description: str
    instructions: list[str] = Field(description="the instructions routed to this policy")


class Metadata(BaseModel):
    model_name: str
    model_version: str
    variant: str = Field(
        description="reactive | taskanchor | coord-only | visual-only (mixed: a policy set's "
        "members differ)"
    )
    trained: bool = Field(description="false: randomly initialised weights")
    description: str
    action_dim: int
    state_dim: int
    prediction_horizon: int = Field(description="rows of `actions` in every reply")
    execution_horizon: int = Field(description="actions to execute before the next call")
    replanning_horizon: int
    cameras: list[Camera] = Field(description="the images every observation must carry")
    instructions: list[str] = Field(description="instructions the model was trained on")
    protocol_version: str
    policies: list[PolicyEntry] = Field(
        description="a policy set's members, each session routed to the one that lists its "
        "instruction; empty for a server of one policy"
    )


class CreateSessionRequest(BaseModel):
    instruction: str = Field(
        min_length=1,
        max_length=MAX_INSTRUCTION_CHARS,
        pattern=r"\S",
        examples=["put the block back where it was"],
        description="not only whitespace; the model must also be able to read it (its prompt "
        "has a token limit, and a policy may refuse some text): 400 when it cannot",
    )
    seed: int | None = Field(
        default=None,
        ge=0,
        lt=SEED_LIMIT,
        description="seeds the action head's sampling noise (random when absent)",
    )


class Session(BaseModel):
    session_id: str
    instruction: str
    next_step: int = Field(description="the step the next act call must carry")
    memory_frames: int
    last_coordinate: float | None = Field(description="the last predicted task-state coordinate")
    created_at: float = Field(description="unix seconds")
    last_used_at: float = Field(description="unix seconds")
    seed: int


class Observation(BaseModel):
    images: dict[str, list[list[list[int]]]] = Field(
        description="camera name -> uint8 (H, W, 3), every camera of /v1/metadata. " + ARRAYS
    )
    state: list[float] = Field(description="float32 (state_dim,), finite. " + ARRAYS)


class ActRequest(BaseModel):
    step: int = Field(
        ge=0, lt=2**64, description="0-based replanning step; a retry repeats its step"
    )
    observation: Observation


class ActBySessionRequest(ActRequest):
    session_id: str = Field(pattern=SESSION_ID_PATTERN)


class ActReply(BaseModel):
    session_id: str
    step: int
    actions: list[list[float]] = Field(
        description="float32 (prediction_horizon, action_dim). " + ARRAYS
    )
    coordinate: float | None = Field(
        description="task-state coordinate in (0, 1); null when reactive"
    )
    memory_frames: int
    timing_ms: dict[str, float] = Field(
        description="decode, queue, encode, adapter, action_head, infer, total"
    )
    replayed: bool = Field(description="true: a repeated step, answered from the stored reply")


class ErrorDetail(BaseModel):
    code: str = Field(examples=["step_conflict"])
    message: str
    expected_step: int | None = Field(default=None, description="only for step_conflict")


class ErrorReply(BaseModel):
    error: ErrorDetail


REQUEST_MODELS = (CreateSessionRequest, ActRequest, ActBySessionRequest)


def _exactly(count: int, items: dict[str, Any]) -> dict[str, Any]:
    return {"type": "array", "minItems": count, "maxItems": count, "items": items}


def image_schema(camera: CameraSpec) -> dict[str, Any]:
    pixel = {"type": "integer", "minimum": 0, "maximum": 255}
    rows = _exactly(camera.height, _exactly(camera.width, _exactly(3, pixel)))
    return {**rows, "description": f"uint8 ({camera.height}, {camera.width}, 3). " + ARRAYS}


def observation_schema(metadata: PolicyMetadata) -> dict[str, Any]:
    """The observation exactly as `validation.check_observation` accepts it for this model."""
    value = {"type": "number", "minimum": -STATE_LIMIT, "maximum": STATE_LIMIT}
    images = {
        "type": "object",
        "properties": {camera.name: image_schema(camera) for camera in metadata.cameras},
        "required": [camera.name for camera in metadata.cameras],
        "additionalProperties": False,
    }
    state = {**_exactly(metadata.state_dim, value), "description": "float32, finite. " + ARRAYS}
    return {
        "type": "object",
        "properties": {"images": images, "state": state},
        "required": ["images", "state"],
        "additionalProperties": False,
    }


class OpenApiDocument:
    """/openapi.json: FastAPI's document of the routes, plus the request schemas (bodies are
    read by hand, so FastAPI cannot see them), the observation as the loaded policy requires it,
    the session id format, and the API-key scheme when keys are on."""

    def __init__(self, app: FastAPI, keys_required: bool) -> None:
        self._app = app
        self._keys_required = keys_required
        self._with_metadata: dict[str, Any] | None = None

    def render(self, metadata: PolicyMetadata | None) -> dict[str, Any]:
        if metadata is None:  # the model is still loading: the generic observation, not kept
            return self._build(None)
        if self._with_metadata is None:
            self._with_metadata = self._build(metadata)
        return self._with_metadata

    def _build(self, metadata: PolicyMetadata | None) -> dict[str, Any]:
        app = self._app
        document = get_openapi(
            title=app.title, version=app.version, description=app.description, routes=app.routes
        )
        _, definitions = models_json_schema(
            # ErrorReply too: the error responses name it by $ref, in both encodings.
            [(model, "validation") for model in (*REQUEST_MODELS, ErrorReply)],
            ref_template="#/components/schemas/{model}",
        )
        components = document.setdefault("components", {})
        components.setdefault("schemas", {}).update(definitions["$defs"])
        if metadata is not None:
            components["schemas"]["Observation"] = observation_schema(metadata)
        for path, operations in document["paths"].items():
            for operation in operations.values():
                for parameter in operation.get("parameters", ()):
                    if parameter["name"] == "session_id":
                        parameter["schema"] = {"type": "string", "pattern": SESSION_ID_PATTERN}
                if self._keys_required and path in PUBLIC_PATHS:
                    operation["security"] = []
        if self._keys_required:
            components["securitySchemes"] = {"apiKey": {"type": "http", "scheme": "bearer"}}
            document["security"] = [{"apiKey": []}]
        return document
