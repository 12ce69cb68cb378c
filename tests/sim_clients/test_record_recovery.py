"""`taskanchor-sim record-recovery`: a dataset from the command line, clear errors for bad input."""

from __future__ import annotations

import pytest

from taskanchor_data import LeRobotDataset
from taskanchor_sim.cli import main


def test_the_command_writes_a_dataset_and_refuses_to_overwrite_it(tmp_path, capsys):
    out = tmp_path / "recovery"
    argv = ["record-recovery", "--checkpoint", "default", "--task", "Checkout"]
    argv += ["--episodes", "2", "--out", str(out), "--threads", "1"]
    assert main(argv) == 0
    written = LeRobotDataset(out).num_episodes
    assert f"wrote {written} episodes" in capsys.readouterr().err
    with pytest.raises(SystemExit, match="record-recovery"):
        main(argv)
    assert LeRobotDataset(out).num_episodes == written  # nothing lost


def test_an_unknown_task_or_a_bad_count_is_refused(tmp_path):
    with pytest.raises(SystemExit, match="unknown task 'Juggle'"):
        main(
            [
                "record-recovery",
                "--checkpoint",
                "default",
                "--task",
                "Juggle",
                "--episodes",
                "1",
                "--out",
                str(tmp_path / "x"),
            ]
        )
    with pytest.raises(SystemExit):
        main(
            [
                "record-recovery",
                "--checkpoint",
                "default",
                "--episodes",
                "0",
                "--out",
                str(tmp_path / "y"),
            ]
        )
