"""Shared by the sim-client tests: a live `taskanchor serve` with the default policy, in a
process of its own as a lab runs it, and a way to run `taskanchor-sim` as a user does."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest
from support.server_process import free_port, wait_until_ready

VENV_BIN = Path(sys.executable).parent


@dataclass(frozen=True)
class ServedPolicy:
    """A running `taskanchor serve`: its addresses and what it reports."""

    process: subprocess.Popen
    http_url: str  # http://127.0.0.1:P
    grpc_url: str  # grpc://127.0.0.1:Q
    log: Path

    def url(self, transport: str) -> str:
        return self.grpc_url if transport == "grpc" else self.http_url

    def metadata(self) -> dict[str, Any]:
        return httpx.get(f"{self.http_url}/v1/metadata", timeout=10).json()

    def active_sessions(self) -> int:
        """The server's open sessions, from its Prometheus gauge."""
        for line in httpx.get(f"{self.http_url}/metrics", timeout=10).text.splitlines():
            if line.startswith("taskanchor_active_sessions "):
                return int(float(line.split()[1]))
        raise AssertionError("the server's /metrics has no taskanchor_active_sessions")


@contextlib.contextmanager
def serve_policy(log: Path, checkpoint: str = "default") -> Iterator[ServedPolicy]:
    """`taskanchor serve` on free ports with one torch thread; ready once /readyz answers."""
    http_port, grpc_port = free_port(), free_port()
    argv = [
        str(VENV_BIN / "taskanchor"),
        "serve",
        "--checkpoint",
        checkpoint,
        "--host",
        "127.0.0.1",
        "--http-port",
        str(http_port),
        "--grpc-port",
        str(grpc_port),
        "--threads",
        "1",  # two torch threads on this shared machine are far slower than one
        "--shutdown-grace-s",
        "1",
    ]
    with log.open("w") as sink:
        process = subprocess.Popen(argv, stdout=sink, stderr=subprocess.STDOUT)
    served = ServedPolicy(
        process, f"http://127.0.0.1:{http_port}", f"grpc://127.0.0.1:{grpc_port}", log
    )
    try:
        wait_until_ready(process, served.http_url, log)
        yield served
    finally:
        process.terminate()
        try:
            process.wait(30)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(30)


@pytest.fixture(scope="session")
def policy_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServedPolicy]:
    """One default-policy server for the whole run (the tests close their sessions)."""
    with serve_policy(tmp_path_factory.mktemp("serve") / "serve.log") as served:
        yield served


@pytest.fixture
def start_policy_server(tmp_path: Path) -> Callable[..., contextlib.AbstractContextManager]:
    """start_policy_server(checkpoint="default"): a server of the test's own, for tests that
    stop or break it, or serve another checkpoint."""
    return lambda checkpoint="default": serve_policy(tmp_path / "own-serve.log", checkpoint)


def sim_command(args: Sequence[str]) -> list[str]:
    """The argv of `taskanchor-sim ARGS` from this environment."""
    return [str(VENV_BIN / "taskanchor-sim"), *args]


@pytest.fixture
def run_sim() -> Callable[..., subprocess.CompletedProcess[str]]:
    """run_sim(args, timeout=120): `taskanchor-sim ARGS` to completion, output captured."""

    def run(args: Sequence[str], timeout: float = 120) -> subprocess.CompletedProcess[str]:
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        return subprocess.run(
            sim_command(args), capture_output=True, text=True, timeout=timeout, env=env
        )

    return run


@pytest.fixture
def sim_argv() -> Callable[[Sequence[str]], list[str]]:
    """sim_argv(args): the argv of `taskanchor-sim ARGS`, for tests that run it themselves."""
    return sim_command
