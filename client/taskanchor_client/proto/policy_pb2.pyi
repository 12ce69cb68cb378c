from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Tensor(_message.Message):
    __slots__ = ("dtype", "shape", "data")
    DTYPE_FIELD_NUMBER: _ClassVar[int]
    SHAPE_FIELD_NUMBER: _ClassVar[int]
    DATA_FIELD_NUMBER: _ClassVar[int]
    dtype: str
    shape: _containers.RepeatedScalarFieldContainer[int]
    data: bytes
    def __init__(self, dtype: _Optional[str] = ..., shape: _Optional[_Iterable[int]] = ..., data: _Optional[bytes] = ...) -> None: ...

class Observation(_message.Message):
    __slots__ = ("images", "state")
    class ImagesEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: Tensor
        def __init__(self, key: _Optional[str] = ..., value: _Optional[_Union[Tensor, _Mapping]] = ...) -> None: ...
    IMAGES_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    images: _containers.MessageMap[str, Tensor]
    state: Tensor
    def __init__(self, images: _Optional[_Mapping[str, Tensor]] = ..., state: _Optional[_Union[Tensor, _Mapping]] = ...) -> None: ...

class Camera(_message.Message):
    __slots__ = ("name", "height", "width")
    NAME_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    name: str
    height: int
    width: int
    def __init__(self, name: _Optional[str] = ..., height: _Optional[int] = ..., width: _Optional[int] = ...) -> None: ...

class GetMetadataRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class Metadata(_message.Message):
    __slots__ = ("model_name", "model_version", "variant", "trained", "description", "action_dim", "state_dim", "prediction_horizon", "execution_horizon", "replanning_horizon", "cameras", "instructions", "protocol_version", "policies")
    MODEL_NAME_FIELD_NUMBER: _ClassVar[int]
    MODEL_VERSION_FIELD_NUMBER: _ClassVar[int]
    VARIANT_FIELD_NUMBER: _ClassVar[int]
    TRAINED_FIELD_NUMBER: _ClassVar[int]
    DESCRIPTION_FIELD_NUMBER: _ClassVar[int]
    ACTION_DIM_FIELD_NUMBER: _ClassVar[int]
    STATE_DIM_FIELD_NUMBER: _ClassVar[int]
    PREDICTION_HORIZON_FIELD_NUMBER: _ClassVar[int]
    EXECUTION_HORIZON_FIELD_NUMBER: _ClassVar[int]
    REPLANNING_HORIZON_FIELD_NUMBER: _ClassVar[int]
    CAMERAS_FIELD_NUMBER: _ClassVar[int]
    INSTRUCTIONS_FIELD_NUMBER: _ClassVar[int]
    PROTOCOL_VERSION_FIELD_NUMBER: _ClassVar[int]
    POLICIES_FIELD_NUMBER: _ClassVar[int]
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
    cameras: _containers.RepeatedCompositeFieldContainer[Camera]
    instructions: _containers.RepeatedScalarFieldContainer[str]
    protocol_version: str
    policies: _containers.RepeatedCompositeFieldContainer[PolicyEntry]
    def __init__(self, model_name: _Optional[str] = ..., model_version: _Optional[str] = ..., variant: _Optional[str] = ..., trained: _Optional[bool] = ..., description: _Optional[str] = ..., action_dim: _Optional[int] = ..., state_dim: _Optional[int] = ..., prediction_horizon: _Optional[int] = ..., execution_horizon: _Optional[int] = ..., replanning_horizon: _Optional[int] = ..., cameras: _Optional[_Iterable[_Union[Camera, _Mapping]]] = ..., instructions: _Optional[_Iterable[str]] = ..., protocol_version: _Optional[str] = ..., policies: _Optional[_Iterable[_Union[PolicyEntry, _Mapping]]] = ...) -> None: ...

class PolicyEntry(_message.Message):
    __slots__ = ("name", "variant", "trained", "description", "instructions")
    NAME_FIELD_NUMBER: _ClassVar[int]
    VARIANT_FIELD_NUMBER: _ClassVar[int]
    TRAINED_FIELD_NUMBER: _ClassVar[int]
    DESCRIPTION_FIELD_NUMBER: _ClassVar[int]
    INSTRUCTIONS_FIELD_NUMBER: _ClassVar[int]
    name: str
    variant: str
    trained: bool
    description: str
    instructions: _containers.RepeatedScalarFieldContainer[str]
    def __init__(self, name: _Optional[str] = ..., variant: _Optional[str] = ..., trained: _Optional[bool] = ..., description: _Optional[str] = ..., instructions: _Optional[_Iterable[str]] = ...) -> None: ...

class CreateSessionRequest(_message.Message):
    __slots__ = ("instruction", "seed")
    INSTRUCTION_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    instruction: str
    seed: int
    def __init__(self, instruction: _Optional[str] = ..., seed: _Optional[int] = ...) -> None: ...

class GetSessionRequest(_message.Message):
    __slots__ = ("session_id",)
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    def __init__(self, session_id: _Optional[str] = ...) -> None: ...

class Session(_message.Message):
    __slots__ = ("session_id", "instruction", "next_step", "memory_frames", "last_coordinate", "created_at", "last_used_at", "seed")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    INSTRUCTION_FIELD_NUMBER: _ClassVar[int]
    NEXT_STEP_FIELD_NUMBER: _ClassVar[int]
    MEMORY_FRAMES_FIELD_NUMBER: _ClassVar[int]
    LAST_COORDINATE_FIELD_NUMBER: _ClassVar[int]
    CREATED_AT_FIELD_NUMBER: _ClassVar[int]
    LAST_USED_AT_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    instruction: str
    next_step: int
    memory_frames: int
    last_coordinate: float
    created_at: float
    last_used_at: float
    seed: int
    def __init__(self, session_id: _Optional[str] = ..., instruction: _Optional[str] = ..., next_step: _Optional[int] = ..., memory_frames: _Optional[int] = ..., last_coordinate: _Optional[float] = ..., created_at: _Optional[float] = ..., last_used_at: _Optional[float] = ..., seed: _Optional[int] = ...) -> None: ...

class ActRequest(_message.Message):
    __slots__ = ("session_id", "step", "observation")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    STEP_FIELD_NUMBER: _ClassVar[int]
    OBSERVATION_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    step: int
    observation: Observation
    def __init__(self, session_id: _Optional[str] = ..., step: _Optional[int] = ..., observation: _Optional[_Union[Observation, _Mapping]] = ...) -> None: ...

class ActReply(_message.Message):
    __slots__ = ("session_id", "step", "actions", "coordinate", "memory_frames", "timing_ms", "replayed")
    class TimingMsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    STEP_FIELD_NUMBER: _ClassVar[int]
    ACTIONS_FIELD_NUMBER: _ClassVar[int]
    COORDINATE_FIELD_NUMBER: _ClassVar[int]
    MEMORY_FRAMES_FIELD_NUMBER: _ClassVar[int]
    TIMING_MS_FIELD_NUMBER: _ClassVar[int]
    REPLAYED_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    step: int
    actions: Tensor
    coordinate: float
    memory_frames: int
    timing_ms: _containers.ScalarMap[str, float]
    replayed: bool
    def __init__(self, session_id: _Optional[str] = ..., step: _Optional[int] = ..., actions: _Optional[_Union[Tensor, _Mapping]] = ..., coordinate: _Optional[float] = ..., memory_frames: _Optional[int] = ..., timing_ms: _Optional[_Mapping[str, float]] = ..., replayed: _Optional[bool] = ...) -> None: ...

class CloseSessionRequest(_message.Message):
    __slots__ = ("session_id",)
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    def __init__(self, session_id: _Optional[str] = ...) -> None: ...

class CloseSessionReply(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...
