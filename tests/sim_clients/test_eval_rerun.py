"""`taskanchor-sim eval --rerun FILE.rrd`: the episodes logged for the rerun viewer, read back
with rerun's own reader (skipped only where the `rerun` extra is not installed)."""

from __future__ import annotations

import json
import sys
from collections import defaultdict

import numpy as np
import pytest

from taskanchor_sim.cli import main

TASK, SEED = "ObserveAndPick", 10_000
ROOT = f"/{TASK}/seed_{SEED}"


def _columns(rr, path):
    """{(entity path, column): [(step, value), ...]} over every chunk of the file's recording."""
    columns = defaultdict(list)
    for chunk in rr.chunk.RrdReader(path).stream():
        batch = chunk.to_record_batch()
        steps = batch.column("step").to_pylist() if "step" in batch.schema.names else None
        for name in batch.schema.names:
            if ":" not in name:  # row ids and timelines, not components
                continue
            values = batch.column(name).to_pylist()
            for i, value in enumerate(values):
                columns[(chunk.entity_path, name)].append(
                    (None if steps is None else steps[i], value)
                )
    return columns


def test_eval_rerun_logs_cameras_state_actions_and_coordinates(tmp_path, capsys):
    rr = pytest.importorskip(
        "rerun", reason="the rerun extra is not installed: pip install 'taskanchor-sim[rerun]'"
    )
    out, rrd = tmp_path / "eval", tmp_path / "eval" / "episodes.rrd"
    argv = ["eval", "--checkpoint", "default", "--task", TASK, "--episodes", "1"]
    argv += ["--seed-start", str(SEED), "--out", str(out), "--no-reference", "--no-plots"]
    assert main([*argv, "--rerun", str(rrd)]) == 0, capsys.readouterr().err
    episode = json.loads((out / "results.json").read_text())["tasks"][TASK]["per_episode"][0]

    (recording,) = rr.chunk.RrdReader(rrd).recordings()
    assert recording.application_id == "taskanchor-eval"
    paths = set(rr.chunk.RrdReader(rrd).store().schema().entity_paths())
    for entity in ("camera/main", "camera/wrist", "state", "action", "action_chunk"):
        assert f"{ROOT}/{entity}" in paths, entity
    assert {f"{ROOT}/coordinate/p", f"{ROOT}/coordinate/p_star", f"{ROOT}/stages"} <= paths

    columns = _columns(rr, rrd)
    ticks = episode["steps"] + 1  # the reset observation, then one per executed action
    for camera in ("main", "wrist"):
        assert len(columns[(f"{ROOT}/camera/{camera}", "EncodedImage:blob")]) == ticks
    assert len(columns[(f"{ROOT}/state", "Scalars:scalars")]) == ticks
    actions = columns[(f"{ROOT}/action", "Scalars:scalars")]
    assert len(actions) == episode["steps"] and all(len(a) == 5 for _, a in actions)
    coordinate = sorted(columns[(f"{ROOT}/coordinate/p", "Scalars:scalars")])
    np.testing.assert_allclose([v[0] for _, v in coordinate], episode["coordinates"], rtol=1e-6)
    p_star = dict(columns[(f"{ROOT}/coordinate/p_star", "Scalars:scalars")])
    calls = [step for step, _ in coordinate]
    np.testing.assert_allclose([p_star[t][0] for t in calls], episode["targets"], rtol=1e-6)
    chunks = columns[(f"{ROOT}/action_chunk", "Tensor:data")]
    assert len(chunks) == episode["policy_calls"]
    (first,) = sorted(chunks, key=lambda c: c[0])[0][1]  # one tensor per row
    assert first["shape"] == [20, 5]  # the default policy's prediction horizon x action dims
    chunk = np.asarray(first["buffer"], dtype=np.float32).reshape(20, 5)
    np.testing.assert_allclose(chunk[0], sorted(actions, key=lambda a: a[0])[0][1])  # tick 0
    events = [text[0] for _, text in columns[(f"{ROOT}/stages", "TextLog:text")]]
    ending = f"success in {episode['steps']} steps"
    assert ending in events if episode["success"] else any(e.startswith("failed") for e in events)
    done = [e for e in events if e.startswith("stage ")]  # m is capped at M - 1 until success
    assert len(done) == min(episode["stages"], episode["num_milestones"] - 1)
    assert "episodes.rrd" in (out / "index.html").read_text()


def test_eval_rerun_without_the_extra_is_a_clear_usage_error(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "rerun", None)  # `import rerun` raises ImportError
    argv = ["eval", "--checkpoint", "default", "--out", str(tmp_path / "x")]
    assert main([*argv, "--rerun", str(tmp_path / "x.rrd")]) == 2
    assert "pip install 'taskanchor-sim[rerun]'" in capsys.readouterr().err
    assert not (tmp_path / "x").exists() and not (tmp_path / "x.rrd").exists()
