"""`taskanchor-sim eval --checkpoint`: the suite on a checkpoint in this process, written as the
remote evaluation writes it."""

from __future__ import annotations

import json

import pytest
from support.tiny_policy import save_tiny_checkpoint

from taskanchor_sim.cli import main


def test_a_checkpoint_is_evaluated_in_process(tmp_path, capsys):
    out = tmp_path / "eval"
    argv = ["eval", "--checkpoint", "default", "--task", "ObserveAndPick", "--episodes", "1"]
    argv += ["--out", str(out), "--video-episodes", "0", "--no-reference", "--no-plots"]
    assert main(argv) == 0
    results = json.loads((out / "results.json").read_text())
    assert results["tasks"]["ObserveAndPick"]["episodes"] == 1
    assert (results["run"]["checkpoint"], results["run"]["memory_path"]) == ("default", "serving")
    assert "wrote" in capsys.readouterr().out
    assert (out / "index.html").read_text().count('<tr class="episode">') == 1  # same report


def test_in_process_with_several_workers_is_refused(tmp_path, capsys):
    argv = ["eval", "--checkpoint", "default", "--workers", "2", "--out", str(tmp_path / "x")]
    assert main(argv) == 2
    assert "--workers must be 1" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_a_missing_checkpoint_is_a_usage_error(tmp_path, capsys):
    argv = ["eval", "--checkpoint", str(tmp_path / "none"), "--out", str(tmp_path / "x")]
    assert main(argv) == 2
    assert "cannot load checkpoint" in capsys.readouterr().err


@pytest.mark.parametrize("state_dim", [5, 10])
def test_the_env_gives_the_state_the_policy_takes(tmp_path, state_dim):
    """5 values: the gripper's pose and opening; 10: and their last step's change. A state of
    the wrong width would fail the policy's first forward."""
    checkpoint = save_tiny_checkpoint(tmp_path / "tiny", state_dim, image_size=96, horizon=20)
    argv = ["eval", "--checkpoint", str(checkpoint), "--task", "ObserveAndPick"]
    argv += ["--episodes", "1", "--out", str(tmp_path / "eval"), "--video-episodes", "0"]
    assert main([*argv, "--no-reference", "--no-plots", "--threads", "1"]) == 0


def test_a_policy_whose_state_no_task_gives_is_a_usage_error(tmp_path, capsys):
    checkpoint = save_tiny_checkpoint(tmp_path / "tiny", 7, image_size=96, horizon=20)
    argv = ["eval", "--checkpoint", str(checkpoint), "--out", str(tmp_path / "x")]
    assert main(argv) == 2
    assert "takes a state of 7 values" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_a_policy_set_runs_each_task_on_its_own_checkpoint(tmp_path, capsys):
    from taskanchor.policy import write_policy_set
    from taskanchor_sim.tasks import TASKS

    members = {}
    for seed, task in enumerate(("ObserveAndPick", "LiftThreeTimes")):
        members[task] = save_tiny_checkpoint(
            tmp_path / task,
            image_size=96,
            horizon=20,
            instructions=(TASKS[task].instruction,),
            seed=seed,
        )
    write_policy_set(tmp_path / "set", members)
    argv = ["eval", "--checkpoint", str(tmp_path / "set"), "--episodes", "1", "--threads", "1"]
    argv += ["--video-episodes", "0", "--no-reference", "--no-plots"]
    out = tmp_path / "eval"
    assert main([*argv, "--task", "ObserveAndPick,LiftThreeTimes", "--out", str(out)]) == 0
    results = json.loads((out / "results.json").read_text())
    assert {t: r["episodes"] for t, r in results["tasks"].items()} == {
        "ObserveAndPick": 1,
        "LiftThreeTimes": 1,
    }
    assert main([*argv, "--task", "PutBackBlock", "--out", str(tmp_path / "x")]) == 2
    assert "cannot run PutBackBlock: no policy of this set takes" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_without_a_task_the_policy_runs_the_tasks_it_lists(tmp_path):
    from taskanchor_sim.tasks import TASKS

    instructions = (TASKS["ObserveAndPick"].instruction,)
    checkpoint = save_tiny_checkpoint(
        tmp_path / "ck", image_size=96, horizon=20, instructions=instructions
    )
    argv = ["eval", "--checkpoint", str(checkpoint), "--episodes", "1", "--threads", "1"]
    out = tmp_path / "eval"
    argv += ["--video-episodes", "0", "--no-reference", "--no-plots", "--out", str(out)]
    assert main(argv) == 0
    assert list(json.loads((out / "results.json").read_text())["tasks"]) == ["ObserveAndPick"]
