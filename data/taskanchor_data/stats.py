"""Per-feature statistics in LeRobot's format: min, max, mean, std and count.

Numeric features reduce over frames: a (T, D) column gives (D,) stats, a scalar column (1,).
Images reduce over frames and pixels per channel, in [0, 1], giving (3, 1, 1) stats with
`count` the number of frames (LeRobot subsamples frames for speed; a histogram makes all of them
cheap here).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True, eq=False)
class FeatureStats:
    """Statistics of one feature; every field but `count` has the feature's stats shape."""

    min: np.ndarray
    max: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    count: int

    def __post_init__(self) -> None:
        if self.count < 1:
            raise ValueError(f"stats need count >= 1, got {self.count}")
        shapes = {a.shape for a in (self.min, self.max, self.mean, self.std)}
        if len(shapes) != 1:
            raise ValueError(f"min/max/mean/std shapes differ: {shapes}")

    @classmethod
    def of_values(cls, values: np.ndarray) -> FeatureStats:
        """Stats of a numeric column: values (T,) or (T, D)."""
        x = values.astype(np.float64).reshape(len(values), -1)  # (T, D)
        return cls(x.min(0), x.max(0), x.mean(0), x.std(0), count=len(x))

    @classmethod
    def of_images(cls, images: np.ndarray) -> FeatureStats:
        """Per-channel stats of images (T, H, W, 3) uint8, scaled to [0, 1]; count = T."""
        levels = np.arange(256, dtype=np.float64) / 255.0
        # one 256-bin histogram per channel gives exact stats without a float copy of the pixels
        hist = np.stack(
            [np.bincount(images[..., c].reshape(-1), minlength=256) for c in range(3)]
        ).astype(np.float64)  # (3, 256)
        p = hist / hist.sum(1, keepdims=True)
        mean = p @ levels  # (3,)
        std = np.sqrt((p * (levels[None, :] - mean[:, None]) ** 2).sum(1))
        seen = hist > 0
        lo = levels[np.argmax(seen, axis=1)]
        hi = levels[255 - np.argmax(seen[:, ::-1], axis=1)]

        def chw(v: np.ndarray) -> np.ndarray:
            return v.reshape(3, 1, 1)

        return cls(chw(lo), chw(hi), chw(mean), chw(std), count=len(images))

    @classmethod
    def merge(cls, parts: Sequence[FeatureStats]) -> FeatureStats:
        """Stats of the union of the parts (count-weighted mean, pooled variance)."""
        counts = np.array([p.count for p in parts], dtype=np.float64)
        total = counts.sum()
        w = counts.reshape(-1, *([1] * parts[0].mean.ndim)) / total
        means = np.stack([p.mean for p in parts])
        mean = (w * means).sum(0)
        second = (w * (np.stack([p.std for p in parts]) ** 2 + (means - mean) ** 2)).sum(0)
        return cls(
            np.min(np.stack([p.min for p in parts]), axis=0),
            np.max(np.stack([p.max for p in parts]), axis=0),
            mean,
            np.sqrt(second),
            count=int(total),
        )

    def to_json(self) -> dict[str, Any]:
        return {
            "min": self.min.tolist(),
            "max": self.max.tolist(),
            "mean": self.mean.tolist(),
            "std": self.std.tolist(),
            "count": [self.count],
        }


def merge_stats(episodes: Sequence[Mapping[str, FeatureStats]]) -> dict[str, FeatureStats]:
    """Dataset stats from per-episode stats, feature by feature."""
    return {key: FeatureStats.merge([ep[key] for ep in episodes]) for key in episodes[0]}
