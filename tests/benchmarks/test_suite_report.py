"""`taskanchor-bench suite`: the report of evaluation results, its table and its targets."""

from __future__ import annotations

import json

from taskanchor_bench.cli import main
from taskanchor_bench.suite import VARIANTS

TASKS = ("PutBackBlock", "LiftThreeTimes")


def _results(success: float) -> dict:
    episode = {"seed": 10000, "targets": [0.0, 0.5, 0.5, 1.0], "coordinates": [0.1, 0.4, 0.6, 0.9]}
    row = {"episodes": 50, "success_rate": success, "tsr": success, "csr": success}
    tasks = {t: {**row, "coordinate_mae": 0.1, "per_episode": [episode]} for t in TASKS}
    run = {"command": "taskanchor evaluate ...", "seed_start": 10000, "episodes_per_task": 50}
    return {"tasks": tasks, "mean": {**row, "coordinate_mae": 0.1}, "run": run}


def test_the_report_has_every_variant_and_says_which_targets_are_missed(tmp_path):
    rates = {"reactive": 0.1, "taskanchor": 0.9, "coord-only": 0.95, "visual-only": 0.5}
    for variant in VARIANTS:
        (tmp_path / variant).mkdir()
        (tmp_path / variant / "results.json").write_text(json.dumps(_results(rates[variant])))
    out = tmp_path / "report"
    assert main(["suite", "--results", str(tmp_path), "--out", str(out)]) == 0
    report = (out / "suite.md").read_text()
    for variant in VARIANTS:
        assert f"{variant} SR / TSR / CSR" in report
    assert "| taskanchor mean SR >= 0.85 | 0.900 | yes |" in report
    assert "| taskanchor >= 5x reactive | 9.0x | yes |" in report
    assert "| taskanchor above coord-only | 0.900 vs 0.950 | **no** |" in report
    assert "seeds 10000..10049" in report
    assert (out / "coordinates.png").stat().st_size > 0


def test_a_run_merged_from_per_task_evaluations_lists_each_command(tmp_path):
    results = _results(0.2)
    commands = [f"taskanchor evaluate --task {t} --episodes 50" for t in TASKS]
    results["run"] = {
        "commands": commands,
        "lanes": "two lanes",
        "seed_start": 10000,
        "episodes_per_task": 50,
        "wall_s": 12.0,
        "finished": "today",
    }
    (tmp_path / "taskanchor").mkdir()
    (tmp_path / "taskanchor" / "results.json").write_text(json.dumps(results))
    out = tmp_path / "report"
    assert main(["suite", "--results", str(tmp_path), "--out", str(out)]) == 0
    report = (out / "suite.md").read_text()
    assert "- `taskanchor`: 2 evaluations (two lanes) — seeds 10000..10049 per task" in report
    for command in commands:
        assert f"  - `{command}`" in report
