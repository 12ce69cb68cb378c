"""`taskanchor-sim record --driver policy`: a checkpoint drives whole episodes, the scripted expert
labels every frame (DAgger-style data), every episode is written."""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json

import numpy as np
import pytest
from support.tiny_policy import save_tiny_checkpoint

from taskanchor_data import LeRobotDataset
from taskanchor_sim.cli import main
from taskanchor_sim.experts import make_expert
from taskanchor_sim.rollout import make_env, run_expert_episode
from taskanchor_sim.tasks import TASKS

TASK = "LiftThreeTimes"  # the tiny random policy never finishes it: whole 400-step episodes
SIZE = 32  # the tiny checkpoint's cameras, and so the env's


def _argv(checkpoint, out, *extra):
    argv = ["record", "--driver", "policy", "--checkpoint", str(checkpoint), "--task", TASK]
    return [*argv, "--episodes", "2", "--threads", "1", "--out", str(out), *extra]


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    return save_tiny_checkpoint(
        tmp_path_factory.mktemp("tiny") / "ck", image_size=SIZE, horizon=8, replanning=4
    )


@pytest.fixture(scope="module")
def recorded(checkpoint, tmp_path_factory):
    """Two episodes the tiny policy drove with the true coordinate; (dataset folder, stderr)."""
    out = tmp_path_factory.mktemp("dagger") / "ds"
    stderr = io.StringIO()
    with contextlib.redirect_stderr(stderr):
        assert main(_argv(checkpoint, out, "--coordinate", "truth")) == 0
    return out, stderr.getvalue()


def test_the_policys_episodes_are_written_whole_with_the_experts_labels(recorded):
    out, stderr = recorded
    dataset = LeRobotDataset(out)
    spec = TASKS[TASK]
    assert dataset.num_episodes == 2  # failures too: every episode is written
    assert dataset.tasks == [spec.instruction]
    for seed, episode in enumerate(dataset.episodes(progress=False)):
        assert episode.success is False  # random weights: the policy fails, and it is said
        assert episode.num_frames == spec.horizon  # from the first step to the horizon
        assert episode.num_milestones == spec.num_milestones
        np.testing.assert_allclose(
            episode.coordinate, episode.milestone / spec.num_milestones, atol=1e-6
        )
        assert episode.action.shape == (episode.num_frames, 5)
        assert episode.state.shape == (episode.num_frames, 5)
        assert episode.images["main"].shape == (episode.num_frames, SIZE, SIZE, 3)
        assert not episode.on_plan.any()  # the policy drove every step, off the expert's plan
        # at the first step the state is the seed's: the label is the expert's own first action
        first = run_expert_episode(TASK, seed, image_size=SIZE).frames[0]["action"]
        np.testing.assert_allclose(episode.action[0], first, atol=1e-6)
    assert "the policy succeeded in 0 of 2 episodes (0%)" in stderr


def test_the_same_command_writes_the_same_episodes(recorded, checkpoint, tmp_path):
    again = tmp_path / "again"
    with contextlib.redirect_stderr(io.StringIO()):
        assert main(_argv(checkpoint, again, "--coordinate", "truth")) == 0
    first, second = LeRobotDataset(recorded[0]), LeRobotDataset(again)
    for i in range(2):
        a, b = first.episode(i), second.episode(i)
        assert np.array_equal(a.state, b.state)  # the policy took the same steps
        assert np.array_equal(a.action, b.action)  # and the expert gave the same labels
        assert np.array_equal(a.milestone, b.milestone)
        assert np.array_equal(a.images["main"], b.images["main"])


@pytest.mark.parametrize(("coordinate", "truth"), [("truth", True), ("own", False), (None, False)])
def test_the_prompts_coordinate_is_the_true_one_only_when_asked(
    checkpoint, tmp_path, monkeypatch, coordinate, truth
):
    """With `truth` every call carries m / M of the state it sees. The policy is called through,
    but an expert's action is executed (one per call), so that the milestones move."""
    import taskanchor.policy
    import taskanchor_sim.commands.record as record

    envs, calls, driver = [], [], []
    monkeypatch.setattr(record, "make_env", lambda *a: envs.append(make_env(*a)) or envs[-1])
    policy = taskanchor.policy.load_policy(checkpoint)
    act_batch = policy.act_batch

    def expert_driven(inputs, prompt_coordinates=None):
        calls.append(prompt_coordinates)
        (out,) = act_batch(inputs, prompt_coordinates=prompt_coordinates)
        if not driver:  # after the episode's reset
            driver.append(make_expert(envs[0]))
            driver[0].reset()
        return [dataclasses.replace(out, actions=driver[0].act()[None])]

    monkeypatch.setattr(policy, "act_batch", expert_driven, raising=False)
    monkeypatch.setattr(taskanchor.policy, "load_policy", lambda *args, **kwargs: policy)
    out = tmp_path / "ds"
    argv = _argv(checkpoint, out, *([] if coordinate is None else ["--coordinate", coordinate]))
    argv[argv.index("--episodes") + 1] = "1"
    with contextlib.redirect_stderr(io.StringIO()):
        assert main(argv) == 0
    episode = LeRobotDataset(out).episode(0)
    assert episode.success and len(calls) == episode.num_frames  # one action a call
    if truth:
        assert all(len(c) == 1 for c in calls)
        np.testing.assert_allclose([c[0] for c in calls], episode.coordinate, atol=1e-6)
        assert len(set(episode.milestone)) == TASKS[TASK].num_milestones  # all of them
    else:
        assert calls == [None] * len(calls)


def test_the_envs_milestone_is_the_one_its_info_reports():
    """What `--coordinate truth` reads of the state the policy sees: `TaskEnv.milestone`."""
    env = make_env(TASK, SIZE)
    _, info = env.reset(seed=0)
    expert = make_expert(env)
    expert.reset()
    seen = set()
    for _ in range(TASKS[TASK].horizon):
        assert env.milestone == info["milestone"]
        seen.add(env.milestone)
        _, _, terminated, truncated, info = env.step(expert.act())
        if terminated or truncated:
            break
    assert seen == set(range(TASKS[TASK].num_milestones))  # it moved through every milestone


def test_a_policy_of_the_motion_state_records_it_without_being_told(tmp_path):
    checkpoint = save_tiny_checkpoint(tmp_path / "ck", 10, image_size=SIZE, horizon=8, replanning=4)
    out = tmp_path / "ds"
    argv = _argv(checkpoint, out)
    argv[argv.index("--episodes") + 1] = "1"
    with contextlib.redirect_stderr(io.StringIO()):
        assert main(argv) == 0
    state = json.loads((out / "meta" / "info.json").read_text())["features"]["observation.state"]
    assert state["shape"] == [10] and state["names"][5:] == [
        "d_x",
        "d_y",
        "d_z",
        "d_yaw",
        "d_opening",
    ]
    with pytest.raises(SystemExit, match=r"takes a state of 10 values \(pose\+motion\)"):
        main([*_argv(checkpoint, tmp_path / "x"), "--proprioception", "pose"])
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--driver", "policy"], "--driver policy needs --checkpoint"),
        (["--checkpoint", "CK"], "--checkpoint is an option of --driver policy"),
        (["--coordinate", "truth"], "--coordinate is an option of --driver policy"),
        (["--execute", "2"], "--execute is an option of --driver policy"),
        (["--threads", "1"], "--threads is an option of --driver policy"),
        (["--driver", "policy", "--checkpoint", "CK", "--misses", "0.5"], "--misses is an option"),
        (["--driver", "policy", "--checkpoint", "CK", "--action-noise", "0.01"], "--action-noise"),
        (["--driver", "policy", "--checkpoint", "CK", "--workers", "2"], "--workers must be 1"),
        (["--driver", "policy", "--checkpoint", "MISSING"], "cannot load checkpoint"),
        (["--driver", "policy", "--checkpoint", "CK", "--image-size", "96"], "sees 32 x 32"),
        (["--driver", "policy", "--checkpoint", "CK", "--execute", "9"], "chunks of 8 actions"),
        (
            ["--driver", "policy", "--checkpoint", "CK", "--proprioception", "pose+motion"],
            r"takes a state of 5 values \(pose\)",
        ),
    ],
)
def test_options_that_do_not_go_together_are_refused(checkpoint, tmp_path, extra, message):
    paths = {"CK": str(checkpoint), "MISSING": str(tmp_path / "none")}
    extra = [paths.get(arg, arg) for arg in extra]
    argv = ["record", "--task", TASK, "--episodes", "1", "--out", str(tmp_path / "x"), *extra]
    with pytest.raises(SystemExit, match=message):
        main(argv)
    assert not (tmp_path / "x").exists()
