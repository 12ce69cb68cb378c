"""The request and reply schemas of the HTTP API, for /docs and /openapi.json.

The handlers do not parse bodies with these models: a body may be msgpack, which pydantic cannot
read, and `taskanchor.serving.validation` checks both encodings alike. These models only tell a
reader of the OpenAPI document what to send and what comes back.
"""

from __future__ import annotations

from pydantic import BaseModel, Field

from taskanchor.serving.validation import MAX_INSTRUCTION_CHARS, SEED_LIMIT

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


class Metadata(BaseModel):
    model_name: str
    model_version: str
    variant: str = Field(description="reactive | taskanchor | coord-only | visual-only")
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


class CreateSessionRequest(BaseModel):
    instruction: str = Field(
        max_length=MAX_INSTRUCTION_CHARS, examples=["put the block back where it was"]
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
    step: int = Field(ge=0, description="0-based replanning step; a retry repeats its step")
    observation: Observation


class ActBySessionRequest(ActRequest):
    session_id: str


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
