"""The objects' training target (`object_weight`): learnt in both stages, kept out of the
checkpoint, resumable, and refused where the data does not record it."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from taskanchor_train.objects import ObjectProbe
from taskanchor_train.resume import ResumeError, read_state

_TINY = ["--recipe", "quick", "--stage1-steps", "20", "--pose-steps", "10", "--stage2-steps", "30"]


def _command(demos, out, *flags: str) -> list[str]:
    command = [sys.executable, "-m", "taskanchor_train.cli", *_TINY, "--data", str(demos)]
    return [*command, "--out", str(out), "--threads", "1", "--no-progress", *flags]


def _train(demos, out, *flags: str) -> subprocess.CompletedProcess:
    return subprocess.run(_command(demos, out, *flags), capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def probed(demos, tmp_path_factory):
    out = tmp_path_factory.mktemp("objects") / "probed"
    done = _train(demos, out, "--object-weight", "1.0")
    assert done.returncode == 0, done.stderr
    return out


def test_the_probe_scores_in_units_of_each_values_spread():
    objects = np.array([[0.0, 1.0], [0.2, 1.0], [0.4, 1.0]], np.float32)
    probe = ObjectProbe(4, objects)
    with torch.no_grad():
        probe.linear.weight.zero_()
        probe.linear.bias.zero_()  # predicts the mean of every value
    loss = probe.loss(torch.zeros(3, 2, 4), objects)
    # the first value's targets are -1.22, 0 and 1.22 spreads; the constant one's 0 (floored std)
    assert loss.item() == pytest.approx((1.5 + 0 + 1.5 + 0 + 0 + 0) / 6, rel=1e-5)


def test_object_weight_trains_the_probe_in_both_stages_and_leaves_it_out_of_the_checkpoint(
    demos, probed, tmp_path
):
    plain = tmp_path / "plain"
    done = _train(demos, plain)
    assert done.returncode == 0, done.stderr
    rows = [json.loads(line) for line in (probed / "train_log.jsonl").read_text().splitlines()]
    stage2 = [r for r in rows if r["stage"] == "stage2-taskanchor"]
    assert all("object_loss" in r for r in rows)
    assert stage2[-1]["val_object_loss"] < stage2[0]["val_object_loss"]
    assert load_file(str(probed / "model.safetensors")).keys() == (
        load_file(str(plain / "model.safetensors")).keys()
    )
    recipe = json.loads((probed / "config.json").read_text())["training"]["config"]
    assert recipe["object_weight"] == 1.0


def test_object_weight_on_data_without_the_objects_is_refused_with_what_to_do(wide_demos, tmp_path):
    done = _train(wide_demos, tmp_path / "run", "--object-weight", "1.0")
    assert done.returncode != 0
    assert "annotation.objects" in done.stderr and "taskanchor-sim record" in done.stderr
    assert "Traceback" not in done.stderr


def test_a_run_with_the_probe_stopped_in_stage_1_resumes_to_the_uninterrupted_weights(
    demos, probed, tmp_path
):
    out = tmp_path / "run"
    command = _command(demos, out, "--object-weight", "1.0")
    process = subprocess.Popen([*command, "--save-every", "1"], stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 300
    while True:  # stop it once its first state is saved
        try:
            read_state(out)
            break
        except ResumeError:
            assert process.poll() is None and time.monotonic() < deadline
            time.sleep(0.01)
    process.send_signal(signal.SIGINT)
    assert process.wait(timeout=300) == 128 + signal.SIGINT
    assert read_state(out)["phase"].startswith("stage1")
    done = subprocess.run([*command, "--resume", str(out)], capture_output=True, timeout=300)
    assert done.returncode == 0, done.stderr
    for folder in ("", "stage1"):
        expected = load_file(str(probed / folder / "model.safetensors"))
        resumed = load_file(str(out / folder / "model.safetensors"))
        assert all(torch.equal(expected[k], resumed[k]) for k in expected), folder or "stage 2"


def test_object_weight_for_a_labs_own_vla_is_refused_before_anything_loads(tmp_path):
    from taskanchor_train.config import TrainConfig
    from taskanchor_train.pipeline import train_adapter

    with pytest.raises(ValueError, match="a lab's own VLA is frozen"):
        train_adapter(
            tmp_path / "no-data", "no.such:factory", tmp_path / "run", TrainConfig(object_weight=1)
        )
    assert not (tmp_path / "run").exists()
