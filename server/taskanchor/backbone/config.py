"""Configuration of the small reactive VLA that stands in for pi0.5 / X-VLA on this suite."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from taskanchor.adapter import VisualLayout


@dataclass(frozen=True)
class BackboneConfig:
    """A VLA small enough to train on a laptop CPU, with the interfaces of the real ones."""

    cameras: tuple[str, ...] = ("main", "wrist")  # view order of the visual tokens
    image_size: int = 96  # square uint8 RGB input per camera
    state_dim: int = 5
    action_dim: int = 5
    horizon: int = 20  # prediction horizon H of one action chunk
    patch: int = 4  # stem: non-overlapping patch x patch convolution
    channels: tuple[int, ...] = (
        32,
        64,
        128,
    )  # CNN widths; each stage after the stem halves the grid
    d_b: int = 128  # visual token width (the adapter's d_b)
    d_model: int = 128  # width of the fusion transformer and the action head
    fusion_layers: int = 3
    head_layers: int = 2
    heads: int = 4
    max_text_len: int = 128  # prompt tokens (unknown words are spelled out byte by byte)
    vocabulary: tuple[str, ...] = ()  # words of the tokenizer beyond tags and digits
    flow_steps: int = 10  # Euler steps of the flow-matching sampler
    visual_skip: bool = False  # the head's queries also read each view's global token directly
    dropout: float = 0.0

    def __post_init__(self) -> None:
        _require(len(self.cameras) >= 1, "at least one camera")
        _require(len(set(self.cameras)) == len(self.cameras), "camera names must be unique")
        _require(self.image_size % self.patch == 0, "image_size must be a multiple of patch")
        _require(len(self.channels) >= 1, "at least one CNN stage")
        _require(
            self.grid >= 1 and self.grid * self.reduction == self.image_size,
            "image_size must halve evenly",
        )
        _require(self.d_model % self.heads == 0, "d_model must divide into heads")
        _require(self.horizon >= 1 and self.flow_steps >= 1, "horizon and flow_steps must be >= 1")
        _require(
            self.state_dim >= 1 and self.action_dim >= 1, "state_dim and action_dim must be >= 1"
        )
        _require(0.0 <= self.dropout < 1.0, "dropout must be in [0, 1)")

    @property
    def reduction(self) -> int:
        return self.patch * 2 ** (len(self.channels) - 1)

    @property
    def grid(self) -> int:
        return self.image_size // self.reduction

    @property
    def layout(self) -> VisualLayout:
        """One global token and a grid x grid spatial map per camera, like X-VLA's DaViT."""
        return VisualLayout(num_views=len(self.cameras), grid=self.grid, global_token=True)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> BackboneConfig:
        fields = dict(data)
        # Retired experiments (docs/experiments.md): older checkpoints record them, switched off.
        for name, off in RETIRED.items():
            if fields.pop(name, off) != off:
                raise ValueError(f"{name} is retired (docs/experiments.md): only {off!r} loads")
        fields["cameras"] = tuple(fields["cameras"])
        fields["channels"] = tuple(fields["channels"])
        fields["vocabulary"] = tuple(fields["vocabulary"])
        return cls(**fields)


RETIRED = {"flow_ensemble": 1, "flow_target": "sample"}


def _require(condition: bool, message: str) -> None:
    if not condition:
        raise ValueError(message)
