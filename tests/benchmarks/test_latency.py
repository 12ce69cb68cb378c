"""`taskanchor-bench latency --quick --json`: every section runs and the JSON has its fields.

The quick run starts two `taskanchor serve` processes and an echo server on free loopback ports
and takes well under a minute on a quiet 2-core machine. The numbers themselves are not checked
(tiny repeats, shared CI machines); the full run's are in benchmarks/results/latency.md.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import torch

from taskanchor.adapter import preset
from taskanchor_bench.latency.flops import counted_flops, serving_step_flops
from taskanchor_bench.latency.memories import random_frames, reference_memory, serving_memory
from taskanchor_bench.latency.paper_shapes import paper_adapter, random_tokens
from taskanchor_bench.latency.timing import LatencyStats, Repeats

STATS = {"n", "p50_ms", "p95_ms", "p99_ms", "mean_ms", "min_ms", "max_ms"}
TRANSPORTS = {"http_msgpack", "http_json", "grpc", "websocket"}
TARGETS = {
    "serving_growth",
    "reference_over_serving",
    "server_overhead_http_msgpack",
    "server_overhead_grpc",
    "server_overhead_websocket",
    "batching_throughput",
    "batching_of_ceiling_http_msgpack",
    "batching_of_ceiling_grpc",
    "compute_efficiency",
}


@pytest.fixture(scope="module")
def quick_results() -> dict:
    command = [sys.executable, "-m", "taskanchor_bench.cli", "latency", "--quick", "--json"]
    done = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-4000:]
    return json.loads(done.stdout)


def test_quick_run_records_machine_and_command(quick_results: dict) -> None:
    assert quick_results["command"].startswith("taskanchor-bench latency --quick")
    machine = quick_results["machine"]
    assert machine["cpu_model"] and machine["torch_threads"] >= 1 and machine["cores"] >= 1
    assert quick_results["config"]["quick"] is True
    assert "commit" in quick_results["git"]


def test_history_sweep_has_both_paths(quick_results: dict) -> None:
    rows = quick_results["history_sweep"]
    assert [row["frames"] for row in rows] == quick_results["config"]["frames"]
    for row in rows:
        assert row["serving_p50_ms"] > 0 and row["reference_p50_ms"] > 0
        assert row["max_abs_difference"] < 1e-3  # both paths computed the same step
    sizes = {row["serving_memory_bytes"] for row in rows}
    assert len(sizes) == 1  # running sums: constant in the history length


def test_transports_have_round_trip_and_floor(quick_results: dict) -> None:
    assert set(quick_results["transports"]) == TRANSPORTS
    for row in quick_results["transports"].values():
        assert row["p50_ms"] > 0 and row["echo_p50_ms"] > 0 and row["stub_p50_ms"] > 0
        assert "overhead_over_floor" in row and "stub_overhead_over_floor" in row
        assert set(row["round_trip"]) >= STATS and set(row["echo"]) >= STATS
        assert row["request_bytes"] > 0 and row["reply_bytes"] > 0
    assert quick_results["in_process"]["p50_ms"] > 0
    assert quick_results["stub_in_process"]["p50_ms"] > 0


def test_overhead_concurrency_and_efficiency_sections(quick_results: dict) -> None:
    overhead = quick_results["adapter_overhead"]
    assert {"pi05", "default"} <= set(overhead)
    for row in overhead.values():
        for key in ("base", "adapter", "base_with_adapter"):
            assert set(row[key]) >= STATS
        assert "overhead_p50_ms" in row and "overhead_p50_pct" in row
    concurrency = quick_results["concurrency"]
    sessions = quick_results["config"]["sessions"]
    levels = [*concurrency["batched"].values(), concurrency["unbatched"]]
    assert set(concurrency["batched"]) == {"http_msgpack", "grpc"}
    for rows in levels:
        assert [r["sessions"] for r in rows] == sessions
        for row in rows:
            # the window stays open until every session has a call in it, however slow the CPU
            assert row["calls"] >= row["sessions"] and row["throughput_per_s"] > 0
            assert row["window_s"] >= quick_results["config"]["duration_s"]
            assert row["client_cpu_share"] > 0 and row["server_cpu_share"] >= 0
    for rows in concurrency["batched"].values():
        assert all(r["of_ceiling"] > 0 for r in rows)
    assert [r["batch"] for r in concurrency["model_scaling"]] == sessions
    assert all(len(r["before_after"]) == 2 for r in concurrency["model_scaling"])
    efficiency = quick_results["compute_efficiency"]
    assert efficiency["gemm"]["gflops_per_s"] > 0
    pi05 = efficiency["presets"]["pi05"]
    assert pi05["flops_formula"] == pi05["flops_counted"]
    assert pi05["fraction_of_gemm"] > 0


def test_targets_have_verdicts(quick_results: dict) -> None:
    targets = {t["key"]: t for t in quick_results["targets"]}
    assert set(targets) == TARGETS
    assert all(t["verdict"] in {"PASS", "MISS", "NOT MEASURED"} for t in targets.values())
    # A quick run has no 1000-frame history: those goals are reported as not measured.
    assert targets["serving_growth"]["verdict"] == "NOT MEASURED"


@pytest.mark.parametrize("name", ["pi05", "xvla"])
def test_flop_formula_matches_flop_counter(name: str) -> None:
    adapter = paper_adapter(name, torch.device("cpu"))
    X = random_tokens(adapter, torch.Generator().manual_seed(0))
    memory = serving_memory(adapter, random_frames(adapter, 2, torch.Generator().manual_seed(1)))
    assert counted_flops(lambda: adapter.step(X, [memory])) == sum(
        serving_step_flops(preset(name)).values()
    )


def test_memories_of_both_paths_hold_the_same_frames() -> None:
    adapter = paper_adapter("xvla", torch.device("cpu"))
    frames = random_frames(adapter, 3, torch.Generator().manual_seed(2))
    sums, bank = serving_memory(adapter, frames), reference_memory(frames)
    assert sums.num_frames == bank.num_frames == 3
    X = random_tokens(adapter, torch.Generator().manual_seed(3))
    with torch.inference_mode():
        (fast, _), (slow, _) = adapter.step(X, [sums]), adapter.step(X, [bank])
    torch.testing.assert_close(fast.X_tilde, slow.X_tilde, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(fast.p, slow.p, rtol=1e-4, atol=1e-5)


def test_stats_and_repeats() -> None:
    stats = LatencyStats.from_samples([float(v) for v in range(1, 101)])
    assert stats.p50_ms == pytest.approx(50.5) and stats.max_ms == 100.0
    with pytest.raises(ValueError):
        Repeats(burn_in=-1, measured=3)


def test_report_from_a_saved_run_rewrites_the_outputs(quick_results: dict, tmp_path) -> None:
    saved = tmp_path / "saved.json"
    saved.write_text(json.dumps(quick_results))
    out = tmp_path / "report"
    command = [sys.executable, "-m", "taskanchor_bench.cli", "latency"]
    command += ["--report-from", str(saved), "--out", str(out)]
    done = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-4000:]
    rewritten = json.loads((out / "latency.json").read_text())
    assert rewritten["history_sweep"] == quick_results["history_sweep"]  # nothing re-measured
    assert "## Targets" in (out / "latency.md").read_text()
    assert (out / "history.png").stat().st_size > 0 and (out / "transports.png").stat().st_size > 0
