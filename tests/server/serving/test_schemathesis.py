"""Schemathesis (the CLI, every check) against a live `taskanchor serve` of the tiny checkpoint:
its own /openapi.json, JSON and msgpack bodies (support.schemathesis_hooks), the examples,
coverage, fuzzing and stateful phases (the document's links lead from a created session to its
act calls). Passes when no check fails (no server error, no schema violation either way) and the
server's own request counter shows no 5xx afterwards."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from support.server_process import server_errors

TESTS = Path(__file__).resolve().parents[2]
ST = Path(sys.executable).parent / "st"


def _schemathesis(server, tmp_path: Path, max_examples: int) -> dict:
    """Run `st run` against the server; its JSON report."""
    bodies = tmp_path / "msgpack-bodies.log"
    env = {
        **os.environ,
        "PYTHONPATH": str(TESTS),
        "SCHEMATHESIS_HOOKS": "support.schemathesis_hooks",
        "MSGPACK_BODIES_LOG": str(bodies),
    }
    argv = [
        str(ST), "run", f"{server.http_url}/openapi.json", "--checks", "all",
        "--max-examples", str(max_examples), "--seed", "29", "--workers", "1",
        "--report", "json", "--report-dir", str(tmp_path / "report"),
    ]  # fmt: skip
    run = subprocess.run(argv, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=1500)
    assert run.returncode == 0, run.stdout[-6000:] + run.stderr[-2000:]
    (report,) = (tmp_path / "report").glob("*.json")
    result = json.loads(report.read_text())
    result["msgpack_bodies"] = len(bodies.read_text().splitlines())
    return result


def _check(server, tmp_path: Path, max_examples: int, at_least: int) -> None:
    before = server_errors(server.http_url)
    result = _schemathesis(server, tmp_path, max_examples)
    cases = result["test_cases"]
    assert cases["generated"] >= at_least, cases
    assert (cases["with_failures"], cases["errored"], result["failures"]) == (0, 0, [])
    assert result["operations"]["tested"] == result["operations"]["total"] == 9
    assert result["msgpack_bodies"] >= 100  # both encodings were sent
    assert server_errors(server.http_url) == before
    assert "Traceback" not in server.output()


@pytest.fixture
def server(spawn_server, tiny_checkpoint):
    with spawn_server(
        ["taskanchor", "serve", "--checkpoint", str(tiny_checkpoint), "--no-grpc"]
    ) as s:
        yield s


def test_schemathesis_finds_nothing_in_1000_cases(server, tmp_path):
    _check(server, tmp_path, max_examples=40, at_least=1000)


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_schemathesis_finds_nothing_in_a_long_run(server, tmp_path):
    _check(server, tmp_path, max_examples=1000, at_least=10_000)
