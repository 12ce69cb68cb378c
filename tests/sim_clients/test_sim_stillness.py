"""Stillness thresholds lie in the band the scripted expert's own motion allows.

For every rule that asks for stillness, `measure` records, where the rule applies, S (the
largest motion while the expert holds still) and M (the smallest motion while it moves, as the
rule sees it: LiftThreeTimes' rest looks at 20 steps in a row, so there M is the smallest
largest step of any 20 in a row that end while the expert is still moving; 20 that end in its
final rest start with the short step that arrives there, and rightly count). A threshold must
pass every still step with a wide margin (at least `STILL_MARGIN` S: a policy imitating the
expert is never bit-exact) and fail every moving one (below M). docs/benchmark-rules.md gives
the band measured on 200 training seeds with this same code.
"""

from __future__ import annotations

from collections import defaultdict, deque
from collections.abc import Iterable

import gymnasium as gym
import numpy as np
import pytest

from taskanchor_sim import gripper
from taskanchor_sim.experts import make_expert
from taskanchor_sim.tasks import TASKS, checkout, cued_matching, lift_three_times, observe_and_pick

STILL_MARGIN = 1000.0
SEEDS = range(3)
HOLD_STEPS = {
    "ObserveAndPick": observe_and_pick.HOLD_STEPS,
    "CuedMatching": cued_matching.HOLD_STEPS,
}

# rule -> (task, threshold, what S is measured on, what M is measured on). A box that moves
# during the flash moves as it does when the expert carries it away from the reader.
RULES = {
    "rest": ("LiftThreeTimes", lift_three_times.STILL, "rest", "rest"),
    "ObserveAndPick hold": ("ObserveAndPick", observe_and_pick.HOLD_STILL, "hold", "hold"),
    "CuedMatching hold": ("CuedMatching", cued_matching.HOLD_STILL, "hold", "hold"),
    "steady at the reader": ("Checkout", checkout.STEADY, "box at the reader", "box at the reader"),
    "still during the flash": ("Checkout", checkout.FLASH_STILL, "flash", "box at the reader"),
}

Motion = dict[str, dict[str, list[float]]]  # what -> {"still": [...], "moving": [...]}


def _rest(env, still: bool, last_pose: np.ndarray, window: deque, motion: Motion) -> None:
    """LiftThreeTimes: the gripper's steps where a rest is counted (empty, open, up)."""
    pose = env.gripper.pose
    if not (
        env.gripper.held is None
        and env.gripper.opening > 0.07
        and pose[2] >= lift_three_times.REST_MIN_Z
    ):
        window.clear()  # the streak would restart
        return
    step = float(np.abs(pose - last_pose).max())
    if still:
        motion["rest"]["still"].append(step)
    window.append((step, still))
    if len(window) == lift_three_times.REST_STEPS and not still:
        motion["rest"]["moving"].append(max(m for m, _ in window))


def _hold(env, motion: Motion) -> None:
    """ObserveAndPick, CuedMatching: the drift from home during the hold, and one step after."""
    drift = float(np.linalg.norm(env.gripper.pose[:3] - gripper.HOME[:3]))
    hold_steps = HOLD_STEPS[env.task.name]
    if env.t <= hold_steps:
        motion["hold"]["still"].append(drift)
    elif env.t == hold_steps + 1:
        motion["hold"]["moving"].append(drift)


def _box(env, still: bool, last_box: np.ndarray, anchor: np.ndarray | None, motion: Motion):
    """Checkout: the held box's step near the reader, and its drift during the flash."""
    box = env.body_pos("box")
    near = float(np.linalg.norm(box - env.scan_point())) < checkout.SCAN_REACH
    if env.gripper.held == "box" and near:
        step = float(np.linalg.norm(box - last_box))
        motion["box at the reader"]["still" if still else "moving"].append(step)
    if not env.flashing:
        return None
    anchor = box if anchor is None else anchor
    motion["flash"]["still"].append(float(np.linalg.norm(box - anchor)))
    return anchor


def measure(task: str, seeds: Iterable[int]) -> Motion:
    """The scripted expert's motion on `seeds` of `task`, where each of its rules applies."""
    motion: Motion = defaultdict(lambda: defaultdict(list))
    env = gym.make(TASKS[task].env_id).unwrapped
    for seed in seeds:
        env.reset(seed=seed)
        expert = make_expert(env)
        expert.reset()
        last_pose, last_box, anchor = env.gripper.pose, None, None
        if task == "Checkout":
            last_box = env.body_pos("box")
        window: deque = deque(maxlen=lift_three_times.REST_STEPS)
        for _ in range(TASKS[task].horizon):
            action = expert.act()
            still = expert.holding_still
            *_, terminated, truncated, info = env.step(action)
            if task == "LiftThreeTimes":
                _rest(env, still, last_pose, window, motion)
            elif task in HOLD_STEPS:
                _hold(env, motion)
            elif task == "Checkout":
                anchor = _box(env, still, last_box, anchor, motion)
                last_box = env.body_pos("box")
            last_pose = env.gripper.pose
            if terminated or truncated:
                break
        assert info["success"], f"{task} seed {seed}: {info['failure']}"
    env.close()
    return motion


@pytest.fixture(scope="module")
def measured() -> dict[str, Motion]:
    return {task: measure(task, SEEDS) for task in sorted({rule[0] for rule in RULES.values()})}


@pytest.mark.parametrize("rule", list(RULES))
def test_threshold_passes_the_experts_stillness_and_fails_its_motion(rule, measured):
    task, threshold, still_on, moving_on = RULES[rule]
    still = max(measured[task][still_on]["still"])
    moving = min(measured[task][moving_on]["moving"])
    assert STILL_MARGIN * still <= threshold, f"{rule}: S = {still:.2e}"
    assert threshold < moving, f"{rule}: M = {moving:.2e}"
