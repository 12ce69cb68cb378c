"""Stillness thresholds lie in the band the scripted expert's own motion allows.

For every rule that asks for stillness, `measure` records, where the rule applies, S (the
largest motion while the expert holds still) and M (the smallest motion while it moves, as the
rule sees it: LiftThreeTimes' rest looks at where the gripper stays over 20 steps in a row, so
there M is the smallest drift from its first point of any 20 in a row that end while the expert
is still moving; 20 that end in its final rest start where the step that arrives there began,
and rightly count). A threshold must pass every still step with a wide margin (at least
`STILL_MARGIN` S: a policy imitating the expert is never bit-exact) and fail every moving one
(below M). docs/benchmark-rules.md gives the band measured on 200 training seeds with this same
code.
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
    "rest": ("LiftThreeTimes", lift_three_times.REST_RADIUS, "rest", "rest"),
    "ObserveAndPick hold": ("ObserveAndPick", observe_and_pick.HOLD_STILL, "hold", "hold"),
    "CuedMatching hold": ("CuedMatching", cued_matching.HOLD_STILL, "hold", "hold"),
    "steady at the reader": ("Checkout", checkout.STEADY, "box at the reader", "box at the reader"),
    "still during the flash": ("Checkout", checkout.FLASH_STILL, "flash", "box at the reader"),
}

Motion = dict[str, dict[str, list[float]]]  # what -> {"still": [...], "moving": [...]}


def _rest(env, still: bool, window: deque, anchor, motion: Motion):
    """LiftThreeTimes: where the gripper stays on the steps a rest is counted (empty, open, up):
    the drift of each still step from where its still run began, and of each 20 steps in a row
    from their first point. Returns the still run's first point (None while moving)."""
    point = env.gripper.pose[:3]
    if not (
        env.gripper.held is None
        and env.gripper.opening > 0.07
        and point[2] >= lift_three_times.REST_MIN_Z
    ):
        window.clear()  # the run would restart
        return None
    window.append(point)
    if len(window) == lift_three_times.REST_STEPS + 1 and not still:  # 20 steps: 21 points
        motion["rest"]["moving"].append(max(float(np.linalg.norm(p - window[0])) for p in window))
    if not still:
        return None
    anchor = point if anchor is None else anchor
    motion["rest"]["still"].append(float(np.linalg.norm(point - anchor)))
    return anchor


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
        last_box, anchor, rest_anchor = None, None, None
        if task == "Checkout":
            last_box = env.body_pos("box")
        window: deque = deque(maxlen=lift_three_times.REST_STEPS + 1)
        for _ in range(TASKS[task].horizon):
            action = expert.act()
            still = expert.holding_still
            *_, terminated, truncated, info = env.step(action)
            if task == "LiftThreeTimes":
                rest_anchor = _rest(env, still, window, rest_anchor, motion)
            elif task in HOLD_STEPS:
                _hold(env, motion)
            elif task == "Checkout":
                anchor = _box(env, still, last_box, anchor, motion)
                last_box = env.body_pos("box")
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


def _steps_until_the_rest_ends_the_episode(offsets: np.ndarray) -> int | None:
    """LiftThreeTimes from the start, the open gripper sent to home + each offset in turn."""
    env = gym.make(TASKS["LiftThreeTimes"].env_id)
    env.reset(seed=0)
    for step, offset in enumerate(offsets, start=1):
        target = np.append(gripper.HOME + np.append(offset, 0.0), 0.0).astype(np.float32)
        *_, terminated, _, info = env.step(target)
        if terminated:
            assert info["failure"] == "stopped after 0 lift(s)"
            return step
    return None


def test_a_gripper_trembling_in_place_rests_and_one_creeping_away_does_not():
    rng = np.random.default_rng(0)
    trembling = rng.uniform(-0.003, 0.003, (40, 3))  # 3 mm around home, steps up to ~1 cm
    assert _steps_until_the_rest_ends_the_episode(trembling) == lift_three_times.REST_STEPS
    creeping = np.outer(np.arange(1, 41), [0.0, 0.0009, 0.0])  # 0.9 mm a step, steadily away
    assert _steps_until_the_rest_ends_the_episode(creeping) is None
