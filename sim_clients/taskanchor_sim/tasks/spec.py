"""The static description of a task: what the registry, the CLI and the evaluators read."""

from __future__ import annotations

from dataclasses import dataclass, field

ENV_NAMESPACE = "taskanchor"


@dataclass(frozen=True)
class TaskSpec:
    """One task of the suite.

    `num_hidden` is how many values the episode's hidden variable takes (the variant drawn at
    reset that only memory can recover later); `hidden_doc` says what it is. `env_id` and
    `num_milestones` are derived from the name and the stage list.
    """

    name: str
    horizon: int
    stage_names: tuple[str, ...]
    instruction: str
    num_hidden: int
    hidden_doc: str
    env_id: str = field(init=False)
    num_milestones: int = field(init=False)

    def __post_init__(self) -> None:
        if not self.name.isidentifier():
            raise ValueError(f"task name {self.name!r} must be an identifier")
        if self.horizon <= 0:
            raise ValueError(f"{self.name}: horizon must be positive, got {self.horizon}")
        if len(self.stage_names) < 2:
            raise ValueError(f"{self.name}: a task needs at least two stages")
        if self.num_hidden <= 0:
            raise ValueError(f"{self.name}: num_hidden must be positive, got {self.num_hidden}")
        if not self.instruction:
            raise ValueError(f"{self.name}: the instruction must not be empty")
        object.__setattr__(self, "env_id", f"{ENV_NAMESPACE}/{self.name}-v0")
        object.__setattr__(self, "num_milestones", len(self.stage_names))
