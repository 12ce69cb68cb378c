"""`taskanchor-bench precision` at tiny sizes: every section is measured and reported."""

from __future__ import annotations

import json

from taskanchor_bench.cli import main


def test_a_tiny_run_reports_speed_deviation_suite_and_a_default(tmp_path):
    argv = ["precision", "--out", str(tmp_path), "--presets", "pi05", "--frames", "1"]
    argv += ["--repeats", "2", "--seeds", "1", "--task", "ObserveAndPick"]
    assert main(argv) == 0
    report = json.loads((tmp_path / "precision.json").read_text())
    precisions = report["precisions"]
    assert precisions[0] == "fp32" and "int8" in precisions
    (adapter,) = report["adapter"]
    assert adapter["preset"] == "pi05" and adapter["speedup"]["fp32"] == 1.0
    assert adapter["max_dX"]["fp32"] == 0 < adapter["max_dX"]["int8"]
    assert set(report["policy_speed"]) == {"batch_1", "batch_8"}
    assert report["deviation"]["calls"] > 0 and report["deviation"]["fp32"]["chunk_mm_max"] == 0
    rows = report["suite"]["rows"]
    assert report["suite"]["episodes"] == 1 and rows["fp32"]["same_end_as_fp32"] == 1
    assert report["default"] in precisions
    page = (tmp_path / "precision.md").read_text()
    assert "taskanchor-bench precision" in page and f"Default: **{report['default']}**" in page
