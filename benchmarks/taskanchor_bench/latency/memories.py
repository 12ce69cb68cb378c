"""Episode memories of a given length, built without stepping the adapter N times.

Both forms hold the same N past frames m_0 .. m_{N-1} = Phi(X_i) (random features): the
reference path's `MemoryBank` keeps the frames themselves, the serving path's `RunningSums`
their gradient terms, added frame by frame with `RunningSums.add` exactly as `adapter.step`
adds them (so each frame's RoPE position is its absolute index).
"""

from __future__ import annotations

import torch

from taskanchor.adapter import MemoryBank, RunningSums, TaskAnchorAdapter

_CHUNK = 64  # frames whose terms one `frame_sums` call computes


def random_frames(
    adapter: TaskAnchorAdapter, num_frames: int, generator: torch.Generator
) -> torch.Tensor:
    """N compressed frames (N, S, d_b) on the adapter's device and dtype."""
    config = adapter.config
    weight = adapter.P_in.weight
    frames = torch.randn(
        (num_frames, config.tokens_per_frame, config.d_b), generator=generator, dtype=weight.dtype
    )
    return frames.to(weight.device)


@torch.inference_mode()
def serving_memory(adapter: TaskAnchorAdapter, frames: torch.Tensor) -> RunningSums:
    """The running sums after frames 0 .. N-1.   frames: (N, S, d_b)"""
    memory = adapter.empty_memory(serving=True)
    assert isinstance(memory, RunningSums)
    for start in range(0, frames.shape[0], _CHUNK):
        chunk = frames[start : start + _CHUNK]
        index = torch.arange(start, start + chunk.shape[0], device=chunk.device)
        sums = adapter.frame_sums(chunk, index)
        for i in range(chunk.shape[0]):
            memory = memory.add(sums.s1[i], sums.s2[i], int(sums.count[i]))
    return memory


def reference_memory(frames: torch.Tensor) -> MemoryBank:
    """The memory bank holding frames 0 .. N-1.   frames: (N, S, d_b)"""
    return MemoryBank(tuple(frames.unbind(0)))
