"""The TaskAnchor adapter: between a VLA's visual encoder and its fusion module.

    Z0 = [q_p ; P_in(X_t) + e_view]           query stream: coordinate query + current tokens
    M  = P_in(H_t)                             memory: compressed main-camera frames < t
    Z_L = CATTTBlock_L( ... CATTTBlock_1(Z0, M))
    dX = P_out(LN(Z_L[1:]))        X~_t = X_t + dX         history-conditioned residual
    p_t = sigmoid(W_p LN(Z_L[0]) + b_p)                    task-state coordinate in (0, 1)

Two ways to feed the memory, both kept: `forward` recomputes everything from the padded memory
banks (the paper's way, differentiable, used in training and as the reference), and
`forward_from_sums` reads per-session running sums (the serving path, constant cost in the
episode length). `step` runs one replanning step and returns the memories with Phi(X_t) appended
after the forward pass, so the current frame is never in its own history.

With a milestone counter (`AdapterConfig.counter`, counter.py) p_t is the counted coordinate
instead of the head's, and each step logs every view's Phi(X_t), which the counter reads.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import nn

from taskanchor.adapter.block import CATTTBlock
from taskanchor.adapter.config import AdapterConfig
from taskanchor.adapter.counter import MilestoneCounter
from taskanchor.adapter.memory import (
    HistoryBatch,
    MemoryBank,
    RunningSums,
    SumsBatch,
    compress_grid,
)

Memory = MemoryBank | RunningSums


@dataclass(frozen=True)
class AdapterOutput:
    """X_tilde, dX: (B, T, d_b)   p: (B,) task-state coordinate in (0, 1)"""

    X_tilde: torch.Tensor
    dX: torch.Tensor
    p: torch.Tensor


class TaskAnchorAdapter(nn.Module):
    def __init__(self, config: AdapterConfig) -> None:
        super().__init__()
        self.config = config
        w = config.width
        self.P_in = nn.Linear(config.d_b, w)  # shared by current and history tokens
        self.q_p = nn.Parameter(torch.randn(w) * 0.02)  # the coordinate query
        self.view_embedding = nn.Parameter(torch.randn(config.max_views, w) * 0.02)
        self.eta = nn.Parameter(torch.tensor(float(config.eta_init)))  # inner step size, shared
        self.blocks = nn.ModuleList(CATTTBlock(config) for _ in range(config.depth))
        self.norm_out = nn.LayerNorm(w, eps=config.ln_eps)
        self.P_out = nn.Linear(w, config.d_b)
        self.norm_p = nn.LayerNorm(w, eps=config.ln_eps)
        self.W_p = nn.Linear(w, 1)  # weight W_p and bias b_p of the coordinate head
        self.counter = (
            MilestoneCounter(config.counter, config.logged_tokens * config.d_b)
            if config.counter
            else None
        )
        self.register_buffer("view_ids", torch.tensor(config.layout.view_ids()), persistent=False)
        self.register_buffer("residual_mask", self._residual_mask(config), persistent=False)
        self._init_weights()

    @staticmethod
    def _residual_mask(config: AdapterConfig) -> torch.Tensor:
        views = config.residual_views
        ids = torch.tensor(config.layout.view_ids())
        if views is None:
            return torch.ones(len(ids), 1)
        return torch.isin(ids, torch.tensor(views)).float()[:, None]  # (T, 1)

    def _init_weights(self) -> None:
        for module in self.modules():
            if isinstance(module, nn.Linear):
                nn.init.normal_(module.weight, std=0.02)
                if module.bias is not None:
                    nn.init.zeros_(module.bias)
        # dX starts at zero, so inserting the adapter leaves a pretrained VLA's input unchanged.
        nn.init.zeros_(self.P_out.weight)
        nn.init.zeros_(self.P_out.bias)

    # ---- memory -----------------------------------------------------------------------------

    def compress(self, X: torch.Tensor) -> torch.Tensor:
        """Phi(X_t): the main view's spatial grid, downsampled.  (B, T, d_b) -> (B, S, d_b)"""
        layout = self.config.layout
        grid_tokens = X[:, layout.main_grid_slice()]
        return compress_grid(grid_tokens, layout.grid, self.config.history_grid)

    def log_frames(self, X: torch.Tensor) -> torch.Tensor:
        """What a step logs: Phi(X_t), of every view with a counter.  (B, T, d_b) -> (B, L, d_b)"""
        if self.counter is None:
            return self.compress(X)
        layout = self.config.layout
        offset = int(layout.global_token)
        views = [
            X[:, v * layout.tokens_per_view + offset :][:, : layout.grid**2]
            for v in range(layout.num_views)
        ]
        grids = torch.cat(views)  # (V * B, grid^2, d_b), view-major
        small = compress_grid(grids, layout.grid, self.config.history_grid)
        return torch.cat(small.chunk(layout.num_views), dim=1)  # (B, V * S, d_b)

    def memory_frames(self, logged: torch.Tensor) -> torch.Tensor:
        """The memory's frames Phi(X_t) of the main view in logged frames.  (..., L, d_b)"""
        if self.counter is None:
            return logged
        s = self.config.tokens_per_frame
        start = self.config.layout.main_view * s
        return logged[..., start : start + s, :]

    def frame_sums(self, frames: torch.Tensor, frame_index: torch.Tensor) -> SumsBatch:
        """Each block's gradient terms of one new frame per session.

        frames: (B, S, d_b) = Phi(X_i)   frame_index: (B,) its absolute index i
        -> SumsBatch with s1, s2 (B, depth, H, d, d) and count S
        """
        M = self.P_in(frames)  # (B, S, w)
        b, s, _ = M.shape
        position = frame_index[:, None].expand(b, s)
        mask = torch.ones((b, s), dtype=torch.bool, device=M.device)
        sums = [block.memory_frame_sums(M, position, mask, s) for block in self.blocks]
        s1 = torch.stack([s1[:, 0] for s1, _ in sums], dim=1)
        s2 = torch.stack([s2[:, 0] for _, s2 in sums], dim=1)
        return SumsBatch(s1, s2, torch.full((b,), s, device=M.device))

    def empty_memory(self, serving: bool = True) -> Memory:
        if not serving:
            return MemoryBank()
        p = self.q_p  # a parameter that quantisation (precision.py) leaves in float
        return RunningSums.empty(self.config, dtype=p.dtype, device=p.device)

    # ---- forward ----------------------------------------------------------------------------

    def _query_stream(self, X: torch.Tensor) -> torch.Tensor:
        """Z0 = [q_p ; P_in(X_t) + e_view].   X: (B, T, d_b) -> (B, 1 + T, w)"""
        if X.shape[1] != self.config.layout.num_tokens:
            raise ValueError(
                f"expected {self.config.layout.num_tokens} visual tokens, got {X.shape[1]}"
            )
        tokens = self.P_in(X) + self.view_embedding[self.view_ids]
        q = self.q_p.expand(X.shape[0], 1, -1)
        return torch.cat((q, tokens), dim=1)

    def _heads(self, X: torch.Tensor, Z: torch.Tensor) -> AdapterOutput:
        dX = self.P_out(self.norm_out(Z[:, 1:])) * self.residual_mask.to(Z.dtype)
        p = torch.sigmoid(self.W_p(self.norm_p(Z[:, 0]))).squeeze(-1)
        return AdapterOutput(X_tilde=X + dX, dX=dX, p=p)

    def forward(self, X: torch.Tensor, history: HistoryBatch) -> AdapterOutput:
        """Reference path: recompute the fast weights from the whole memory bank.

        X: (B, T, d_b) current tokens   history: banks of frames < t  ->  AdapterOutput
        """
        tokens = history.tokens  # (B, F, S, d_b)
        b, f, s, d_b = tokens.shape
        M = self.P_in(tokens.reshape(b, f * s, d_b))  # (B, N, w), N = F * S
        position = history.frame_index[:, :, None].expand(b, f, s).reshape(b, f * s)
        mask = history.mask[:, :, None].expand(b, f, s).reshape(b, f * s)
        count = mask.sum(-1)  # (B,)
        Z = self._query_stream(X)
        for block in self.blocks:
            S1, S2 = block.memory_sums(M, position, mask)
            Z = block(Z, S1, S2, count, self.eta)
        return self._heads(X, Z)

    def forward_from_sums(self, X: torch.Tensor, sums: SumsBatch) -> AdapterOutput:
        """Serving path: read the fast weights from running sums.   X: (B, T, d_b)"""
        Z = self._query_stream(X)
        for layer, block in enumerate(self.blocks):
            Z = block(Z, sums.s1[:, layer], sums.s2[:, layer], sums.count, self.eta)
        return self._heads(X, Z)

    def forward_episodes(
        self, frames: torch.Tensor, valid: torch.Tensor, query: torch.Tensor
    ) -> AdapterOutput:
        """Teacher-forced training over whole episodes: step k reads frames 0 .. k-1.

        The memory's gradient sums are sums of per-frame terms, so each frame's terms are computed
        once and an exclusive cumulative sum gives every step its memory: the reference path's
        numbers at a cost linear, not quadratic, in the episode length.

        frames: (E, K, T, d_b) current tokens at every replanning step of E episodes
        valid: (E, K) True for real steps (padding only at the end)
        query: (E, Q) the steps to produce outputs for
        -> AdapterOutput over the E * Q queried steps, episode-major
        """
        e, k, t, d_b = frames.shape
        s = self.config.tokens_per_frame
        M = self.P_in(self.compress(frames.reshape(e * k, t, d_b)).reshape(e, k * s, d_b))
        position = torch.arange(k, device=frames.device).repeat_interleave(s).expand(e, -1)
        mask = valid.repeat_interleave(s, dim=1)
        X = frames[torch.arange(e, device=frames.device)[:, None], query]  # (E, Q, T, d_b)
        X = X.reshape(-1, t, d_b)
        count = (s * query).reshape(-1)  # frames 0 .. q-1 are all real when step q is
        Z = self._query_stream(X)
        for block in self.blocks:
            S1, S2 = block.memory_frame_sums(M, position, mask, s)  # (E, K, H, d, d)
            Z = block(Z, _before(S1, query), _before(S2, query), count, self.eta)
        return self._heads(X, Z)

    def step(
        self, X: torch.Tensor, memories: Sequence[Memory]
    ) -> tuple[AdapterOutput, list[Memory]]:
        """One replanning step for B sessions: adapt X_t with the memory of frames < t, then
        append Phi(X_t). All memories must be of one kind (all banks or all running sums)."""
        out, updated, _ = self.step_with_frames(X, memories)
        return out, updated

    def step_with_frames(
        self, X: torch.Tensor, memories: Sequence[Memory]
    ) -> tuple[AdapterOutput, list[Memory], torch.Tensor]:
        """`step`, also returning the frames it logged (B, L, d_b) (`log_frames`): what a session
        store outside the process logs instead of the whole memory."""
        logged = self.log_frames(X)
        frames = self.memory_frames(logged)  # (B, S, d_b)
        if all(isinstance(m, RunningSums) for m in memories):
            out = self.forward_from_sums(X, SumsBatch.stack(memories))
            index = torch.tensor([m.frames for m in memories], device=X.device)
            new = self.frame_sums(frames, index)
            updated = [
                m.add(new.s1[i], new.s2[i], int(new.count[i])) for i, m in enumerate(memories)
            ]
        elif all(isinstance(m, MemoryBank) for m in memories):
            history = HistoryBatch.from_banks(
                memories, self.config.tokens_per_frame, self.config.d_b, X
            )
            out = self.forward(X, history)
            updated = [m.append(frames[i]) for i, m in enumerate(memories)]
        else:
            raise TypeError("memories must be all MemoryBank or all RunningSums")
        if self.counter is None:
            return out, updated, logged
        states = self.counter.advance([m.counter for m in memories], logged)
        updated = [dataclasses.replace(m, counter=c) for m, c in zip(updated, states, strict=True)]
        p = torch.tensor([self.counter.coordinate(c.count) for c in states], device=X.device)
        return dataclasses.replace(out, p=p.to(out.p.dtype)), updated, logged

    def fold(self, memory: Memory, logged: torch.Tensor) -> Memory:
        """The memory after F calls of `step` that logged `logged` (F, L, d_b), in order: how a
        replica that picks a session up rebuilds its memory from the logged frames."""
        if self.counter is not None:
            state = memory.counter
            for frame in logged:
                (state,) = self.counter.advance([state], frame[None])
            memory = dataclasses.replace(memory, counter=state)
        frames = self.memory_frames(logged)
        if isinstance(memory, MemoryBank):
            for frame in frames:
                memory = memory.append(frame)
            return memory
        if len(frames) == 0:
            return memory
        index = torch.arange(memory.frames, memory.frames + len(frames), device=frames.device)
        new = self.frame_sums(frames, index)
        for i in range(len(frames)):
            memory = memory.add(new.s1[i], new.s2[i], int(new.count[i]))
        return memory


def _before(per_frame: torch.Tensor, query: torch.Tensor) -> torch.Tensor:
    """Sum of the frames before each queried step.   (E, K, ...), (E, Q)  ->  (E * Q, ...)"""
    inclusive = per_frame.cumsum(dim=1)
    exclusive = torch.cat((torch.zeros_like(inclusive[:, :1]), inclusive[:, :-1]), dim=1)
    picked = exclusive[torch.arange(query.shape[0], device=query.device)[:, None], query]
    return picked.flatten(0, 1)
