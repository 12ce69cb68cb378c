"""Episode results and their aggregates: success rate, TSR and CSR.

- success: every stage passed, in order, with no guard rule broken;
- TSR (task success rate): the final goal holds when the episode ends, RoboMemArena style;
- CSR (completed-stage rate): mean over episodes of completed stages / M.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any


@dataclass(frozen=True)
class EpisodeResult:
    task: str
    seed: int
    success: bool
    goal_reached: bool
    stages_completed: int
    num_milestones: int
    steps: int
    failure: str | None

    def __post_init__(self) -> None:
        if not 0 <= self.stages_completed <= self.num_milestones:
            raise ValueError(
                f"stages_completed must be in [0, {self.num_milestones}], "
                f"got {self.stages_completed}"
            )

    @classmethod
    def from_info(cls, task: str, seed: int, steps: int, info: Mapping[str, Any]) -> EpisodeResult:
        """The result of an episode from the `info` of its last step."""
        return cls(
            task=task,
            seed=seed,
            success=bool(info["success"]),
            goal_reached=bool(info["goal_reached"]),
            stages_completed=sum(info["stages"]),
            num_milestones=int(info["num_milestones"]),
            steps=steps,
            failure=info["failure"],
        )

    @property
    def completion(self) -> float:
        return self.stages_completed / self.num_milestones


@dataclass(frozen=True)
class Aggregate:
    task: str
    episodes: int
    success_rate: float
    tsr: float
    csr: float
    mean_steps: float
    failures: dict[str, int]

    @classmethod
    def from_results(cls, task: str, results: Sequence[EpisodeResult]) -> Aggregate:
        if not results:
            raise ValueError(f"{task}: no episodes to aggregate")
        n = len(results)
        outcomes = Counter(r.failure or "timed out" for r in results if not r.success)
        return cls(
            task=task,
            episodes=n,
            success_rate=sum(r.success for r in results) / n,
            tsr=sum(r.goal_reached for r in results) / n,
            csr=sum(r.completion for r in results) / n,
            mean_steps=sum(r.steps for r in results) / n,
            failures=dict(outcomes),
        )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)
