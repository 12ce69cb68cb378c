"""benchmarks/gpu.sh, as a CUDA machine would run it, here as its CPU dry run at tiny shapes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "gpu.sh"


def test_the_gpu_script_dry_run_writes_every_table(tmp_path):
    env = {**os.environ, "OUT": str(tmp_path), "BIN": str(Path(sys.executable).parent)}
    done = subprocess.run(
        ["bash", str(SCRIPT), "--dry-run"], env=env, capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, done.stderr[-3000:]
    report = json.loads((tmp_path / "gpu.json").read_text())
    assert report["dry_run"] is True
    assert {(r["preset"], r["frames"], r["batch"]) for r in report["adapter"]} == {
        (p, f, b) for p in ("pi05", "xvla") for f in (2, 5) for b in (1, 2)
    }
    assert {r["batch"] for r in report["policy"]} == {1, 2}
    assert report["capacity"]["transports"]["http"]["robots_served"] == 1
    page = (tmp_path / "gpu.md").read_text()
    assert "**Dry run**" in page and "## Capacity" in page and "| xvla | 5 | 2 |" in page


def test_without_a_cuda_device_the_script_says_so(tmp_path):
    env = {**os.environ, "OUT": str(tmp_path), "BIN": str(Path(sys.executable).parent)}
    env["CUDA_VISIBLE_DEVICES"] = ""
    done = subprocess.run(["bash", str(SCRIPT)], env=env, capture_output=True, text=True)
    assert done.returncode == 1
    assert "no CUDA device here; --dry-run runs it on the CPU" in done.stderr
