"""What the service sees of a policy: its metadata, one batched `act`, and opaque memories."""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

PROTOCOL_VERSION = "1"
EXECUTION = {"prediction": 20, "execution": 10, "replanning": 10}  # docs/method.md section 6


def step_noise_seed(seed: int, step: int) -> int:
    """The action head's noise seed of one step: a stable hash of (session seed, step) in
    [0, 2**63), so a reply depends on neither its batch nor the server that computed it."""
    message = seed.to_bytes(8, "big") + step.to_bytes(8, "big")
    return int.from_bytes(hashlib.blake2b(message, digest_size=8).digest(), "big") >> 1


@dataclass(frozen=True)
class CameraSpec:
    name: str
    height: int
    width: int


@dataclass(frozen=True)
class PolicyEntry:
    """One policy of a set that routes each session by its instruction (routed.py)."""

    name: str
    variant: str
    trained: bool
    description: str
    instructions: tuple[str, ...]


@dataclass(frozen=True)
class PolicyMetadata:
    model_name: str
    model_version: str
    variant: str
    trained: bool  # False: randomly initialised weights (said so to every client)
    description: str
    action_dim: int
    state_dim: int
    prediction_horizon: int
    execution_horizon: int
    replanning_horizon: int
    cameras: tuple[CameraSpec, ...]
    instructions: tuple[str, ...]
    protocol_version: str = PROTOCOL_VERSION
    policies: tuple[PolicyEntry, ...] = ()  # a policy set's members; empty for one policy

    def to_dict(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        data["cameras"] = [dataclasses.asdict(c) for c in self.cameras]
        data["instructions"] = list(self.instructions)
        data["policies"] = [
            dataclasses.asdict(p) | {"instructions": list(p.instructions)} for p in self.policies
        ]
        return data


@dataclass(frozen=True)
class PolicyInput:
    """One session's replanning call, already validated against the metadata."""

    images: Mapping[str, np.ndarray]  # camera -> uint8 (H, W, 3)
    state: np.ndarray  # float32 (state_dim,)
    instruction: str
    memory: Any  # what `new_memory` / an earlier output returned; never an image
    noise_seed: int  # seeds the action head's sampling noise for this call


@dataclass(frozen=True)
class PolicyOutput:
    actions: np.ndarray  # float32 (prediction_horizon, action_dim)
    coordinate: float | None  # predicted task-state coordinate; None without an adapter
    memory: Any  # the memory with this call's frame appended
    memory_frames: int
    timing_ms: dict[str, float] = field(default_factory=dict)  # encode, adapter, action_head
    frame: bytes | None = None  # the frame this call appended, as `MemoryCodec` reads it


class Policy(Protocol):
    metadata: PolicyMetadata

    def new_memory(self) -> Any:
        """The memory of a new episode (empty)."""
        ...

    def memory_nbytes(self, memory: Any) -> int: ...

    def check_instruction(self, instruction: str) -> None:
        """Raise ValueError with a message if the model cannot take this instruction."""
        ...

    def act_batch(self, inputs: Sequence[PolicyInput]) -> list[PolicyOutput]:
        """One forward for several sessions; outputs in input order."""
        ...

    def warmup(self) -> None:
        """Run a forward on dummy inputs so the first real call is not the slow one."""
        ...


@runtime_checkable
class MemoryCodec(Protocol):
    """What a session store outside the process needs of a policy's memory: a snapshot as bytes,
    and the memory rebuilt from a snapshot plus the frames (`PolicyOutput.frame`) logged since.
    Bytes only (safetensors, raw float32), never pickle: they come back from the network."""

    def memory_to_bytes(self, memory: Any) -> bytes: ...

    def memory_from_bytes(self, blob: bytes) -> Any: ...

    def fold_frames(self, memory: Any, frames: Sequence[bytes]) -> Any:
        """`memory` with `frames` appended in order, equal to the memory the steps returned."""
        ...
