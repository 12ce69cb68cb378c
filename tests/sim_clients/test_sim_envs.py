"""The environments: registration, spaces, determinism, the action contract, the registry."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from taskanchor_sim import gripper
from taskanchor_sim.experts import make_expert
from taskanchor_sim.tasks import EVAL_SEED_START, TASKS, TaskSpec

# TASKS.md: the milestone count of every task.
MILESTONES = {
    "PutBackBlock": 6,
    "RearrangeBlocks": 5,
    "SwapBlocks": 4,
    "ObserveAndPick": 3,
    "SwapT": 4,
    "LiftThreeTimes": 4,
    "CuedMatching": 4,
    "Checkout": 5,
}


def test_registry_matches_the_suite():
    assert {name: spec.num_milestones for name, spec in TASKS.items()} == MILESTONES
    for name, spec in TASKS.items():
        assert spec.env_id == f"taskanchor/{name}-v0"
        assert len(spec.stage_names) == spec.num_milestones
        assert spec.env_id in gym.registry
    assert EVAL_SEED_START == 10_000


def test_task_spec_rejects_inconsistent_fields():
    with pytest.raises(ValueError, match="horizon"):
        TaskSpec("Bad", 0, ("a", "b"), "do it", 1, "none")
    with pytest.raises(ValueError, match="num_hidden"):
        TaskSpec("Bad", 10, ("a", "b"), "do it", 0, "none")


@pytest.mark.parametrize("task", list(TASKS))
def test_make_reset_and_step(task):
    env = gym.make(TASKS[task].env_id, image_size=96)
    obs, info = env.reset(seed=0)
    assert obs["images"]["main"].shape == (96, 96, 3)
    assert obs["images"]["wrist"].shape == (96, 96, 3)
    assert obs["images"]["main"].dtype == np.uint8
    assert obs["state"].shape == (5,) and obs["state"].dtype == np.float32
    assert obs in env.observation_space
    assert info["instruction"] == env.unwrapped.instruction == TASKS[task].instruction
    assert info["num_milestones"] == TASKS[task].num_milestones
    assert info["milestone"] == 0 and info["failure"] is None and not info["success"]
    np.testing.assert_allclose(obs["state"][:4], gripper.HOME, atol=1e-6)
    obs, _, terminated, truncated, info = env.step(np.append(gripper.HOME, 0.0))
    assert obs in env.observation_space
    assert not terminated and not truncated
    env.close()


def test_image_size_is_configurable():
    env = gym.make("taskanchor/PutBackBlock-v0", image_size=64)
    obs, _ = env.reset(seed=0)
    assert obs["images"]["main"].shape == (64, 64, 3)
    assert obs["images"]["wrist"].shape == (64, 64, 3)


@pytest.mark.parametrize("proprioception", ["pose", "pose+motion"])
def test_gymnasium_env_checker_passes(proprioception):
    env = gym.make("taskanchor/SwapT-v0", proprioception=proprioception)
    with pytest.warns(UserWarning, match="symmetric and normalized"):
        check_env(env.unwrapped, skip_render_check=True)


def _expert_trajectory(task: str, seed: int, steps: int) -> list[dict]:
    env = gym.make(TASKS[task].env_id)
    obs, _ = env.reset(seed=seed)
    expert = make_expert(env)
    expert.reset()
    observations = [obs]
    for _ in range(steps):
        obs, *_ = env.step(expert.act())
        observations.append(obs)
    env.close()
    return observations


@pytest.mark.parametrize("task", list(TASKS))
def test_same_seed_gives_bit_identical_observations(task):
    first = _expert_trajectory(task, seed=5, steps=30)
    second = _expert_trajectory(task, seed=5, steps=30)
    for a, b in zip(first, second, strict=True):
        np.testing.assert_array_equal(a["images"]["main"], b["images"]["main"])
        np.testing.assert_array_equal(a["images"]["wrist"], b["images"]["wrist"])
        np.testing.assert_array_equal(a["state"], b["state"])


def test_reset_replays_within_one_env():
    env = gym.make("taskanchor/RearrangeBlocks-v0")
    first, _ = env.reset(seed=11)
    env.step(np.array([0.2, 0.1, 0.05, 1.0, 1.0], np.float32))
    again, _ = env.reset(seed=11)
    np.testing.assert_array_equal(first["images"]["main"], again["images"]["main"])
    np.testing.assert_array_equal(first["state"], again["state"])


def _layout_key(env: gym.Env) -> tuple[float, ...]:
    return tuple(np.concatenate(list(env.unwrapped.layout.values())).round(9))


def test_hidden_option_forces_the_variable_and_keeps_the_layout():
    env = gym.make("taskanchor/PutBackBlock-v0")
    seen = set()
    for hidden in range(TASKS["PutBackBlock"].num_hidden):
        env.reset(seed=2, options={"hidden": hidden})
        assert env.unwrapped.hidden == hidden
        seen.add(_layout_key(env))
    assert len(seen) == 1
    with pytest.raises(ValueError, match="hidden must be in"):
        env.reset(seed=2, options={"hidden": 4})


def test_seeds_vary_the_episode():
    env = gym.make("taskanchor/PutBackBlock-v0")
    variants = set()
    for seed in range(40):
        env.reset(seed=seed)
        variants.add((env.unwrapped.hidden, *_layout_key(env)))
    assert len(variants) == 40


def test_each_step_moves_at_most_the_clamp():
    env = gym.make("taskanchor/PutBackBlock-v0")
    obs, _ = env.reset(seed=0)
    far = np.array([0.3, 0.3, 0.02, 3.0, 0.0], np.float32)
    for _ in range(3):
        before = obs["state"]
        obs, *_ = env.step(far)
        moved = float(np.linalg.norm(obs["state"][:3] - before[:3]))
        assert moved == pytest.approx(gripper.MAX_STEP_POS, abs=1e-6)
        assert abs(obs["state"][3] - before[3]) == pytest.approx(gripper.MAX_STEP_YAW, abs=1e-6)


def test_actions_outside_the_workspace_are_clipped():
    env = gym.make("taskanchor/PutBackBlock-v0")
    env.reset(seed=0)
    for _ in range(40):
        obs, *_ = env.step(np.array([5.0, -5.0, -1.0, 9.0, 2.0], np.float32))
    np.testing.assert_allclose(
        obs["state"][:4],
        [gripper.ACTION_HIGH[0], gripper.ACTION_LOW[1], gripper.ACTION_LOW[2], np.pi],
        atol=1e-6,
    )


def test_fingers_close_visibly_over_several_steps():
    env = gym.make("taskanchor/PutBackBlock-v0")
    obs, _ = env.reset(seed=0)
    closing = np.append(gripper.HOME, 1.0).astype(np.float32)
    openings = [float(obs["state"][4])]
    for _ in range(4):
        obs, *_ = env.step(closing)
        openings.append(float(obs["state"][4]))
    assert openings[0] == pytest.approx(gripper.OPEN_GAP, abs=1e-3)
    assert openings[0] > openings[1] + 0.02 > openings[2] + 0.04  # two visible steps
    assert openings[-1] == pytest.approx(gripper.OPEN_GAP - 2 * gripper.FINGER_TRAVEL, abs=2e-3)


def test_pose_and_motion_state_adds_the_last_steps_change():
    env = gym.make("taskanchor/LiftThreeTimes-v0", proprioception="pose+motion")
    obs, _ = env.reset(seed=0)
    assert obs["state"].shape == (10,) and not obs["state"][5:].any()  # no motion yet
    for target in ([0.05, -0.2, 0.18, 0.0, 0.0], [0.05, -0.2, 0.18, 0.0, 1.0]):
        before = obs["state"][:5]
        obs, *_ = env.step(np.array(target, np.float32))
        np.testing.assert_allclose(obs["state"][5:], obs["state"][:5] - before, atol=1e-7)
        assert env.observation_space["state"].contains(obs["state"])
    assert obs["state"][9] < 0  # the fingers closing show as motion of the opening
    np.testing.assert_allclose(env.reset(seed=0)[0]["state"][5:], 0.0)


def test_an_unknown_proprioception_is_refused():
    with pytest.raises(ValueError, match="proprioception must be one of"):
        gym.make("taskanchor/LiftThreeTimes-v0", proprioception="joints")
