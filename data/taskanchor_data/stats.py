"""Per-feature statistics in LeRobot's format: min, max, mean, std, count and the quantiles
q01, q10, q50, q90, q99 (LeRobot's `DEFAULT_QUANTILES`, which its QUANTILES normalisation reads).

Numeric features reduce over frames: a (T, D) column gives (D,) stats, a scalar column (1,).
Images reduce over frames and pixels per channel, in [0, 1], giving (3, 1, 1) stats with
`count` the number of frames (LeRobot subsamples frames for speed; a histogram makes all of them
cheap here).

Quantiles of one episode are exact: numpy's linear interpolation between order statistics
(LeRobot 0.4.4 estimates them from a 5000-bin histogram, which agrees to within a bin width).
Quantiles of a dataset are what LeRobot's `aggregate_feature_stats` makes of the episodes': the
count-weighted mean of the per-episode quantiles. That is an approximation, exact when every
episode has the same distribution, not the pooled quantile in general (it may lie off the
pooled data's own q01..q99); it is kept so that `meta/stats.json` holds what LeRobot would write.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
QUANTILE_KEYS = tuple(f"q{round(q * 100):02d}" for q in QUANTILES)  # q01 q10 q50 q90 q99


@dataclass(frozen=True, eq=False)
class FeatureStats:
    """Statistics of one feature; every field but `count` has the feature's stats shape, and
    `quantiles` maps each of `QUANTILE_KEYS` to an array of that shape."""

    min: np.ndarray
    max: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    count: int
    quantiles: Mapping[str, np.ndarray]

    def __post_init__(self) -> None:
        if self.count < 1:
            raise ValueError(f"stats need count >= 1, got {self.count}")
        if tuple(self.quantiles) != QUANTILE_KEYS:
            raise ValueError(f"quantiles must be {QUANTILE_KEYS}, got {tuple(self.quantiles)}")
        arrays = (self.min, self.max, self.mean, self.std, *self.quantiles.values())
        shapes = {a.shape for a in arrays}
        if len(shapes) != 1:
            raise ValueError(f"min/max/mean/std/quantile shapes differ: {shapes}")

    @classmethod
    def of_values(cls, values: np.ndarray) -> FeatureStats:
        """Stats of a numeric column: values (T,) or (T, D)."""
        x = values.astype(np.float64).reshape(len(values), -1)  # (T, D)
        q = np.quantile(x, QUANTILES, axis=0)  # (5, D)
        quantiles = dict(zip(QUANTILE_KEYS, q, strict=True))
        return cls(x.min(0), x.max(0), x.mean(0), x.std(0), len(x), quantiles)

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
        q = np.stack([_histogram_quantiles(h, levels) for h in hist], axis=1)  # (5, 3)

        def chw(v: np.ndarray) -> np.ndarray:
            return v.reshape(3, 1, 1)

        quantiles = {key: chw(v) for key, v in zip(QUANTILE_KEYS, q, strict=True)}
        return cls(chw(lo), chw(hi), chw(mean), chw(std), len(images), quantiles)

    @classmethod
    def merge(cls, parts: Sequence[FeatureStats]) -> FeatureStats:
        """Stats of the union of the parts: count-weighted mean, pooled variance, and quantiles
        as LeRobot aggregates them (count-weighted mean of the parts', see the module doc)."""
        counts = np.array([p.count for p in parts], dtype=np.float64)
        total = counts.sum()
        w = counts.reshape(-1, *([1] * parts[0].mean.ndim)) / total
        means = np.stack([p.mean for p in parts])
        mean = (w * means).sum(0)
        second = (w * (np.stack([p.std for p in parts]) ** 2 + (means - mean) ** 2)).sum(0)
        quantiles = {
            key: (w * np.stack([p.quantiles[key] for p in parts])).sum(0) for key in QUANTILE_KEYS
        }
        return cls(
            np.min(np.stack([p.min for p in parts]), axis=0),
            np.max(np.stack([p.max for p in parts]), axis=0),
            mean,
            np.sqrt(second),
            int(total),
            quantiles,
        )

    def to_json(self) -> dict[str, Any]:
        return {
            "min": self.min.tolist(),
            "max": self.max.tolist(),
            "mean": self.mean.tolist(),
            "std": self.std.tolist(),
            "count": [self.count],
            **{key: value.tolist() for key, value in self.quantiles.items()},
        }


def _histogram_quantiles(hist: np.ndarray, levels: np.ndarray) -> np.ndarray:
    """`np.quantile(values, QUANTILES)` (linear method) of the values that `hist` counts at
    `levels`, without expanding them: order statistic k is the level whose cumulative count
    first exceeds k."""
    n = int(hist.sum())
    cumulative = np.cumsum(hist)
    position = (n - 1) * np.asarray(QUANTILES)
    below = np.floor(position)
    above = np.minimum(below + 1, n - 1)
    lower = levels[np.searchsorted(cumulative, below, side="right")]
    upper = levels[np.searchsorted(cumulative, above, side="right")]
    return lower + (position - below) * (upper - lower)


def merge_stats(episodes: Sequence[Mapping[str, FeatureStats]]) -> dict[str, FeatureStats]:
    """Dataset stats from per-episode stats, feature by feature."""
    return {key: FeatureStats.merge([ep[key] for ep in episodes]) for key in episodes[0]}
