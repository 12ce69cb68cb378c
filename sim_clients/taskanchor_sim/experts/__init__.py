"""Scripted experts, one per task, closed-loop on the simulator's true state.

expert = make_expert(env)   # env from gymnasium.make(...) or a TaskEnv
obs, info = env.reset(seed=0)
expert.reset()
action = expert.act()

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


def make_expert(env: gym.Env) -> ScriptedExpert:
    """The expert for `env`'s task; call `reset()` on it after every `env.reset()`."""
    task_env = env.unwrapped
    if not isinstance(task_env, TaskEnv):
        raise TypeError(f"not a taskanchor environment: {type(task_env).__name__}")
    return EXPERTS[task_env.task.name](task_env)


__all__ = [
    "EXPERTS",
    "PresentOnlyExpert",
    "ScriptedExpert",
    "make_expert",
    "make_present_only_expert",
]
