"""The present-only expert: the strongest policy that sees only the present, as a reference.

    expert = make_present_only_expert(env, seed=0)   # after env.reset(seed=0)
    expert.reset()
    action = expert.act()

It has the scripted experts' skills and is closed-loop on the simulator, but every action is a
function of what the present observation shows (`PresentView`; the per-task policies and what
they read are in `present_only_policies.py`). Where the present fits several histories that
need different actions, the aliased moments of ANALYSIS.md, it draws a branch from its own
random stream, seeded by the episode seed, with the probabilities that maximise success. Its
success rate is the chance level of each task, measured.

It decides like a policy run with the 20/10/10 protocol that ANALYSIS.md analyses: a choice
of *when* (wait out a hold, rest, stay at the scanner) is drawn on replanning frames, every
`REPLANNING` steps, and between them the expert keeps waiting. The replanning phase is the
one thing it knows besides the present; it is the same for every history, like the clock a
chunked policy runs on. Choices of *which* way to go are drawn where they arise.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from taskanchor_sim.env import TaskEnv
from taskanchor_sim.experts.present_only_policies import POLICIES
from taskanchor_sim.experts.present_only_skills import Decision, PresentPolicy
from taskanchor_sim.experts.present_only_view import PresentView

REPLANNING = 10  # steps between replanning frames: the 20/10/10 protocol
_DRAW_STREAM = 11  # separates the branch draws from the episode's own seed stream


class PresentOnlyExpert:
    """Runs a present-only policy: draws at its decisions, nothing else carried between steps."""

    def __init__(self, env: TaskEnv, policy: PresentPolicy, seed: int) -> None:
        self._view = PresentView(env)
        self._policy = policy
        self._seed = seed
        self.reset()

    def reset(self) -> None:
        """Restart the draws and the replanning clock (after `env.reset()`, or to take over)."""
        self._rng = np.random.default_rng([self._seed, _DRAW_STREAM])
        self._steps = 0

    @property
    def decision_label(self) -> str | None:
        """The aliased moment the present shows (e.g. "block on the centre pad"), or None."""
        plan = self._policy(self._view)
        return plan.label if isinstance(plan, Decision) else None

    @property
    def at_decision_point(self) -> bool:
        return self.decision_label is not None

    def act(self) -> np.ndarray:
        """The next action `[x, y, z, yaw, grip]` (float32)."""
        plan = self._policy(self._view)
        replanning_frame = self._steps % REPLANNING == 0
        self._steps += 1
        if not isinstance(plan, Decision):
            return plan
        if plan.wait is not None and not replanning_frame:
            return plan.wait
        weights = np.array([branch.weight for branch in plan.branches])
        index = self._rng.choice(len(weights), p=weights / weights.sum())
        return plan.branches[index].action


def make_present_only_expert(env: gym.Env, seed: int) -> PresentOnlyExpert:
    """The present-only expert for `env`'s task, drawing from a stream seeded by `seed`."""
    task_env = env.unwrapped
    if not isinstance(task_env, TaskEnv):
        raise TypeError(f"not a taskanchor environment: {type(task_env).__name__}")
    return PresentOnlyExpert(task_env, POLICIES[task_env.task.name], seed)
