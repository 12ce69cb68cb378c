"""Handover episodes: another policy drives first, then the expert takes over and records."""

from __future__ import annotations

import numpy as np
import pytest

from taskanchor_sim import gripper
from taskanchor_sim.experts import make_expert
from taskanchor_sim.rollout import make_env, run_expert_episode, run_handover_episode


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


@pytest.mark.parametrize("task", ["PutBackBlock", "LiftThreeTimes"])
def test_after_an_expert_drove_the_frames_are_the_expert_episode_from_the_handover(task):
    env = make_env(task)
    plain = run_expert_episode(task, seed=3, env=env)
    handed = run_handover_episode(task, 3, _expert_as_policy(env), handover=45, env=env)
    assert handed.result.success and handed.result.steps == plain.result.steps
    assert len(handed.frames) == len(plain.frames) - 45
    for ours, theirs in zip(handed.frames, plain.frames[45:], strict=True):
        np.testing.assert_array_equal(ours["action"], theirs["action"])
        assert ours["milestone"] == theirs["milestone"]
        assert ours["on_plan"] and theirs["on_plan"]  # the expert executed its own labels


def test_the_expert_recovers_from_where_a_wandering_policy_left_the_gripper():
    far = np.append(gripper.HOME + np.array([0.15, 0.1, 0.0, 0.0]), 0.0).astype(np.float32)
    calls = []

    def wander(observation):
        calls.append(observation["state"])
        return np.repeat(far[None], 10, axis=0)

    episode = run_handover_episode("PutBackBlock", 5, wander, handover=30)
    assert len(calls) == 3  # one chunk of 10 actions per call
    assert episode.result.success, episode.result
    assert len(episode.frames) == episode.result.steps - 30
    start = episode.frames[0]["state"][:2]
    assert np.linalg.norm(start - gripper.HOME[:2]) > 0.1  # the expert starts from the detour
    assert episode.frames[0]["milestone"] == 0


def test_from_start_the_policys_own_steps_carry_the_experts_labels():
    """DAgger: the frames the wandering policy drove are written too, each labelled with the
    expert's action there, and the progress labels are the task's true ones."""
    far = np.append(gripper.HOME + np.array([0.15, 0.1, 0.0, 0.0]), 0.0).astype(np.float32)

    def wander(observation):
        return np.repeat(far[None], 10, axis=0)

    episode = run_handover_episode("PutBackBlock", 5, wander, handover=30, from_start=True)
    assert episode.result.success and len(episode.frames) == episode.result.steps
    driven = episode.frames[:30]
    assert all(f["milestone"] == 0 for f in driven)  # the wandering made no progress
    # each label is the expert's own step, not the detour the policy executed
    assert all(np.linalg.norm(f["action"][:3] - far[:3]) > 0.01 for f in driven)
    # so the policy's steps are off the expert's plan, the expert's own steps on it
    assert [f["on_plan"] for f in episode.frames] == [False] * 30 + [True] * (
        len(episode.frames) - 30
    )


def test_a_negative_handover_is_refused():
    with pytest.raises(ValueError, match="handover"):
        run_handover_episode("PutBackBlock", 0, lambda obs: np.zeros((1, 5)), handover=-1)
