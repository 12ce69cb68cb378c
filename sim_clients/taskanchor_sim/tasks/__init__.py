"""The task suite: one module per task, and the registry of their specs.

`TASKS` maps a task's short name ("PutBackBlock") to its `TaskSpec`; `ENVS` to its environment
class. Training seeds start at 0, evaluation seeds at `EVAL_SEED_START`.
"""

from __future__ import annotations

from collections.abc import Sequence

from taskanchor_sim.env import TaskEnv
from taskanchor_sim.tasks.checkout import CheckoutEnv
from taskanchor_sim.tasks.cued_matching import CuedMatchingEnv
from taskanchor_sim.tasks.lift_three_times import LiftThreeTimesEnv
from taskanchor_sim.tasks.observe_and_pick import ObserveAndPickEnv
from taskanchor_sim.tasks.put_back_block import PutBackBlockEnv
from taskanchor_sim.tasks.rearrange_blocks import RearrangeBlocksEnv
from taskanchor_sim.tasks.spec import TaskSpec
from taskanchor_sim.tasks.swap_blocks import SwapBlocksEnv
from taskanchor_sim.tasks.swap_t import SwapTEnv

EVAL_SEED_START = 10_000

ENVS: dict[str, type[TaskEnv]] = {
    cls.task.name: cls
    for cls in (
        PutBackBlockEnv,
        RearrangeBlocksEnv,
        SwapBlocksEnv,
        ObserveAndPickEnv,
        SwapTEnv,
        LiftThreeTimesEnv,
        CuedMatchingEnv,
        CheckoutEnv,
    )
}
TASKS: dict[str, TaskSpec] = {name: cls.task for name, cls in ENVS.items()}


def parse_tasks(text: str) -> list[str]:
    """A command line's task list: 'all', or names separated by commas (repeats dropped)."""
    if text == "all":
        return list(TASKS)
    tasks = [name.strip() for name in text.split(",")]
    unknown = [name for name in tasks if name not in TASKS]
    if unknown:
        raise ValueError(f"unknown task {unknown[0]!r}; known tasks: all, {', '.join(TASKS)}")
    return list(dict.fromkeys(tasks))


def tasks_of(instructions: Sequence[str]) -> list[str]:
    """The tasks whose instructions a policy lists, in the suite's order; all if it lists none."""
    return [name for name, spec in TASKS.items() if spec.instruction in instructions] or list(TASKS)


__all__ = ["ENVS", "EVAL_SEED_START", "TASKS", "TaskSpec", "parse_tasks", "tasks_of"]
