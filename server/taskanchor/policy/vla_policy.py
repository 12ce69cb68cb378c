"""A VLA backbone with an optional TaskAnchor adapter, behind the service's `Policy` interface.

One call = one replanning step for a batch of sessions:
    X_t = encode(images)                                   the frozen visual encoder
    (X~_t, p_t), memory' = adapter.step(X_t, memory)       history of frames < t, then append
    prompt = <coords>rho(p_t)</coords><task>l</task>       (per variant)
    A[t:t+H] = mean over K noise draws of action_head(fusion(X~_t or X_t, prompt, state), noise_k)
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from taskanchor.adapter import Memory, MemoryBank, RunningSums, TaskAnchorAdapter, build_prompt
from taskanchor.backbone.interface import Backbone
from taskanchor.policy.interface import PolicyInput, PolicyMetadata, PolicyOutput
from taskanchor.policy.normalization import Normalizer
from taskanchor.policy.variants import Variant

MEMORY_PATHS = ("serving", "reference")


@dataclass(frozen=True)
class AdapterStep:
    X: torch.Tensor  # (B, T, d_b) what the fusion module sees
    coordinates: list[float] | None  # the adapter's p_t; None without an adapter
    memories: list[Any]
    frames: torch.Tensor | None = None  # (B, L, d_b) the frames logged; None without an adapter


class VLAPolicy(nn.Module):
    def __init__(
        self,
        backbone: Backbone,
        adapter: TaskAnchorAdapter | None,
        variant: Variant,
        metadata: PolicyMetadata,
        memory_path: str = "serving",
    ) -> None:
        super().__init__()
        if variant.uses_adapter != (adapter is not None):
            raise ValueError(
                f"variant {variant.value!r} {'needs' if variant.uses_adapter else 'has no'} adapter"
            )
        if memory_path not in MEMORY_PATHS:
            raise ValueError(f"memory_path must be one of {MEMORY_PATHS}")
        self.backbone = backbone
        self.adapter = adapter
        spec = backbone.spec
        self.normalizer = Normalizer(
            spec.state_dim, spec.action_dim, spec.horizon, spec.relative_action_dims
        )
        self.variant = variant
        self.metadata = metadata
        self.memory_path = memory_path
        self.autocast_dtype: torch.dtype | None = None  # bf16 inference (precision.py)

    @property
    def device(self) -> torch.device:
        return self.normalizer.state_mean.device

    # ---- the Policy interface -------------------------------------------------------------

    def new_memory(self) -> Memory | None:
        if self.adapter is None:
            return None
        return self.adapter.empty_memory(serving=self.memory_path == "serving")

    def memory_nbytes(self, memory: Memory | None) -> int:
        if isinstance(memory, RunningSums):
            return memory.nbytes
        if isinstance(memory, MemoryBank):
            return sum(f.element_size() * f.numel() for f in memory.frames)
        return 0

    @torch.inference_mode()
    def act_batch(
        self, inputs: Sequence[PolicyInput], prompt_coordinates: Sequence[float] | None = None
    ) -> list[PolicyOutput]:
        """`prompt_coordinates` replaces the predicted coordinate in the prompt (the paper's
        intervention study: same observation and instruction, only the coordinate changed)."""
        dtype = self.autocast_dtype
        with torch.autocast(self.device.type, dtype=dtype, enabled=dtype is not None):
            return self._act_batch(inputs, prompt_coordinates)

    def _act_batch(
        self, inputs: Sequence[PolicyInput], prompt_coordinates: Sequence[float] | None
    ) -> list[PolicyOutput]:
        clock = _Clock(self.device)
        images = self._images(inputs)  # (B, V, H, W, 3)
        raw_state = self._tensor([i.state for i in inputs])
        state = self.normalizer.state(raw_state)
        X = self.backbone.encode_images(images)
        encode_ms = clock.lap()
        step = self.adapter_step(X, [i.memory for i in inputs])
        adapter_ms = clock.lap()
        in_prompt = step.coordinates if self.variant.uses_coordinate else None
        if prompt_coordinates is not None:
            in_prompt = list(prompt_coordinates)
        prompts = self.prompts([i.instruction for i in inputs], in_prompt)
        noise = self._noise([i.noise_seed for i in inputs])
        chunk = self.backbone.sample_actions(step.X, prompts, state, noise)
        actions = self.normalizer.unnormalize_action(chunk, raw_state)
        head_ms = clock.lap()
        actions_np = actions.float().cpu().numpy()
        timing = {"encode": encode_ms, "adapter": adapter_ms, "action_head": head_ms}
        return [
            PolicyOutput(
                actions=actions_np[i],
                coordinate=None if step.coordinates is None else step.coordinates[i],
                memory=step.memories[i],
                memory_frames=0 if step.memories[i] is None else step.memories[i].num_frames,
                timing_ms=dict(timing),
                frame=None if step.frames is None else _frame_bytes(step.frames[i]),
            )
            for i in range(len(inputs))
        ]

    def memory_to_bytes(self, memory: Memory | None) -> bytes:
        return b"" if memory is None else memory.to_bytes()

    def memory_from_bytes(self, blob: bytes) -> Memory | None:
        if self.adapter is None:
            return None
        kind = RunningSums if self.memory_path == "serving" else MemoryBank
        return kind.from_bytes(blob, device=self.device)

    @torch.inference_mode()
    def fold_frames(self, memory: Memory | None, frames: Sequence[bytes]) -> Memory | None:
        if self.adapter is None or not frames:
            return memory
        shape = (self.adapter.config.logged_tokens, self.adapter.config.d_b)
        tensors = torch.stack([_frame_tensor(blob, shape) for blob in frames])
        return self.adapter.fold(memory, tensors.to(self.device, self.adapter.P_in.weight.dtype))

    def check_instruction(self, instruction: str) -> None:
        """Raise ValueError if the instruction cannot be read by the model (e.g. too long)."""
        self.backbone.check_prompt(build_prompt(instruction, 0.5))

    def warmup(self) -> None:
        cams = self.metadata.cameras
        dummy = PolicyInput(
            images={c.name: np.zeros((c.height, c.width, 3), np.uint8) for c in cams},
            state=np.zeros(self.metadata.state_dim, np.float32),
            instruction="warm up",
            memory=self.new_memory(),
            noise_seed=0,
        )
        self.act_batch([dummy])

    # ---- the pieces, also used by training and the intervention study ----------------------

    def adapter_step(self, X: torch.Tensor, memories: Sequence[Any]) -> AdapterStep:
        if self.adapter is None:
            return AdapterStep(X=X, coordinates=None, memories=list(memories))
        out, updated, frames = self.adapter.step_with_frames(X, memories)
        X_fused = out.X_tilde if self.variant.uses_residual else X
        coordinates = out.p.float().cpu().tolist()
        return AdapterStep(X=X_fused, coordinates=coordinates, memories=updated, frames=frames)

    @staticmethod
    def prompts(instructions: Sequence[str], coordinates: Sequence[float] | None) -> list[str]:
        if coordinates is None:
            return [build_prompt(text, None) for text in instructions]
        return [build_prompt(text, p) for text, p in zip(instructions, coordinates, strict=True)]

    def _images(self, inputs: Sequence[PolicyInput]) -> torch.Tensor:
        cameras = self.backbone.spec.cameras
        stacked = np.stack([np.stack([i.images[c] for c in cameras]) for i in inputs])
        return torch.from_numpy(stacked).to(self.device)

    def _tensor(self, arrays: Sequence[np.ndarray]) -> torch.Tensor:
        return torch.from_numpy(np.stack(arrays).astype(np.float32)).to(self.device)

    def _noise(self, seeds: Sequence[int]) -> torch.Tensor:
        """(B, H, A): each session's draw from its own seed, so a reply does not depend on its
        batch."""
        spec = self.backbone.spec
        shape = (spec.horizon, spec.action_dim)
        noise = [torch.randn(shape, generator=torch.Generator().manual_seed(s)) for s in seeds]
        return torch.stack(noise).to(self.device)


def _frame_bytes(frame: torch.Tensor) -> bytes:
    """A frame (S, d_b) as raw little-endian float32: exact for float32 and narrower weights."""
    return frame.detach().to(torch.float32).cpu().numpy().astype("<f4").tobytes()


def _frame_tensor(blob: bytes, shape: tuple[int, int]) -> torch.Tensor:
    if len(blob) != 4 * shape[0] * shape[1]:
        raise ValueError(f"a memory frame must be {4 * shape[0] * shape[1]} bytes, got {len(blob)}")
    return torch.from_numpy(np.frombuffer(blob, dtype="<f4").reshape(shape).copy())


class _Clock:
    """Wall-clock laps that wait for the accelerator, so each stage is charged its own work."""

    def __init__(self, device: torch.device) -> None:
        self.device = device
        self.last = self._now()

    def _now(self) -> float:
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
        return time.perf_counter()

    def lap(self) -> float:
        now = self._now()
        elapsed, self.last = (now - self.last) * 1000.0, now
        return elapsed
