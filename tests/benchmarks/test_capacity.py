"""`taskanchor-bench capacity` at tiny sizes: the ramp runs and the report has every field."""

from __future__ import annotations

import json

from taskanchor_bench.cli import main


def test_a_tiny_ramp_reports_robots_served_and_each_levels_figures(tmp_path):
    argv = ["capacity", "--out", str(tmp_path), "--transports", "http,websocket"]
    argv += ["--levels", "1,2", "--duration-s", "1", "--burn-in-s", "0.5", "--workers", "1"]
    assert main(argv) == 0
    report = json.loads((tmp_path / "capacity.json").read_text())
    assert report["protocol"] == "20/10/10" and report["budget_ms"] == 1000.0
    for transport in ("http", "websocket"):
        result = report["transports"][transport]
        assert [row["robots"] for row in result["levels"]] == [1, 2]
        assert result["robots_served"] == 2
        for row in result["levels"]:
            assert row["calls"] >= row["robots"] and not row["errors"]
            assert 0 < row["p50_ms"] <= row["p99_ms"] < report["budget_ms"]
            assert row["mean_batch"] >= 1 and row["server_cpu"] > 0 and row["client_cpu"] > 0
    page = (tmp_path / "capacity.md").read_text()
    assert "| http | 2 |" in page and "taskanchor-bench capacity" in page
    assert (tmp_path / "capacity.png").stat().st_size > 0
