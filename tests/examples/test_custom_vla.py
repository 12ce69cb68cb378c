"""examples/custom_vla: a backbone of one's own, served with `taskanchor serve --policy` in a
process of its own and acted on over HTTP with the thin client."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from support.server_process import free_port, wait_until_ready

from taskanchor.policy.plugin import PluginError, adapter_for, plugin_policy
from taskanchor_client import HttpPolicyClient

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "custom_vla"


@pytest.fixture
def on_path(monkeypatch):
    monkeypatch.syspath_prepend(str(EXAMPLE))


def test_the_example_is_served_and_answers_with_its_own_action_dimension(tmp_path):
    port = free_port()
    env = {**os.environ, "PYTHONPATH": str(EXAMPLE), "TASKANCHOR_THREADS": "1"}
    argv = [sys.executable, "-m", "taskanchor.cli", "serve", "--policy", "tiny_vla:build"]
    argv += ["--http-port", str(port), "--no-grpc"]
    log = tmp_path / "serve.log"
    with log.open("w") as sink:
        process = subprocess.Popen(argv, env=env, stdout=sink, stderr=subprocess.STDOUT)
    try:
        url = f"http://127.0.0.1:{port}"
        wait_until_ready(process, url, log)
        with HttpPolicyClient(url) as client:
            meta = client.metadata()
            assert (meta.action_dim, meta.trained) == (3, False)
            assert [c.name for c in meta.cameras] == ["front"]
            observation = {
                "images": {"front": np.full((32, 32, 3), 120, np.uint8)},
                "state": np.zeros(3, np.float32),
            }
            with client.create_session("wave twice") as session:
                first, second = session.act(observation), session.act(observation)
        assert first.actions.shape == (16, 3) and 0 < first.coordinate < 1
        assert (first.memory_frames, second.memory_frames) == (1, 2)
    finally:
        process.terminate()
        process.wait(30)


def test_a_backbone_of_a_paper_width_gets_that_preset(on_path):
    from taskanchor.adapter import PRESETS

    policy = plugin_policy("tiny_vla:build")
    assert adapter_for(policy.backbone).width == 128  # 64-wide tokens: the small adapter
    backbone = policy.backbone
    backbone.d_b, backbone.layout = PRESETS["pi05"].d_b, PRESETS["pi05"].layout
    assert adapter_for(backbone) == PRESETS["pi05"]


@pytest.mark.parametrize(
    ("reference", "message"),
    [
        ("tiny_vla", "module:factory"),
        ("no_such_module:build", "cannot import"),
        ("tiny_vla:missing", "no callable"),
        ("tiny_vla:PATCH", "no callable"),
    ],
)
def test_a_bad_factory_is_a_clear_error(on_path, reference, message):
    with pytest.raises(PluginError, match=message):
        plugin_policy(reference)


def test_serve_refuses_a_factory_it_cannot_import_in_one_line(tmp_path):
    argv = [sys.executable, "-m", "taskanchor.cli", "serve", "--policy", "nowhere:build"]
    argv += ["--http-port", str(free_port()), "--no-grpc"]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert done.returncode == 1
    assert "cannot serve: cannot import 'nowhere'" in done.stderr
    assert "Traceback" not in done.stderr


def _demonstrations(root: Path, episodes: int = 4, length: int = 60) -> Path:
    """Episodes for the example's backbone: a block crossing the front camera, two milestones."""
    from taskanchor_data import DatasetWriter

    rng = np.random.default_rng(0)
    names = ("x", "y", "z")
    with DatasetWriter(
        root, fps=10, robot_type="example", state_names=names, action_names=names
    ) as writer:
        for _ in range(episodes):
            frames = []
            for t in range(length):
                image = np.full((32, 32, 3), 40, np.uint8)
                image[12:20, t % 24 : t % 24 + 8] = (220, 60, 60)
                m = 2 * t // length
                frames.append(
                    {
                        "images": {"front": image},
                        "state": rng.standard_normal(3).astype(np.float32),
                        "action": np.array([t / length, m, 0.5], np.float32),
                        "milestone": m,
                        "num_milestones": 2,
                        "coordinate": m / 2,
                        "success": True,
                    }
                )
            writer.add_episode(task="cross the table twice", frames=frames)
    return root


def test_taskanchor_train_trains_the_adapter_of_the_example_and_the_checkpoint_serves(
    tmp_path, on_path
):
    import json

    from safetensors.torch import load_file

    from taskanchor.policy import PolicyInput, load_policy

    data, out = _demonstrations(tmp_path / "demos"), tmp_path / "run"
    argv = [sys.executable, "-m", "taskanchor_train.cli", "--recipe", "quick"]
    argv += ["--policy", "tiny_vla:build", "--data", str(data), "--out", str(out)]
    env = {**os.environ, "PYTHONPATH": str(EXAMPLE)}
    done = subprocess.run([*argv, "--no-progress"], env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-3000:]
    config = json.loads((out / "config.json").read_text())
    assert (config["policy"], config["backbone"]) == ("tiny_vla:build", None)
    assert config["training"]["recipe"] == "quick"
    assert not any(k.startswith("backbone.") for k in load_file(str(out / "model.safetensors")))
    log = [json.loads(line) for line in (out / "train_log.jsonl").read_text().splitlines()]
    assert log[-1]["val_coord_loss"] < log[0]["val_coord_loss"]  # the adapter learned p*
    policy = load_policy(out)
    assert policy.metadata.trained and policy.metadata.instructions == ("cross the table twice",)
    request = PolicyInput(
        images={"front": np.full((32, 32, 3), 40, np.uint8)},
        state=np.zeros(3, np.float32),
        instruction="cross the table twice",
        memory=policy.new_memory(),
        noise_seed=0,
    )
    (reply,) = policy.act_batch([request])
    assert reply.actions.shape == (16, 3) and 0 < reply.coordinate < 1
