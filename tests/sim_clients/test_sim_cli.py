"""The `taskanchor-sim` command line: list, expert, render."""

from __future__ import annotations

import json

import av
import pytest

from taskanchor_sim.cli import build_parser, main
from taskanchor_sim.rollout import run_expert_episode
from taskanchor_sim.tasks import TASKS


def test_list_json_has_every_task(capsys):
    assert main(["list", "--json"]) == 0
    records = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [r["task"] for r in records] == list(TASKS)
    for record in records:
        spec = TASKS[record["task"]]
        assert record["env_id"] == spec.env_id
        assert record["horizon"] == spec.horizon
        assert record["num_milestones"] == spec.num_milestones
        assert record["instruction"] == spec.instruction


def test_list_text(capsys):
    assert main(["list"]) == 0
    assert "taskanchor/Checkout-v0" in capsys.readouterr().out


def test_expert_json(capsys):
    assert main(["expert", "--task", "ObserveAndPick", "--episodes", "2", "--json"]) == 0
    (line,) = capsys.readouterr().out.splitlines()
    record = json.loads(line)
    assert record["task"] == "ObserveAndPick"
    assert record["episodes"] == 2
    assert record["success_rate"] == record["tsr"] == record["csr"] == 1.0


def test_expert_rejects_an_unknown_task():
    with pytest.raises(SystemExit, match="unknown task"):
        main(["expert", "--task", "NoSuchTask", "--episodes", "1"])


def test_render_writes_a_playable_mp4(tmp_path, capsys):
    out = tmp_path / "episode.mp4"
    assert main(["render", "--task", "ObserveAndPick", "--seed", "0", "--out", str(out)]) == 0
    assert "success" in capsys.readouterr().out
    with av.open(str(out)) as container:
        stream = container.streams.video[0]
        assert stream.codec_context.name == "h264"
        frames = [frame.to_ndarray(format="rgb24") for frame in container.decode(stream)]
    assert len(frames) == len(run_expert_episode("ObserveAndPick", 0).frames)
    assert frames[0].shape[1] == 2 * 3 * 96  # main | wrist, upscaled 3x


def test_every_command_registers_a_handler():
    parser = build_parser()
    for argv in (["list"], ["expert"], ["render", "--task", "SwapT", "--out", "x.mp4"]):
        assert callable(parser.parse_args(argv).func)
