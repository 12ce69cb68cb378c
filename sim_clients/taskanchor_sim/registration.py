"""Registers every task with Gymnasium as `taskanchor/<Task>-v0`."""

from __future__ import annotations

import gymnasium as gym

from taskanchor_sim.tasks import ENVS


def register_all() -> None:
    for cls in ENVS.values():
        if cls.task.env_id not in gym.registry:
            # The env enforces its own horizon (truncated=True), so no TimeLimit wrapper.
            gym.register(id=cls.task.env_id, entry_point=cls, disable_env_checker=True)
