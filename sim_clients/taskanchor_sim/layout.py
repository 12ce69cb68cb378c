"""Continuous layouts: where every fixture and object of an episode lies, drawn at reset.

A task lists its `Spot`s: for each body, the rectangle its centre is drawn from, the interval
its yaw is drawn from, and the half-extents of the rectangle it keeps clear of other bodies
(its footprint plus room for the fingers). `draw` takes every spot's x, y and yaw uniformly,
in order, and draws the whole layout again until no two keep-out rectangles overlap, so a
layout is a function of the random stream alone: the same seed gives the same layout, and
forcing the hidden variable (drawn before it) changes nothing here. The ranges per task are
listed in docs/benchmark-rules.md.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

MAX_ATTEMPTS = 10_000  # a task whose spots almost never fit is a bug in its ranges

Layout = dict[str, np.ndarray]  # body name -> [x, y, yaw]


@dataclass(frozen=True)
class Spot:
    """One body's range: centre in `centre` +- `half_range`, yaw in `yaw`, clear of others by
    `keep_out` (half-extents in x and y of the rectangle it occupies)."""

    name: str
    centre: tuple[float, float]
    half_range: tuple[float, float]
    keep_out: tuple[float, float]
    yaw: tuple[float, float] = (0.0, 0.0)

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        xy = np.asarray(self.centre) + rng.uniform(-1.0, 1.0, 2) * np.asarray(self.half_range)
        return np.array([xy[0], xy[1], rng.uniform(*self.yaw)])


def overlaps(a: Spot, pose_a: np.ndarray, b: Spot, pose_b: np.ndarray) -> bool:
    """Whether the keep-out rectangles of `a` at `pose_a` and `b` at `pose_b` overlap."""
    gap = np.abs(pose_a[:2] - pose_b[:2])
    return bool(np.all(gap < np.asarray(a.keep_out) + np.asarray(b.keep_out)))


def draw(spots: tuple[Spot, ...], rng: np.random.Generator) -> Layout:
    """A layout of `spots` in which no two keep-out rectangles overlap."""
    for _ in range(MAX_ATTEMPTS):
        poses = [spot.sample(rng) for spot in spots]
        pairs = itertools.combinations(zip(spots, poses, strict=True), 2)
        if not any(overlaps(a, pa, b, pb) for (a, pa), (b, pb) in pairs):
            return {spot.name: pose for spot, pose in zip(spots, poses, strict=True)}
    raise RuntimeError(f"no layout of {[s.name for s in spots]} fits in {MAX_ATTEMPTS} draws")


# Shared ranges. Every centre ranges at least +-5 cm; a free object keeps the next one's centre
# 10 cm away, so the open fingers (5.7 cm from the TCP along the jaw) clear its corners (3.5 cm
# from its centre) whatever the yaws; a flat marker keeps 1 cm of table between it and the next.
RANGE = (0.05, 0.05)
OBJECT_KEEP_OUT = (0.05, 0.05)
QUARTER_TURN = (-np.pi / 4, np.pi / 4)  # every yaw of a four-fold symmetric object


def marker_keep_out(half: float) -> tuple[float, float]:
    """The keep-out of a flat square marker (mat, pad, tray) of half-size `half`."""
    return (half + 0.005, half + 0.005)
