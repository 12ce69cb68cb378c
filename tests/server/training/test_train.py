import json
import subprocess
import sys

import numpy as np

from taskanchor.policy import PolicyInput, load_checkpoint


def _rows(log, stage):
    return [r for r in log if r["stage"] == stage]


def test_quick_training_lowers_the_loss_and_writes_a_loadable_checkpoint(demos, tmp_path):
    out = tmp_path / "run"
    command = [sys.executable, "-m", "taskanchor.cli", "train", "--data", str(demos)]
    command += [
        "--variant",
        "taskanchor",
        "--out",
        str(out),
        "--quick",
        "--flow-samples",
        "2",
        "--no-progress",
        "--threads",
        "1",
    ]
    subprocess.run(command, check=True, capture_output=True, text=True, timeout=300)
    log = [json.loads(line) for line in (out / "train_log.jsonl").read_text().splitlines()]
    # val_*: a fixed batch with fixed noise, so first and last row compare the model alone
    for stage in ("stage1", "stage2-taskanchor"):
        rows = _rows(log, stage)
        assert len(rows) >= 3
        assert rows[-1]["val_action_loss"] < rows[0]["val_action_loss"], stage
    stage2 = _rows(log, "stage2-taskanchor")
    assert stage2[-1]["val_coord_loss"] < stage2[0]["val_coord_loss"]

    recorded = json.loads((out / "config.json").read_text())["training"]["config"]
    assert recorded["flow_samples"] == 2  # the override reached the run and its provenance

    policy = load_checkpoint(out)
    assert policy.metadata.trained and policy.metadata.variant == "taskanchor"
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
