"""Event detectors that turn per-step signals into counted events (presses, lifts, rests)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class RisingEdge:
    """Counts how often a signal rises above `on` after having fallen below `off` (hysteresis)."""

    on: float
    off: float
    count: int = 0
    _high: bool = field(default=False, repr=False)

    def __post_init__(self) -> None:
        if self.off > self.on:
            raise ValueError(f"off ({self.off}) must not exceed on ({self.on})")

    def reset(self) -> None:
        self.count = 0
        self._high = False

    def update(self, value: float) -> bool:
        """Feed one sample; True exactly on the step where a new event is counted."""
        if not self._high and value > self.on:
            self._high = True
            self.count += 1
            return True
        if self._high and value < self.off:
            self._high = False
        return False


@dataclass
class Streak:
    """Length of the current run of consecutive steps on which a condition held."""

    length: int = 0

    def reset(self) -> None:
        self.length = 0

    def update(self, holds: bool) -> int:
        self.length = self.length + 1 if holds else 0
        return self.length


@dataclass
class Dwell:
    """Steps in a row that kept a point within `radius` of where their run began: a rest judged
    by where the point stays rather than by each step's motion (a hand that trembles in place
    rests, one that creeps away does not). A run begins where its first step began, so a point
    held exactly still counts as a `Streak` of still steps does. `last`: the point the next step
    starts from (give the starting point)."""

    radius: float
    last: np.ndarray | None = None
    length: int = 0
    _anchor: np.ndarray | None = field(default=None, repr=False)

    def update(self, point: np.ndarray, eligible: bool = True) -> int:
        """Feed the point after one step; a step that leaves the radius starts a new run."""
        previous, self.last = self.last, np.array(point, dtype=float)
        if not eligible:
            self._anchor, self.length = None, 0
        elif self._anchor is not None and self._near(point, self._anchor):
            self.length += 1
        elif previous is not None and self._near(point, previous):
            self._anchor, self.length = previous, 1
        else:
            self._anchor, self.length = self.last, 0
        return self.length

    def _near(self, point: np.ndarray, anchor: np.ndarray) -> bool:
        return float(np.linalg.norm(point - anchor)) <= self.radius
