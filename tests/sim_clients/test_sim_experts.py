"""The scripted experts, the rollout frames they produce, and the tasks' guard rules."""

from __future__ import annotations

import itertools

import gymnasium as gym
import numpy as np
import pytest

from taskanchor_sim import gripper
from taskanchor_sim.experts import make_expert
from taskanchor_sim.experts.lift_three_times import BLIND_OFFSET
from taskanchor_sim.experts.program import ARRIVE_POS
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
    "on_plan",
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
        assert frame["on_plan"] is True  # the expert executed its own action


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


def _executed(task, seed, expert):
    """The actions `expert` executes in the episode of `seed`, replayed on a fresh env."""
    env = make_env(task)
    env.reset(seed=seed)
    executor = expert(env)
    executor.reset()
    actions = []
    for _ in range(TASKS[task].horizon):
        actions.append(executor.act())
        _, _, terminated, truncated, _ = env.step(actions[-1])
        if terminated or truncated:
            return np.stack(actions)
    raise AssertionError("the episode never ended")


def _runs(flags):
    """The index runs where `flags` holds, as lists of frame indices."""
    where = np.flatnonzero(flags)
    return [list(r) for r in np.split(where, np.flatnonzero(np.diff(where) > 1) + 1) if len(r)]


@pytest.mark.parametrize("seed", [0, 7])
def test_misses_lead_every_lift_with_a_blind_lift_the_clean_expert_labels(seed):
    task = "LiftThreeTimes"
    episode = run_expert_episode(task, seed, misses=1.0)
    assert episode.result.success, episode.result
    on_plan = np.array([f["on_plan"] for f in episode.frames])
    labels = np.stack([f["action"] for f in episode.frames])
    executed = _executed(task, seed, lambda env: make_expert(env, misses=1.0, seed=seed))
    assert len(executed) == len(labels)
    np.testing.assert_array_equal(labels[on_plan], executed[on_plan])
    assert not np.all(labels[~on_plan] == executed[~on_plan], axis=1).any()
    off = _runs(~on_plan)
    assert len(off) == 3  # one blind lift before each of the three lifts
    state = np.stack([f["state"] for f in episode.frames])
    block = np.stack([f["objects"][:3] for f in episode.frames]) + state[:, :3]  # slot 0: block
    for run in off:
        low = run[int(np.argmin(state[run, 2]))]  # the bottom of the blind lift
        assert state[low, 2] < block[low, 2] + 0.01  # down at the block's grasp height
        beside = float(np.linalg.norm(state[low, :2] - block[low, :2]))
        assert BLIND_OFFSET[0] - ARRIVE_POS <= beside <= BLIND_OFFSET[1] + ARRIVE_POS
        # the block never left its pad, so no lift was counted
        np.testing.assert_allclose(block[run], block[run[0]][None].repeat(len(run), 0), atol=1e-4)
        assert len({episode.frames[t]["milestone"] for t in run}) == 1
    # the arm is beside the block at the block's height only in blind lifts
    near = np.linalg.norm(state[:, :2] - block[:, :2], axis=1)
    beside = (state[:, 2] < block[:, 2] + 0.01) & (near > 0.03)
    assert beside.sum() >= 3 and not on_plan[beside].any()


@pytest.mark.parametrize("seed", [0, EVAL_SEED_START])
def test_every_lift_keeps_the_block_up_long_enough_for_a_memory_frame_every_4_steps(seed):
    episode = run_expert_episode("LiftThreeTimes", seed)
    state = np.stack([f["state"] for f in episode.frames])
    block_z = np.stack([f["objects"][2] for f in episode.frames]) + state[:, 2]  # slot 0: block
    ups = _runs(block_z - block_z[0] > 0.04)  # the task's "lowered" threshold
    assert len(ups) == 3 and all(len(up) >= 8 for up in ups), [len(up) for up in ups]


def test_without_misses_every_frame_is_on_plan_and_the_episode_unchanged():
    env = make_env("LiftThreeTimes")
    plain = run_expert_episode("LiftThreeTimes", 2, env=env)
    unmissed = run_expert_episode("LiftThreeTimes", 2, env=env, misses=0.0)
    assert all(f["on_plan"] for f in plain.frames)
    executed = _executed("LiftThreeTimes", 2, lambda env: make_expert(env, misses=0.0, seed=9))
    for ours, theirs, action in zip(plain.frames, unmissed.frames, executed, strict=True):
        np.testing.assert_array_equal(ours["action"], theirs["action"])
        np.testing.assert_array_equal(ours["action"], action)
        assert theirs["on_plan"]


def test_misses_are_refused_where_the_expert_makes_none_or_with_action_noise():
    with pytest.raises(ValueError, match=r"PutBackBlock expert makes no misses.*LiftThreeTimes"):
        run_expert_episode("PutBackBlock", 0, misses=0.5)
    with pytest.raises(ValueError, match=r"PutBackBlock expert makes no misses"):
        make_expert(make_env("PutBackBlock"), misses=0.5)
    with pytest.raises(ValueError, match="one or the other"):
        run_expert_episode("LiftThreeTimes", 0, action_noise=0.01, misses=0.5)
    with pytest.raises(ValueError, match=r"misses must lie in \[0, 1\]"):
        run_expert_episode("LiftThreeTimes", 0, misses=1.5)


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
