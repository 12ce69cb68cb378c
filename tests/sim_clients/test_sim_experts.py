"""The scripted experts, the rollout frames they produce, and the tasks' guard rules."""

from __future__ import annotations

import itertools

import gymnasium as gym
import numpy as np
import pytest

from taskanchor_sim import gripper
from taskanchor_sim.experts import make_expert
from taskanchor_sim.rollout import make_env, run_expert_episode
from taskanchor_sim.tasks import EVAL_SEED_START, TASKS

FRAME_KEYS = {
    "images",
    "state",
    "action",
    "milestone",
    "num_milestones",
    "coordinate",
    "success",
    "objects",
}


@pytest.mark.parametrize("seed", [0, 1, EVAL_SEED_START])
@pytest.mark.parametrize("task", list(TASKS))
def test_expert_solves_the_task(task, seed):
    episode = run_expert_episode(task, seed)
    result = episode.result
    assert result.success, result
    assert result.goal_reached
    assert result.stages_completed == TASKS[task].num_milestones
    assert result.failure is None
    assert result.steps == len(episode.frames) < TASKS[task].horizon


def test_frames_carry_labels_for_training():
    episode = run_expert_episode("PutBackBlock", seed=4)
    milestones = [f["milestone"] for f in episode.frames]
    assert set(episode.frames[0]) == FRAME_KEYS
    assert milestones[0] == 0 and milestones[-1] == TASKS["PutBackBlock"].num_milestones - 1
    assert all(b - a in (0, 1) for a, b in itertools.pairwise(milestones))
    for frame in episode.frames:
        assert frame["coordinate"] == frame["milestone"] / frame["num_milestones"]
        assert frame["action"].shape == (5,) and frame["action"].dtype == np.float32
        assert frame["images"]["main"].shape == (96, 96, 3)
        assert not frame["success"]


@pytest.mark.parametrize("task", ["PutBackBlock", "Checkout", "LiftThreeTimes"])
def test_expert_recovers_from_action_noise(task):
    clean = run_expert_episode(task, seed=6)
    noisy = run_expert_episode(task, seed=6, action_noise=0.01)
    assert noisy.result.success, noisy.result
    states_clean = np.stack([f["state"] for f in clean.frames[:10]])
    states_noisy = np.stack([f["state"] for f in noisy.frames[:10]])
    assert not np.allclose(states_clean, states_noisy)
    again = run_expert_episode(task, seed=6, action_noise=0.01)
    np.testing.assert_array_equal(
        np.stack([f["action"] for f in noisy.frames]), np.stack([f["action"] for f in again.frames])
    )


def test_one_env_can_be_reused_across_episodes():
    env = make_env("ObserveAndPick")
    results = [run_expert_episode("ObserveAndPick", s, env=env).result for s in range(3)]
    assert all(r.success for r in results)
    with pytest.raises(ValueError, match="env is for"):
        run_expert_episode("Checkout", 0, env=env)


def _follow_expert_until(env, expert, condition, limit=300):
    info = {}
    for _ in range(limit):
        if condition():
            return info
        _, _, terminated, truncated, info = env.step(expert.act())
        assert not (terminated or truncated)
    raise AssertionError("condition never met")


def _hold(env, pose, grip, steps):
    info = {}
    for _ in range(steps):
        _, _, terminated, _, info = env.step(np.append(pose, grip).astype(np.float32))
        if terminated:
            break
    return info


def test_moving_during_the_cue_fails():
    env = gym.make("taskanchor/ObserveAndPick-v0")
    env.reset(seed=0)
    info = _hold(env, gripper.HOME + np.array([0.0, 0.1, 0.0, 0.0]), 0.0, 3)
    assert info["failure"] == "moved while the cue was shown"


def test_picking_the_wrong_candidate_fails():
    env = gym.make("taskanchor/ObserveAndPick-v0")
    env.reset(seed=0, options={"hidden": 0})
    env.unwrapped.hidden = 1  # the expert now fetches candidate 1; the task still wants 0
    expert = make_expert(env)
    expert.reset()
    env.unwrapped.hidden = 0
    for _ in range(100):
        _, _, terminated, _, info = env.step(expert.act())
        if terminated:
            break
    assert info["failure"] == "picked the wrong object"


def test_resting_before_the_third_lift_fails():
    env = gym.make("taskanchor/LiftThreeTimes-v0")
    env.reset(seed=0)
    info = _hold(env, gripper.HOME, 0.0, 25)
    assert info["failure"] == "stopped after 0 lift(s)"


def test_pressing_twice_fails():
    env = gym.make("taskanchor/PutBackBlock-v0")
    env.reset(seed=0)
    expert = make_expert(env)
    expert.reset()
    _follow_expert_until(env, expert, lambda: expert.decision_label == "after press")
    button = env.unwrapped.body_pos("button")
    above = np.array([button[0], button[1], 0.10, 0.0])
    pressed = np.array([button[0], button[1], 0.045, 0.0])
    info = _hold(env, above, 1.0, 12)
    assert info["failure"] is None
    info = _hold(env, pressed, 1.0, 3)
    assert info["failure"] == "pressed the button more than once"


def test_pressing_before_the_swap_fails():
    env = gym.make("taskanchor/SwapBlocks-v0")
    env.reset(seed=0)
    button = env.unwrapped.body_pos("button")
    _hold(env, np.array([button[0], button[1], 0.10, 0.0]), 1.0, 12)
    info = _hold(env, np.array([button[0], button[1], 0.045, 0.0]), 1.0, 3)
    assert info["failure"] == "pressed the button before the blocks were swapped"


def test_stopping_at_the_decision_point_in_swap_blocks_is_what_the_witness_needs():
    env = gym.make("taskanchor/SwapBlocks-v0")
    env.reset(seed=0)
    expert = make_expert(env)
    expert.reset()
    assert expert.decision_label == "start"
    labels = []
    for _ in range(TASKS["SwapBlocks"].horizon):
        if expert.at_decision_point:
            labels.append(expert.decision_label)
        _, _, terminated, _, _ = env.step(expert.act())
        if terminated:
            break
    assert labels == ["start", "after move 1", "after move 2", "after move 3"]
