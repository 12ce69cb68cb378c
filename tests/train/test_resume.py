"""`taskanchor-train --resume`: a run stopped by SIGINT, resumed, ends with the very weights and
log of a run never stopped; a run that cannot be resumed as asked is refused in one line."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from taskanchor_train.cli import main
from taskanchor_train.resume import STATE_FILE, ResumeError, read_state

# The quick recipe at a few updates a phase: 4 pose-blanked, 4 posed, 12 of stage 2; each phase
# ends on its weights' average, which the state must carry too.
_TINY = ["--recipe", "quick", "--stage1-steps", "8", "--pose-steps", "4", "--stage2-steps", "12"]
_TINY += ["--ema-decay", "0.5"]
_STAGE1_DONE = "stage1"  # the posed phase, stage 1's last


def _command(demos: Path, out: Path, *flags: str) -> list[str]:
    """One torch thread in every run: other thread counts may round differently."""
    command = [sys.executable, "-m", "taskanchor_train.cli", *_TINY, "--data", str(demos)]
    return [*command, "--out", str(out), "--threads", "1", "--no-progress", *flags]


def _interrupt(command: list[str], out: Path, when: Callable[[dict], bool]) -> tuple[dict, str]:
    """Runs `command`, sends it SIGINT once its saved state satisfies `when`; the state it
    leaves, and what it printed on stderr."""
    log = out.parent / f"{out.name}.stderr"
    with log.open("w") as stderr:
        process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=stderr)
        deadline = time.monotonic() + 300
        while not _saved(out, when):
            assert process.poll() is None, "the run ended before SIGINT: " + log.read_text()
            assert time.monotonic() < deadline
            time.sleep(0.01)
        process.send_signal(signal.SIGINT)
        assert process.wait(timeout=300) == 128 + signal.SIGINT, log.read_text()
    return read_state(out), log.read_text()


def _saved(out: Path, when: Callable[[dict], bool]) -> bool:
    try:
        return when(read_state(out))
    except ResumeError:  # not written yet
        return False


def _weights(folder: Path) -> dict[str, torch.Tensor]:
    return load_file(str(folder / "model.safetensors"))


def _log(out: Path) -> list[dict]:
    rows = [json.loads(line) for line in (out / "train_log.jsonl").read_text().splitlines()]
    return [{k: v for k, v in row.items() if k != "elapsed_s"} for row in rows]


@pytest.fixture(scope="module")
def uninterrupted(demos, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("resume") / "uninterrupted"
    subprocess.run(_command(demos, out), check=True, capture_output=True, timeout=300)
    return out


def test_a_run_stopped_in_stage_1_and_again_in_stage_2_ends_as_an_uninterrupted_run(
    demos, uninterrupted, tmp_path, capsys
):
    out = tmp_path / "run"
    # --save-every 1: a state after every update; stop the run once the first is written
    first, printed = _interrupt(_command(demos, out, "--save-every", "1"), out, lambda s: True)
    assert first["phase"].startswith("stage1")
    assert f"--resume {out}" in printed.splitlines()[-1]
    # the resumed run, stopped once stage 1 is done: in stage 2's first update or so
    stage1_done = lambda s: (s["phase"], s["update"]) == (_STAGE1_DONE, s["steps"])  # noqa: E731
    second, printed = _interrupt(_command(demos, out, "--resume", str(out)), out, stage1_done)
    assert f"resuming {out}: {first['phase']} from update {first['update']}" in printed
    assert second["phase"] == "stage2-taskanchor" and second["update"] < second["steps"]
    with pytest.raises(SystemExit):  # the same command without --resume would start over
        main([*_TINY, "--data", str(demos), "--out", str(out)])
    assert f"{out} holds an interrupted run" in capsys.readouterr().err

    done = subprocess.run(
        _command(demos, out, "--resume", str(out)), capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    assert f"resuming {out}: stage2-taskanchor from update {second['update']} of 12" in done.stderr
    for folder in ("", "stage1"):
        expected, resumed = _weights(uninterrupted / folder), _weights(out / folder)
        assert expected.keys() == resumed.keys()
        assert all(torch.equal(expected[k], resumed[k]) for k in expected), folder or "stage 2"
    assert _log(out) == _log(uninterrupted)
    assert read_state(out)["finished"]
    training = json.loads((out / "config.json").read_text())["training"]
    assert [point["phase"] for point in training["resumed"]] == [first["phase"], second["phase"]]


def test_resuming_with_other_values_names_each_and_the_command_that_started_the_run(
    demos, uninterrupted, capsys
):
    flags = [*_TINY, "--data", str(demos), "--resume", str(uninterrupted)]
    with pytest.raises(SystemExit) as exit_:
        main([*flags, "--lr", "0.002", "--seed", "3"])
    assert exit_.value.code == 2
    error = capsys.readouterr().err.splitlines()[-1]
    assert "config.lr was 0.001, now 0.002; config.seed was 0, now 3" in error
    assert "started by: " in error and str(uninterrupted) in error


def test_resuming_a_finished_run_says_so_and_trains_nothing(demos, uninterrupted, capsys):
    before = (uninterrupted / "model.safetensors").stat().st_mtime_ns
    assert main([*_TINY, "--data", str(demos), "--resume", str(uninterrupted)]) == 0
    assert f"{uninterrupted} finished" in capsys.readouterr().err
    assert (uninterrupted / "model.safetensors").stat().st_mtime_ns == before


@pytest.mark.parametrize(
    ("state", "message"),
    [
        (None, "no training state in"),
        (b"", "cannot be read"),
        (b"\x08\x00\x00\x00\x00\x00\x00\x00{}      ", "cannot be read"),
    ],
)
def test_a_run_with_no_or_an_unreadable_state_is_refused_in_one_line(
    demos, tmp_path, capsys, state, message
):
    if state is not None:
        (tmp_path / STATE_FILE).write_bytes(state)
    with pytest.raises(SystemExit) as exit_:
        main([*_TINY, "--data", str(demos), "--resume", str(tmp_path)])
    assert exit_.value.code == 2
    assert message in capsys.readouterr().err.splitlines()[-1]
