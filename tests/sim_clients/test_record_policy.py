"""`taskanchor-sim record --driver policy`: a checkpoint drives whole episodes, the scripted expert
labels every frame (DAgger-style data), every episode is written; with `--handover-calls` the
policy drives the first chunks only, the expert finishes, and the successes are written."""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import re
from collections import Counter

import numpy as np
import pytest
from support.tiny_policy import save_tiny_checkpoint

from taskanchor_data import LeRobotDataset
from taskanchor_sim.cli import main
from taskanchor_sim.experts import make_expert
from taskanchor_sim.rollout import handover_step, make_env, run_expert_episode
from taskanchor_sim.tasks import TASKS
from taskanchor_train.data import load_demos

TASK = "LiftThreeTimes"  # the tiny random policy never finishes it: whole 400-step episodes
SIZE = 32  # the tiny checkpoint's cameras, and so the env's
EXECUTE = 4  # the tiny checkpoint's execution horizon: actions run per call
CUED = ("ObserveAndPick", "CuedMatching")  # a cue shown from the first step: moving fails them


def _argv(checkpoint, out, *extra):
    argv = ["record", "--driver", "policy", "--checkpoint", str(checkpoint), "--task", TASK]
    return [*argv, "--episodes", "2", "--threads", "1", "--out", str(out), *extra]


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    return save_tiny_checkpoint(
        tmp_path_factory.mktemp("tiny") / "ck", image_size=SIZE, horizon=8, replanning=EXECUTE
    )


@pytest.fixture(scope="module")
def recorded(checkpoint, tmp_path_factory):
    """Two episodes the tiny policy drove with the true coordinate; (dataset folder, stderr)."""
    out = tmp_path_factory.mktemp("dagger") / "ds"
    stderr = io.StringIO()
    with contextlib.redirect_stderr(stderr):
        assert main(_argv(checkpoint, out, "--coordinate", "truth")) == 0
    return out, stderr.getvalue()


@pytest.fixture(scope="module")
def handed_over(checkpoint, tmp_path_factory):
    """Two episodes of every task, the tiny policy driving 1..3 calls, then the expert;
    (dataset folder, stderr)."""
    out = tmp_path_factory.mktemp("handover") / "ds"
    stderr = io.StringIO()
    with contextlib.redirect_stderr(stderr):
        assert main(_argv(checkpoint, out, "--task", "all", "--handover-calls", "3")) == 0
    return out, stderr.getvalue()


def _lifts(out):
    """The LiftThreeTimes episodes of a dataset, by seed (the expert completes both here)."""
    episodes = LeRobotDataset(out).episodes(progress=False)
    lifts = [e for e in episodes if e.task == TASKS[TASK].instruction]
    assert len(lifts) == 2
    return enumerate(lifts)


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


def test_worker_processes_write_the_episodes_one_process_writes(recorded, checkpoint, tmp_path):
    parallel = tmp_path / "parallel"
    with contextlib.redirect_stderr(io.StringIO()):  # --threads 1 over 2 workers: 1 each
        assert main(_argv(checkpoint, parallel, "--coordinate", "truth", "--workers", "2")) == 0
    first, second = LeRobotDataset(recorded[0]), LeRobotDataset(parallel)
    assert second.num_episodes == 2
    for i in range(2):
        a, b = first.episode(i), second.episode(i)
        assert np.array_equal(a.state, b.state)
        assert np.array_equal(a.action, b.action)
        assert np.array_equal(a.images["main"], b.images["main"])


def test_after_a_handover_only_the_episodes_that_succeeded_are_written(handed_over):
    out, stderr = handed_over
    episodes = list(LeRobotDataset(out).episodes(progress=False))
    assert all(episode.success for episode in episodes)
    said = {m[0]: int(m[1]) for m in re.findall(r"  (\w+): (\d+) of 2 episodes", stderr)}
    assert set(said) == set(TASKS) and 0 < sum(said.values()) < 2 * len(TASKS)
    written = Counter(episode.task for episode in episodes)
    assert written == {TASKS[name].instruction: n for name, n in said.items() if n}
    for name in CUED:  # the policy moved while the cue was shown: nothing left to recover
        assert f"{name}: 0 of 2 episodes (0%) succeeded; 2 failed, left out" in stderr
    assert f"wrote {len(episodes)} episodes" in stderr


def test_the_policy_drives_until_the_seeds_handover_then_the_expert(handed_over):
    spec = TASKS[TASK]
    for seed, episode in _lifts(handed_over[0]):
        handover = handover_step(seed, 3, EXECUTE)
        assert episode.on_plan.tolist() == [False] * handover + [True] * (
            episode.num_frames - handover
        )  # the policy's steps off the expert's plan, the expert's own on it
        # written from the first step, labelled by the expert there
        first = run_expert_episode(TASK, seed, image_size=SIZE).frames[0]["action"]
        np.testing.assert_allclose(episode.action[0], first, atol=1e-6)
        assert set(episode.milestone) == set(range(spec.num_milestones))  # the true progress
        np.testing.assert_allclose(
            episode.coordinate, episode.milestone / spec.num_milestones, atol=1e-6
        )
    assert handover_step(0, 3, EXECUTE) != handover_step(1, 3, EXECUTE)  # two seeds, two steps


def test_training_learns_actions_only_from_the_chunks_after_the_handover(handed_over):
    """Stage 1 reads the dataset; the action loss skips every chunk holding a policy's step."""
    out = handed_over[0]
    data = load_demos(out, ("main", "wrist"), horizon=8, frame_stride=1, progress=False)
    assert data.num_episodes == LeRobotDataset(out).num_episodes
    index = {t: i for i, t in enumerate(data.instructions)}
    lifts = np.flatnonzero(data.episode_task == index[TASKS[TASK].instruction])
    for (seed, episode), e in zip(_lifts(out), lifts, strict=True):
        frames = np.arange(data.offsets[e], data.offsets[e + 1])
        learnt = np.arange(handover_step(seed, 3, EXECUTE), episode.num_frames)
        np.testing.assert_array_equal(data.planned(frames), learnt)


def test_a_handover_run_whose_every_episode_failed_writes_nothing(checkpoint, tmp_path):
    out = tmp_path / "ds"
    argv = _argv(checkpoint, out, "--task", CUED[0], "--handover-calls", "1")
    with pytest.raises(SystemExit, match="every episode failed, so none was written"):
        main(argv)
    assert not (out / "meta" / "info.json").exists()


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
        (["--handover-calls", "2"], "--handover-calls is an option of --driver policy"),
        (["--driver", "policy", "--checkpoint", "CK", "--task", "Juggle"], "unknown task 'Juggle'"),
        (["--driver", "policy", "--checkpoint", "CK", "--misses", "0.5"], "--misses is an option"),
        (["--driver", "policy", "--checkpoint", "CK", "--action-noise", "0.01"], "--action-noise"),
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


def test_a_handover_before_any_call_is_a_usage_error(tmp_path, capsys):
    argv = ["record", "--driver", "policy", "--checkpoint", "default", "--task", TASK]
    argv += ["--episodes", "1", "--handover-calls", "0", "--out", str(tmp_path / "x")]
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    assert "--handover-calls: must be >= 1, got 0" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
