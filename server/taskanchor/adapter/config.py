"""Adapter configuration: the paper's hyper-parameters and the two backbone presets."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any


def _require(condition: bool, message: str) -> None:
    if not condition:
        raise ValueError(message)


@dataclass(frozen=True)
class VisualLayout:
    """How one observation's visual tokens are laid out: `num_views` blocks of
    (optional global token + `grid` x `grid` spatial tokens), view after view."""

    num_views: int
    grid: int  # side of each view's spatial token grid
    global_token: bool  # one global token ahead of each view's grid (X-VLA's DaViT has one)
    main_view: int = 0  # the view whose spatial grid goes into the memory bank

    def __post_init__(self) -> None:
        _require(self.num_views >= 1, "num_views must be >= 1")
        _require(self.grid >= 1, "grid must be >= 1")
        _require(0 <= self.main_view < self.num_views, "main_view must index a view")

    @property
    def tokens_per_view(self) -> int:
        return self.grid * self.grid + int(self.global_token)

    @property
    def num_tokens(self) -> int:
        return self.num_views * self.tokens_per_view

    def main_grid_slice(self) -> slice:
        """Token positions of the main view's spatial grid (its global token excluded)."""
        start = self.main_view * self.tokens_per_view + int(self.global_token)
        return slice(start, start + self.grid * self.grid)

    def view_ids(self) -> list[int]:
        """The view index of every token, in order."""
        return [v for v in range(self.num_views) for _ in range(self.tokens_per_view)]


@dataclass(frozen=True)
class CounterConfig:
    """The milestone counter (docs/method.md section 2, its last part): an MLP on `calls`
    consecutive calls' frames, every view's grid compressed by Phi, that fires where a milestone
    was reached; the coordinate is the count over M."""

    milestones: int  # M of the task it was fitted on: p_t = min(c_t, M - 1) / M
    calls: int = 3  # the frames of calls i-2, i-1 and i: one call shows whether the block was up
    hidden: int = 256
    dropout: float = 0.2

    def __post_init__(self) -> None:
        _require(self.milestones >= 2, "a counter needs M >= 2 milestones")
        _require(self.calls >= 2, "a counter reads at least two calls")
        _require(self.hidden >= 1, "hidden must be >= 1")
        _require(0.0 <= self.dropout < 1.0, "dropout must be in [0, 1)")


@dataclass(frozen=True)
class AdapterConfig:
    """Hyper-parameters of the TaskAnchor adapter (defaults: the paper's, docs/method.md sec. 2)."""

    d_b: int  # backbone visual feature width
    layout: VisualLayout
    width: int = 512  # latent width of the CA-TTT stack
    depth: int = 8  # number of CA-TTT blocks
    heads: int = 8  # heads of the inner model; head_dim = width / heads
    mlp_ratio: int = 4  # MLP hidden = mlp_ratio * width
    dropout: float = 0.1  # element-wise, on both residual branches and the MLP hidden layer
    ln_eps: float = 1e-6
    history_grid: int = 4  # Phi: each memory frame is this many tokens per side (4 -> 16 tokens)
    max_views: int = 8  # rows of the learned view embedding
    eta_init: float = 1.0  # initial inner-loop step size eta (learned, shared by all blocks)
    rope_base: float = 10_000.0  # RoPE frequency base over the memory frames' absolute index
    residual_views: tuple[int, ...] | None = None  # views that receive dX (None: all views)
    counter: CounterConfig | None = None  # p_t from counted milestones, not the head (counter.py)

    def __post_init__(self) -> None:
        _require(self.d_b >= 1, "d_b must be >= 1")
        _require(self.depth >= 1, "depth must be >= 1")
        _require(self.heads >= 1 and self.width % self.heads == 0, "width must divide into heads")
        _require(self.head_dim % 2 == 0, "head_dim must be even for RoPE")
        _require(self.mlp_ratio >= 1, "mlp_ratio must be >= 1")
        _require(0.0 <= self.dropout < 1.0, "dropout must be in [0, 1)")
        _require(self.ln_eps > 0, "ln_eps must be > 0")
        _require(1 <= self.history_grid <= self.layout.grid, "history_grid must be in [1, grid]")
        _require(self.layout.num_views <= self.max_views, "more views than max_views")
        _require(self.eta_init > 0, "eta_init must be > 0")
        if self.residual_views is not None:
            _require(
                all(0 <= v < self.layout.num_views for v in self.residual_views),
                "residual_views must index views",
            )

    @property
    def head_dim(self) -> int:
        return self.width // self.heads

    @property
    def tokens_per_frame(self) -> int:
        return self.history_grid * self.history_grid

    @property
    def logged_tokens(self) -> int:
        """Tokens of the frame a step logs: the main view's Phi(X_t), or every view's with a
        counter (which reads them all; the memory keeps the main view's)."""
        views = self.layout.num_views if self.counter else 1
        return views * self.tokens_per_frame

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> AdapterConfig:
        fields = dict(data)
        fields["layout"] = VisualLayout(**fields["layout"])
        if fields.get("residual_views") is not None:
            fields["residual_views"] = tuple(fields["residual_views"])
        if fields.get("counter") is not None:
            fields["counter"] = CounterConfig(**fields["counter"])
        return cls(**fields)


PRESETS: dict[str, AdapterConfig] = {
    # X-VLA: DaViT, 1 global + 7x7 tokens per view, main + wrist; only the main view gets dX
    "xvla": AdapterConfig(
        d_b=2048, layout=VisualLayout(num_views=2, grid=7, global_token=True), residual_views=(0,)
    ),
    # pi0.5: SigLIP, 16x16 tokens per view, three views
    "pi05": AdapterConfig(d_b=1152, layout=VisualLayout(num_views=3, grid=16, global_token=False)),
}


def small(d_b: int, layout: VisualLayout) -> AdapterConfig:
    """The paper's design at a width that trains on a CPU, for a backbone of `d_b`-wide tokens
    laid out as `layout` (the small default policy, and any backbone no preset fits)."""
    return AdapterConfig(
        d_b=d_b,
        layout=layout,
        width=128,
        depth=4,
        heads=4,
        history_grid=min(4, layout.grid),
        max_views=layout.num_views,
    )


def preset(name: str) -> AdapterConfig:
    """The paper-size adapter for a named backbone interface."""
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown preset {name!r}; choose from {sorted(PRESETS)}") from None
