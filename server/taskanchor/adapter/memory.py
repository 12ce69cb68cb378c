"""The memory of an episode, in the two forms the adapter can read it.

- `MemoryBank` (reference path): every compressed frame m_i = Phi(X_i), as the paper keeps it;
  each step recomputes K, V and the fast-weight gradient from the whole bank, so its cost grows
  with the episode.
- `RunningSums` (serving path): per block and head the running sums S1, S2 of the per-token
  gradient terms, and the token count N. Each new frame adds its terms once; the size is
  constant (depth x 2 x heads x d x d numbers) whatever the episode length.

With a milestone counter (counter.py) each memory also carries a `CounterState`: the count c_t
and the last calls' frames it reads next.

Both are immutable values: appending returns a new memory, so a failed or repeated step can
never corrupt the one a session holds. Only visual features are stored, never images.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from safetensors.torch import load as load_safetensors
from safetensors.torch import save as save_safetensors

from taskanchor.adapter.config import AdapterConfig

MEMORY_FORMAT_VERSION = 1


def compress_grid(grid_tokens: torch.Tensor, grid: int, history_grid: int) -> torch.Tensor:
    """Phi: bilinear downsampling of a spatial token grid.

    grid_tokens: (B, grid*grid, d_b) row-major  ->  (B, history_grid*history_grid, d_b)
    """
    b, n, d_b = grid_tokens.shape
    if n != grid * grid:
        raise ValueError(f"expected {grid * grid} grid tokens, got {n}")
    image = grid_tokens.transpose(1, 2).reshape(b, d_b, grid, grid)
    small = F.interpolate(
        image, size=(history_grid, history_grid), mode="bilinear", align_corners=False
    )
    return small.reshape(b, d_b, history_grid * history_grid).transpose(1, 2)


@dataclass(frozen=True)
class CounterState:
    """The milestone counter's part of a memory: the count c_t and the logged frames of the last
    calls - 1 calls, each (V * S, d_b), oldest first."""

    count: int = 0
    recent: tuple[torch.Tensor, ...] = ()

    def window(self, frame: torch.Tensor, calls: int) -> torch.Tensor | None:
        """(calls, V * S, d_b): the recent frames, the oldest repeated where there are fewer
        than calls - 1 of them, then `frame`; None at an episode's first call."""
        if not self.recent:
            return None
        previous = list(self.recent[-(calls - 1) :])
        previous = [previous[0]] * (calls - 1 - len(previous)) + previous
        return torch.stack([*previous, frame])

    def advanced(self, frame: torch.Tensor, fired: bool, calls: int) -> CounterState:
        recent = (*self.recent, frame.detach())[-(calls - 1) :]
        return CounterState(self.count + int(fired), recent)

    @property
    def nbytes(self) -> int:
        return sum(f.element_size() * f.numel() for f in self.recent)

    def tensors(self) -> dict[str, torch.Tensor]:
        return {"recent": torch.stack(self.recent).contiguous().cpu()} if self.recent else {}

    @classmethod
    def read(cls, meta: dict[str, str], tensors: dict[str, torch.Tensor], device) -> CounterState:
        recent = tuple(tensors["recent"].to(device)) if "recent" in tensors else ()
        return cls(int(meta.get("count", 0)), recent)


@dataclass(frozen=True)
class MemoryBank:
    """Reference-path memory: the compressed frames m_0 .. m_{F-1}, each (S, d_b)."""

    frames: tuple[torch.Tensor, ...] = ()
    counter: CounterState = field(default_factory=CounterState)

    @property
    def num_frames(self) -> int:
        return len(self.frames)

    def append(self, frame: torch.Tensor) -> MemoryBank:
        return dataclasses.replace(self, frames=(*self.frames, frame.detach()))

    def to_bytes(self) -> bytes:
        """A safetensors blob (no pickle): the frames stacked, their count in the metadata."""
        meta = {
            "format": str(MEMORY_FORMAT_VERSION),
            "frames": str(self.num_frames),
            "count": str(self.counter.count),
        }
        tensors = {"frames": torch.stack(self.frames).contiguous().cpu()} if self.frames else {}
        return save_safetensors(tensors | self.counter.tensors(), metadata=meta)

    @classmethod
    def from_bytes(cls, blob: bytes, device=None) -> MemoryBank:
        meta = _checked_metadata(blob)
        tensors = load_safetensors(blob)
        frames = tuple(tensors["frames"].to(device)) if "frames" in tensors else ()
        if len(frames) != int(meta["frames"]):
            raise ValueError(f"memory blob holds {len(frames)} frames, says {meta['frames']}")
        return cls(frames, CounterState.read(meta, tensors, device))


@dataclass(frozen=True)
class RunningSums:
    """Serving-path memory: gradient sums S1, S2 (depth, H, d, d), N memory tokens, F frames."""

    s1: torch.Tensor
    s2: torch.Tensor
    tokens: int = 0
    frames: int = 0
    counter: CounterState = field(default_factory=CounterState)

    @classmethod
    def empty(cls, config: AdapterConfig, dtype=torch.float32, device=None) -> RunningSums:
        shape = (config.depth, config.heads, config.head_dim, config.head_dim)
        zeros = torch.zeros(shape, dtype=dtype, device=device)
        return cls(zeros, zeros.clone())

    @property
    def num_frames(self) -> int:
        return self.frames

    @property
    def nbytes(self) -> int:
        sums = self.s1.element_size() * (self.s1.numel() + self.s2.numel())
        return sums + self.counter.nbytes

    def add(self, s1: torch.Tensor, s2: torch.Tensor, tokens: int) -> RunningSums:
        """The memory after one more frame whose terms are s1, s2 (depth, H, d, d)."""
        return dataclasses.replace(
            self,
            s1=self.s1 + s1.detach(),
            s2=self.s2 + s2.detach(),
            tokens=self.tokens + tokens,
            frames=self.frames + 1,
        )

    def to_bytes(self) -> bytes:
        """A safetensors blob (no pickle): the sums plus counts in the metadata."""
        meta = {
            "format": str(MEMORY_FORMAT_VERSION),
            "tokens": str(self.tokens),
            "frames": str(self.frames),
            "count": str(self.counter.count),
        }
        tensors = {"s1": self.s1.contiguous().cpu(), "s2": self.s2.contiguous().cpu()}
        return save_safetensors(tensors | self.counter.tensors(), metadata=meta)

    @classmethod
    def from_bytes(cls, blob: bytes, device=None) -> RunningSums:
        meta = _checked_metadata(blob)
        tensors = load_safetensors(blob)
        return cls(
            tensors["s1"].to(device),
            tensors["s2"].to(device),
            tokens=int(meta["tokens"]),
            frames=int(meta["frames"]),
            counter=CounterState.read(meta, tensors, device),
        )


@dataclass(frozen=True)
class HistoryBatch:
    """Padded memory banks of B sessions, as the reference path and training read them.

    tokens: (B, F, S, d_b) compressed frames   frame_index: (B, F) absolute index of each frame
    mask: (B, F) True for real frames
    """

    tokens: torch.Tensor
    frame_index: torch.Tensor
    mask: torch.Tensor

    @classmethod
    def from_banks(
        cls, banks: Sequence[MemoryBank], tokens_per_frame: int, d_b: int, like: torch.Tensor
    ):
        longest = max((bank.num_frames for bank in banks), default=0)
        tokens = like.new_zeros((len(banks), longest, tokens_per_frame, d_b))
        mask = torch.zeros((len(banks), longest), dtype=torch.bool, device=like.device)
        for i, bank in enumerate(banks):
            if bank.num_frames:
                tokens[i, : bank.num_frames] = torch.stack(bank.frames)
                mask[i, : bank.num_frames] = True
        frame_index = torch.arange(longest, device=like.device).expand(len(banks), longest)
        return cls(tokens, frame_index, mask)


@dataclass(frozen=True)
class SumsBatch:
    """Running sums of B sessions stacked for one batched forward.

    s1, s2: (B, depth, H, d, d)   count: (B,) memory tokens per session
    """

    s1: torch.Tensor
    s2: torch.Tensor
    count: torch.Tensor

    @classmethod
    def stack(cls, memories: Sequence[RunningSums]) -> SumsBatch:
        s1 = torch.stack([m.s1 for m in memories])
        s2 = torch.stack([m.s2 for m in memories])
        count = torch.tensor([m.tokens for m in memories], device=s1.device)
        return cls(s1, s2, count)


def _checked_metadata(blob: bytes) -> dict[str, str]:
    meta = safetensors_metadata(blob)
    if meta.get("format") != str(MEMORY_FORMAT_VERSION):
        raise ValueError(f"unsupported memory format {meta.get('format')!r}")
    return meta


def safetensors_metadata(blob: bytes) -> dict[str, str]:
    if len(blob) < 8:
        raise ValueError("memory blob is truncated")
    header_len = int.from_bytes(blob[:8], "little")
    if header_len > len(blob) - 8:
        raise ValueError("memory blob is truncated")
    header = json.loads(blob[8 : 8 + header_len])
    return header.get("__metadata__", {})
