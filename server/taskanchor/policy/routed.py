"""Several checkpoints behind one `Policy`: each session goes to the policy of its instruction.

A policy set is a folder with `policies.json`:

    {"format": "taskanchor-policy-set", "format_version": 1,
     "policies": {"LiftThreeTimes": "lift", "PutBackBlock": "/abs/put-back"}}

each value a checkpoint folder (relative to the set's folder or absolute). Every member lists the
instructions it was trained on (its metadata's `instructions`); an instruction belongs to exactly
one member, and a session whose instruction none lists is refused when it is created. The
members must agree on what a client sends and gets (cameras, state, action and horizons), so the
server keeps one protocol; the metadata lists every member (`PolicyMetadata.policies`).

A session's memory is its member's memory tagged with the member's name (`RoutedMemory`),
chosen at its first call, and its snapshots carry the name, so a replica routes it the same way.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load as load_safetensors
from safetensors.torch import save as save_safetensors

from taskanchor.adapter.memory import safetensors_metadata
from taskanchor.policy.interface import (
    Policy,
    PolicyEntry,
    PolicyInput,
    PolicyMetadata,
    PolicyOutput,
)

SET_FILE = "policies.json"
SET_FORMAT, SET_FORMAT_VERSION = "taskanchor-policy-set", 1
_SHARED = (
    "action_dim",
    "state_dim",
    "prediction_horizon",
    "execution_horizon",
    "replanning_horizon",
    "cameras",
    "protocol_version",
)


@dataclass(frozen=True)
class RoutedMemory:
    """A session's memory: its member's name (None before the first call) and that memory."""

    route: str | None = None
    inner: Any = None

    @property
    def num_frames(self) -> int:
        return 0 if self.inner is None else self.inner.num_frames


class RoutedPolicy:
    def __init__(self, members: Mapping[str, Policy]) -> None:
        if not members:
            raise ValueError("a policy set needs at least one policy")
        self.members = dict(members)
        self.routes: dict[str, str] = {}
        for name, policy in self.members.items():
            for instruction in policy.metadata.instructions:
                if instruction in self.routes:
                    raise ValueError(
                        f"policies {self.routes[instruction]!r} and {name!r} both take "
                        f"{instruction!r}: an instruction routes to one policy"
                    )
                self.routes[instruction] = name
        self.metadata = _metadata(self.members)

    # ---- the Policy interface -------------------------------------------------------------

    def new_memory(self) -> RoutedMemory:
        return RoutedMemory()

    def memory_nbytes(self, memory: RoutedMemory) -> int:
        if memory.inner is None:
            return 0
        return self.members[memory.route].memory_nbytes(memory.inner)

    def check_instruction(self, instruction: str) -> None:
        if instruction not in self.routes:
            known = "; ".join(repr(text) for text in self.routes)
            raise ValueError(f"no policy of this set takes {instruction!r}; it takes {known}")
        self.members[self.routes[instruction]].check_instruction(instruction)

    def act_batch(
        self, inputs: Sequence[PolicyInput], prompt_coordinates: Sequence[float] | None = None
    ) -> list[PolicyOutput]:
        """One batch per member, outputs in input order. `prompt_coordinates` as in
        `VLAPolicy.act_batch` (the members must take it)."""
        outputs: list[PolicyOutput | None] = [None] * len(inputs)
        for name, positions in self._groups(inputs).items():
            member = self.members[name]
            mine = [self._unwrapped(inputs[i], name) for i in positions]
            if prompt_coordinates is None:
                results = member.act_batch(mine)
            else:
                results = member.act_batch(mine, [prompt_coordinates[i] for i in positions])
            for i, out in zip(positions, results, strict=True):
                outputs[i] = dataclasses.replace(out, memory=RoutedMemory(name, out.memory))
        return outputs  # type: ignore[return-value]

    def warmup(self) -> None:
        for member in self.members.values():
            member.warmup()

    # ---- MemoryCodec ----------------------------------------------------------------------

    def memory_to_bytes(self, memory: RoutedMemory) -> bytes:
        """safetensors (no pickle): the member's own blob as bytes, its name in the metadata."""
        if memory.route is None:
            return save_safetensors({}, metadata={"format": SET_FORMAT})
        blob = self.members[memory.route].memory_to_bytes(memory.inner)
        inner = torch.frombuffer(bytearray(blob), dtype=torch.uint8) if blob else None
        tensors = {} if inner is None else {"inner": inner}
        return save_safetensors(tensors, metadata={"format": SET_FORMAT, "route": memory.route})

    def memory_from_bytes(self, blob: bytes) -> RoutedMemory:
        meta = safetensors_metadata(blob)
        if meta.get("format") != SET_FORMAT:
            raise ValueError(f"not a policy set's memory (format {meta.get('format')!r})")
        route = meta.get("route")
        if route is None:
            return RoutedMemory()
        if route not in self.members:
            raise ValueError(f"memory of policy {route!r}, which this set does not hold")
        tensors = load_safetensors(blob)
        inner = tensors["inner"].numpy().tobytes() if "inner" in tensors else b""
        return RoutedMemory(route, self.members[route].memory_from_bytes(inner))

    def fold_frames(self, memory: RoutedMemory, frames: Sequence[bytes]) -> RoutedMemory:
        if not frames:
            return memory
        if memory.route is None:
            raise ValueError("frames logged for a session that never called")
        member = self.members[memory.route]
        return RoutedMemory(memory.route, member.fold_frames(memory.inner, frames))

    # ---- the pieces -----------------------------------------------------------------------

    def _groups(self, inputs: Sequence[PolicyInput]) -> dict[str, list[int]]:
        groups: dict[str, list[int]] = {}
        for i, request in enumerate(inputs):
            self.check_instruction(request.instruction)
            groups.setdefault(self.routes[request.instruction], []).append(i)
        return groups

    def _unwrapped(self, request: PolicyInput, name: str) -> PolicyInput:
        memory = request.memory
        if memory.route not in (None, name):
            raise ValueError(f"a session of policy {memory.route!r} called with another's task")
        inner = self.members[name].new_memory() if memory.route is None else memory.inner
        return dataclasses.replace(request, memory=inner)


def _metadata(members: Mapping[str, Policy]) -> PolicyMetadata:
    metas = {name: policy.metadata for name, policy in members.items()}
    first_name, first = next(iter(metas.items()))
    for name, meta in metas.items():
        for field in _SHARED:
            if getattr(meta, field) != getattr(first, field):
                raise ValueError(
                    f"policies {first_name!r} and {name!r} differ in {field} "
                    f"({getattr(first, field)} against {getattr(meta, field)}): one server "
                    "speaks one protocol"
                )
    variants = {meta.variant for meta in metas.values()}
    return dataclasses.replace(
        first,
        model_name="policy-set",
        variant=variants.pop() if len(variants) == 1 else "mixed",
        trained=all(meta.trained for meta in metas.values()),
        description=f"{len(metas)} policies, a session routed by its instruction: "
        + ", ".join(metas),
        instructions=tuple(text for meta in metas.values() for text in meta.instructions),
        policies=tuple(
            PolicyEntry(name, meta.variant, meta.trained, meta.description, meta.instructions)
            for name, meta in metas.items()
        ),
    )


def is_policy_set(directory: Path | str) -> bool:
    return (Path(directory) / SET_FILE).is_file()


def read_policy_set(directory: Path | str) -> dict[str, Path]:
    """The members' names and checkpoint folders of the set in `directory`."""
    path = Path(directory) / SET_FILE
    data = json.loads(path.read_text())
    if data.get("format") != SET_FORMAT or data.get("format_version") != SET_FORMAT_VERSION:
        raise ValueError(f"{path}: not a {SET_FORMAT} v{SET_FORMAT_VERSION} file")
    policies = data.get("policies")
    if not isinstance(policies, dict) or not policies:
        raise ValueError(f"{path}: 'policies' must map names to checkpoint folders")
    return {str(name): Path(directory) / folder for name, folder in policies.items()}


def write_policy_set(directory: Path | str, members: Mapping[str, Path | str]) -> Path:
    """Write `policies.json` naming `members` (name -> checkpoint folder) into `directory`."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    data = {
        "format": SET_FORMAT,
        "format_version": SET_FORMAT_VERSION,
        "policies": {name: str(folder) for name, folder in members.items()},
    }
    path = directory / SET_FILE
    path.write_text(json.dumps(data, indent=2) + "\n")
    return path
