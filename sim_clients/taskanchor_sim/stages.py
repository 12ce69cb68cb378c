"""Ordered stage bookkeeping, RoboMemArena style: only stage i is tested until it passes."""

from __future__ import annotations

from collections.abc import Callable


class StageTracker:
    """Tracks how many of a task's ordered stages are complete.

    The milestone index m (the coordinate's numerator, p* = m / M) is the number of completed
    stages capped at M - 1, so the final stage keeps index M - 1 until the episode ends.
    """

    def __init__(self, names: tuple[str, ...]) -> None:
        if not names:
            raise ValueError("a task needs at least one stage")
        self.names = names
        self.completed = 0

    @property
    def num_milestones(self) -> int:
        return len(self.names)

    @property
    def milestone(self) -> int:
        return min(self.completed, self.num_milestones - 1)

    @property
    def stages(self) -> tuple[bool, ...]:
        return tuple(i < self.completed for i in range(self.num_milestones))

    @property
    def success(self) -> bool:
        return self.completed == self.num_milestones

    def reset(self) -> None:
        self.completed = 0

    def advance(self, stage_done: Callable[[int], bool]) -> None:
        """Test the current stage and, while it passes, the next ones."""
        while self.completed < self.num_milestones and stage_done(self.completed):
            self.completed += 1
