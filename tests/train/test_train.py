import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from taskanchor.policy import PolicyInput, load_checkpoint
from taskanchor_train.config import QUICK

# Fewer updates than --quick, for the checks of what a run writes rather than what it learns.
_FEW = dataclasses.replace(
    QUICK,
    stage1_steps=8,
    pose_steps=4,
    stage2_steps=6,
    adapter_warmup_steps=2,
    log_every=2,
)


def _rows(log, stage):
    return [r for r in log if r["stage"] == stage]


def test_quick_training_lowers_the_loss_and_writes_a_loadable_checkpoint(demos, tmp_path):
    out = tmp_path / "run"
    command = [sys.executable, "-m", "taskanchor_train.cli", "--recipe", "quick"]
    command += ["--data", str(demos), "--data", str(demos)]  # two datasets trained on as one
    command += [
        "--out",
        str(out),
        "--flow-samples",
        "2",
        "--twin-weight",
        "0.5",
        "--state-dropout",
        "0.2",
        "--pose-steps",
        "10",
        "--no-progress",
        "--threads",
        "1",
    ]
    subprocess.run(command, check=True, capture_output=True, text=True, timeout=300)
    log = [json.loads(line) for line in (out / "train_log.jsonl").read_text().splitlines()]
    # stage 1: 30 updates with the pose blanked in a share of the samples, then 10 with it given
    assert [r["step"] for r in _rows(log, "stage1-pose-blanked")] == [10, 20, 30]
    assert [r["step"] for r in _rows(log, "stage1")] == [10]
    # val_*: a fixed batch with fixed noise, so first and last row compare the model alone
    stage1 = _rows(log, "stage1-pose-blanked") + _rows(log, "stage1")
    for rows in (stage1, _rows(log, "stage2-taskanchor")):
        assert len(rows) >= 3
        assert rows[-1]["val_action_loss"] < rows[0]["val_action_loss"], rows[0]["stage"]
    stage2 = _rows(log, "stage2-taskanchor")
    assert stage2[-1]["val_coord_loss"] < stage2[0]["val_coord_loss"]

    provenance = json.loads((out / "config.json").read_text())["training"]
    assert provenance["data"] == [str(demos)] * 2 and provenance["episodes"] == 16
    recorded = provenance["config"]
    # the overrides reached the run and its provenance
    assert (recorded["flow_samples"], recorded["twin_weight"]) == (2, 0.5)
    assert (recorded["state_dropout"], recorded["pose_steps"]) == (0.2, 10)
    assert (provenance["recipe"], provenance["overrides"]["twin_weight"]) == ("quick", 0.5)
    assert all(np.isfinite(r["twin_loss"]) for r in _rows(log, "stage2-taskanchor"))
    assert all(np.isfinite(r["val_twin_loss"]) for r in _rows(log, "stage2-taskanchor"))

    policy = load_checkpoint(out)
    assert policy.metadata.trained and policy.metadata.variant == "taskanchor"
    # the recipe's architecture (the default's visual skip) is what both checkpoints load with
    assert policy.backbone.config.visual_skip
    assert load_checkpoint(out / "stage1").backbone.config.visual_skip
    assert (out / "stage1" / "config.json").is_file()
    inputs = PolicyInput(
        images={c.name: np.zeros((96, 96, 3), np.uint8) for c in policy.metadata.cameras},
        state=np.zeros(5, np.float32),
        instruction=policy.metadata.instructions[0],
        memory=policy.new_memory(),
        noise_seed=0,
    )
    (reply,) = policy.act_batch([inputs])
    assert reply.actions.shape == (20, 5) and 0 < reply.coordinate < 1 and reply.memory_frames == 1


def test_a_new_architecture_with_a_pretrained_checkpoint_is_refused(demos, tmp_path):
    from taskanchor.backbone import BackboneConfig
    from taskanchor.policy import Variant
    from taskanchor_train import train

    with pytest.raises(ValueError, match="brings its own"):
        train(
            demos,
            Variant.REACTIVE,
            tmp_path / "x",
            QUICK,
            pretrained=tmp_path / "stage1",
            backbone=BackboneConfig(visual_skip=True),
        )


def test_zero_stage_two_updates_write_the_stage_one_checkpoint_a_full_run_writes(demos, tmp_path):
    from taskanchor.policy import Variant
    from taskanchor_train import train

    quick_stage1 = dataclasses.replace(_FEW, stage2_steps=0, adapter_warmup_steps=0)
    alone = train(demos, Variant.TASKANCHOR, tmp_path / "alone", quick_stage1, progress=False)
    assert alone.out == tmp_path / "alone" / "stage1"
    assert not (tmp_path / "alone" / "config.json").exists()  # no untrained adapter is saved
    assert {row["stage"] for row in alone.log} == {"stage1-pose-blanked", "stage1"}
    assert "stage2" not in alone.wall_s

    full = train(demos, Variant.TASKANCHOR, tmp_path / "full", _FEW, progress=False)
    before = load_checkpoint(alone.out).backbone.state_dict()
    after = load_checkpoint(full.out / "stage1").backbone.state_dict()
    assert before.keys() == after.keys()
    assert all(np.array_equal(before[k], after[k]) for k in before)
    with pytest.raises(ValueError, match="nothing to train"):
        train(
            demos,
            Variant.TASKANCHOR,
            tmp_path / "x",
            quick_stage1,
            pretrained=alone.out,
        )


def test_bfloat16_updates_change_the_losses_a_little_and_keep_float32_weights(demos, tmp_path):
    from taskanchor.policy import Variant
    from taskanchor_train import train

    runs = {
        precision: train(
            demos,
            Variant.TASKANCHOR,
            tmp_path / precision,
            dataclasses.replace(_FEW, precision=precision),
            progress=False,
        )
        for precision in ("fp32", "bf16")
    }
    for stage in ("stage1-pose-blanked", "stage2-taskanchor"):
        fp32, bf16 = (_rows(runs[p].log, stage)[0]["loss"] for p in ("fp32", "bf16"))
        assert fp32 != bf16  # the updates really ran in bfloat16...
        assert abs(bf16 - fp32) < 0.05 * fp32  # ...and computed the same losses to its precision
    weights = load_checkpoint(runs["bf16"].out).state_dict().values()
    assert {v.dtype for v in weights if v.is_floating_point()} == {torch.float32}


def test_a_new_model_takes_the_datas_widths_and_a_pretrained_one_must_match(
    demos, wide_demos, tmp_path
):
    from taskanchor.policy import Variant
    from taskanchor_train import train

    stage1 = dataclasses.replace(_FEW, stage2_steps=0, adapter_warmup_steps=0)
    run = train(wide_demos, Variant.TASKANCHOR, tmp_path / "wide-run", stage1, progress=False)
    policy = load_checkpoint(run.out)
    assert (policy.backbone.config.state_dim, policy.metadata.state_dim) == (7, 7)
    assert policy.backbone.config.action_dim == 5
    with pytest.raises(ValueError, match="state and action have 5 and 5 dimensions"):
        train(demos, Variant.TASKANCHOR, tmp_path / "x", _FEW, pretrained=run.out)
    with pytest.raises(ValueError, match=r"widths \[\(5, 5\), \(7, 5\)\]"):
        train([demos, wide_demos], Variant.TASKANCHOR, tmp_path / "y", stage1, progress=False)


def test_a_run_that_replans_every_few_steps_is_served_at_that_stride(demos, tmp_path):
    from taskanchor.policy import Variant
    from taskanchor_train import train

    config = dataclasses.replace(_FEW, replan_stride=4)
    result = train(demos, Variant.TASKANCHOR, tmp_path / "run", config, progress=False)
    for folder in (result.out, result.out / "stage1"):
        meta = load_checkpoint(folder).metadata
        assert (meta.prediction_horizon, meta.execution_horizon, meta.replanning_horizon) == (
            20,
            4,
            4,
        )
    written = json.loads((result.out / "config.json").read_text())["execution"]
    assert written == {"prediction": 20, "execution": 4, "replanning": 4}
    with pytest.raises(ValueError, match="longer than the model's chunk"):
        train(
            demos, Variant.TASKANCHOR, tmp_path / "x", dataclasses.replace(_FEW, replan_stride=22)
        )


def test_chunks_off_plan_train_the_memory_and_never_the_action_head(off_plan_demos, tmp_path):
    from taskanchor.policy import Variant
    from taskanchor_train import train

    result = train(off_plan_demos, Variant.TASKANCHOR, tmp_path / "run", _FEW, progress=False)
    stages = {row["stage"] for row in result.log}
    assert stages == {"stage1-pose-blanked", "stage1", "stage2-taskanchor"}
    for row in result.log:
        assert row["action_loss"] == 0.0, row  # no chunk the arm did not follow is a target
    stage2 = _rows(result.log, "stage2-taskanchor")
    assert stage2 and all(row["coord_loss"] > 0 for row in stage2)
