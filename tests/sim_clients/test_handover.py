"""Handover episodes: another policy drives first, then the expert takes over; the expert labels
every frame, and the handover is drawn from the episode's seed."""

from __future__ import annotations

import numpy as np
import pytest

from taskanchor_sim import gripper
from taskanchor_sim.experts import make_expert
from taskanchor_sim.rollout import (
    handover_step,
    make_env,
    run_expert_episode,
    run_handover_episode,
)

FAR = np.append(gripper.HOME + np.array([0.15, 0.1, 0.0, 0.0]), 0.0).astype(np.float32)


def _expert_as_policy(env):
    """A second expert on the same env, one action per call: the handover must be seamless."""
    driver = make_expert(env)
    started = False

    def policy(observation):
        nonlocal started
        if not started:
            driver.reset()
            started = True
        return driver.act()[None]

    return policy


def _wander(calls: list[np.ndarray]):
    """A policy that sends the gripper away from its task, ten actions a call."""

    def policy(observation):
        calls.append(observation["state"])
        return np.repeat(FAR[None], 10, axis=0)

    return policy


@pytest.mark.parametrize("task", ["PutBackBlock", "LiftThreeTimes"])
def test_after_an_expert_drove_the_frames_are_the_expert_episode(task):
    env = make_env(task)
    plain = run_expert_episode(task, seed=3, env=env)
    handed = run_handover_episode(task, 3, _expert_as_policy(env), handover=45, env=env)
    assert handed.result.success and handed.result.steps == plain.result.steps
    assert len(handed.frames) == len(plain.frames)
    for ours, theirs in zip(handed.frames, plain.frames, strict=True):
        np.testing.assert_array_equal(ours["action"], theirs["action"])
        assert ours["milestone"] == theirs["milestone"]
        assert ours["on_plan"] and theirs["on_plan"]  # the arm executed the expert's labels


def test_the_expert_recovers_from_where_a_wandering_policy_left_the_gripper():
    calls = []
    episode = run_handover_episode("PutBackBlock", 5, _wander(calls), handover=30)
    assert len(calls) == 3  # one chunk of 10 actions per call
    assert episode.result.success, episode.result
    assert len(episode.frames) == episode.result.steps  # every frame, from the first
    start = episode.frames[30]["state"][:2]
    assert np.linalg.norm(start - gripper.HOME[:2]) > 0.1  # the expert starts from the detour
    assert episode.frames[30]["milestone"] == 0


def test_the_policys_own_steps_carry_the_experts_labels():
    """DAgger: the frames the wandering policy drove are labelled with the expert's action
    there, and the progress labels are the task's true ones."""
    episode = run_handover_episode("PutBackBlock", 5, _wander([]), handover=30)
    driven = episode.frames[:30]
    assert all(f["milestone"] == 0 for f in driven)  # the wandering made no progress
    # each label is the expert's own step, not the detour the policy executed
    assert all(np.linalg.norm(f["action"][:3] - FAR[:3]) > 0.01 for f in driven)
    # so the policy's steps are off the expert's plan, the expert's own steps on it
    assert [f["on_plan"] for f in episode.frames] == [False] * 30 + [True] * (
        len(episode.frames) - 30
    )


def test_handover_steps_are_whole_chunks_drawn_from_the_seed():
    steps = [handover_step(seed, 4, 10) for seed in range(200)]
    assert set(steps) == {10, 20, 30, 40}
    assert steps == [handover_step(seed, 4, 10) for seed in range(200)]
    recorded = [10, 90, 20, 10, 100, 20, 80, 70]  # the datasets recorded before hand over there
    assert [handover_step(seed, 10, 10) for seed in range(20_000, 20_008)] == recorded


def test_a_negative_handover_or_no_call_before_it_is_refused():
    with pytest.raises(ValueError, match="handover"):
        run_handover_episode("PutBackBlock", 0, lambda obs: np.zeros((1, 5)), handover=-1)
    with pytest.raises(ValueError, match="max_calls must be >= 1"):
        handover_step(0, 0, 10)
