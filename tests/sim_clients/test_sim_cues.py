"""Transient cues: long enough to be seen, and useless to a policy without memory.

A cue must stay visible for at least 20 consecutive control steps (so it lands on two
replanning frames at a 10-step cadence), and every replanning frame that still shows it must
come at least one executed chunk before the robot may move, so an open-loop chunk planned from
that frame cannot carry the answer past the hold. Checked at both execution lengths of
docs/method.md section 6: 10 steps (20/10/10) and 30 steps (30/30/30).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from taskanchor_sim import gripper
from taskanchor_sim.tasks import TASKS
from taskanchor_sim.tasks.cued_matching import HOLD_STEPS as CUED_HOLD
from taskanchor_sim.tasks.observe_and_pick import HOLD_STEPS as OBSERVE_HOLD

HOLD_STEPS = {"ObserveAndPick": OBSERVE_HOLD, "CuedMatching": CUED_HOLD}


def _held_frames(task: str, hidden: int, steps: int) -> list[np.ndarray]:
    env = gym.make(TASKS[task].env_id)
    obs, _ = env.reset(seed=1, options={"hidden": hidden})
    frames = [obs["images"]["main"]]
    hold = np.append(gripper.HOME, 0.0).astype(np.float32)
    for _ in range(steps):
        obs, _, terminated, _, info = env.step(hold)
        assert not terminated, info
        frames.append(obs["images"]["main"])
    return frames


@pytest.mark.parametrize("task", list(HOLD_STEPS))
def test_cue_is_visible_long_enough_and_ends_before_the_hold(task):
    hold = HOLD_STEPS[task]
    runs = [_held_frames(task, h, hold + 1) for h in range(TASKS[task].num_hidden)]
    revealing = [
        t for t in range(hold + 2) if any(not np.array_equal(runs[0][t], r[t]) for r in runs[1:])
    ]
    assert revealing, "the cue never shows"
    assert revealing == list(range(revealing[0], revealing[-1] + 1)), "the cue flickers"
    assert len(revealing) >= 20
    for execute in (10, 30):
        last_replanning_frame = max(t for t in revealing if t % execute == 0)
        assert last_replanning_frame + execute <= hold, (execute, last_replanning_frame)
