"""The rendering benchmark runs and reports per-camera and per-step costs."""

from __future__ import annotations

from taskanchor_bench import render_cost


def test_render_benchmark_reports_every_camera():
    results = render_cost.run(image_sizes=(48,), frames=5, warmup=1, task="ObserveAndPick")
    (row,) = results["results"]
    assert row["image_size"] == 48
    for camera in ("main", "wrist"):
        assert 0 < row["cameras"][camera]["mean_ms"] < 1000
    assert row["env_step"]["mean_ms"] > 0
    page = render_cost.to_markdown(results, "python -m taskanchor_bench.render_cost")
    assert "| 48 |" in page
