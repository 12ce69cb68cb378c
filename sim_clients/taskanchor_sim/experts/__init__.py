"""Scripted experts, one per task, closed-loop on the simulator's true state.

expert = make_expert(env)   # env from gymnasium.make(...) or a TaskEnv
obs, info = env.reset(seed=0)
expert.reset()
action = expert.act()

`make_expert(env, misses=0.5, seed=0)`: an expert that makes misses on purpose (a blind lift
before half the lifts, LiftThreeTimes only: `MISS_TASKS`).
`make_present_only_expert(env, seed)` gives the same skills without memory (`present_only.py`).
"""

from __future__ import annotations

import gymnasium as gym

from taskanchor_sim.env import TaskEnv
from taskanchor_sim.experts.checkout import CheckoutExpert
from taskanchor_sim.experts.cued_matching import CuedMatchingExpert
from taskanchor_sim.experts.lift_three_times import LiftThreeTimesExpert
from taskanchor_sim.experts.observe_and_pick import ObserveAndPickExpert
from taskanchor_sim.experts.present_only import PresentOnlyExpert, make_present_only_expert
from taskanchor_sim.experts.program import ScriptedExpert
from taskanchor_sim.experts.put_back_block import PutBackBlockExpert
from taskanchor_sim.experts.rearrange_blocks import RearrangeBlocksExpert
from taskanchor_sim.experts.swap_blocks import SwapBlocksExpert
from taskanchor_sim.experts.swap_t import SwapTExpert

EXPERTS: dict[str, type[ScriptedExpert]] = {
    "PutBackBlock": PutBackBlockExpert,
    "RearrangeBlocks": RearrangeBlocksExpert,
    "SwapBlocks": SwapBlocksExpert,
    "ObserveAndPick": ObserveAndPickExpert,
    "SwapT": SwapTExpert,
    "LiftThreeTimes": LiftThreeTimesExpert,
    "CuedMatching": CuedMatchingExpert,
    "Checkout": CheckoutExpert,
}
# The experts that can make misses on purpose (constructor keywords `misses`, `seed`)
MISS_EXPERTS: dict[str, type[LiftThreeTimesExpert]] = {"LiftThreeTimes": LiftThreeTimesExpert}
MISS_TASKS = tuple(MISS_EXPERTS)


def make_expert(env: gym.Env, misses: float = 0.0, seed: int = 0) -> ScriptedExpert:
    """The expert for `env`'s task; call `reset()` on it after every `env.reset()`.

    misses: the share of the task's attempts the expert leads with a miss made on purpose (a
    blind lift; `MISS_TASKS` only), drawn from `seed`.
    """
    task_env = env.unwrapped
    if not isinstance(task_env, TaskEnv):
        raise TypeError(f"not a taskanchor environment: {type(task_env).__name__}")
    name = task_env.task.name
    if misses == 0:
        return EXPERTS[name](task_env)
    if name not in MISS_TASKS:
        raise ValueError(
            f"the {name} expert makes no misses; misses are an option of {', '.join(MISS_TASKS)}"
        )
    return MISS_EXPERTS[name](task_env, misses=misses, seed=seed)


__all__ = [
    "EXPERTS",
    "MISS_TASKS",
    "PresentOnlyExpert",
    "ScriptedExpert",
    "make_expert",
    "make_present_only_expert",
]
