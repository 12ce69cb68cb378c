"""Event detectors that turn per-step signals into counted events (presses, lifts, rests)."""

from __future__ import annotations

from dataclasses import dataclass, field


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
