"""Server processes the transport and concurrency sections talk to: the real `taskanchor serve`,
the same server around a model that does no work (`stub_server`) and the echo server
(`echo_server`), each a child process on loopback ports of its own.

A child's output goes to a log file, so the benchmark's own stdout stays clean (it may be the
JSON); when a child fails to get ready its log tail is in the error.
"""

from __future__ import annotations

import contextlib
import dataclasses
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx

HOST = "127.0.0.1"
READY_TIMEOUT_S = 180.0
STOP_TIMEOUT_S = 15.0


def free_port() -> int:
    """A loopback port free right now (the OS's choice)."""
    with socket.socket() as sock:
        sock.bind((HOST, 0))
        return sock.getsockname()[1]


@dataclass(frozen=True)
class Endpoints:
    http_port: int
    grpc_port: int
    pid: int | None = None  # the server's process, once started

    @property
    def http_url(self) -> str:
        return f"http://{HOST}:{self.http_port}"

    @property
    def grpc_target(self) -> str:
        return f"{HOST}:{self.grpc_port}"

    @property
    def websocket_url(self) -> str:
        return f"ws://{HOST}:{self.http_port}/openpi"


@dataclass(frozen=True)
class PolicyServerSettings:
    """The flags of one `taskanchor serve`; max_batch_size 1 turns batching off."""

    device: str
    threads: int
    max_batch_size: int = 16
    max_wait_ms: float = 2.0

    def __post_init__(self) -> None:
        if self.threads < 1 or self.max_batch_size < 1 or self.max_wait_ms < 0:
            raise ValueError("threads and max_batch_size must be >= 1, max_wait_ms >= 0")

    def model_flags(self) -> list[str]:
        return [
            "--device", self.device,
            "--threads", str(self.threads),
            "--max-batch-size", str(self.max_batch_size),
            "--max-wait-ms", str(self.max_wait_ms),
        ]  # fmt: skip

    def command(self, endpoints: Endpoints) -> list[str]:
        listen = ["--host", HOST, "--http-port", str(endpoints.http_port)]
        listen += ["--grpc-port", str(endpoints.grpc_port)]
        quiet = ["--shutdown-grace-s", "1", "--log-level", "warning"]
        serve = [sys.executable, "-m", "taskanchor.cli", "serve"]
        return [*serve, *listen, *self.model_flags(), *quiet]

    def command_line(self) -> str:
        """The server's command as a user would type it (the ports vary per run)."""
        return "taskanchor serve " + " ".join(self.model_flags())


def _wait_ready(process: subprocess.Popen, url: str, log: Path) -> None:
    deadline = time.monotonic() + READY_TIMEOUT_S
    while time.monotonic() < deadline:
        if process.poll() is not None:
            break
        with contextlib.suppress(httpx.TransportError):
            if httpx.get(f"{url}/readyz", timeout=2.0).status_code == 200:
                return
        time.sleep(0.05)
    tail = log.read_text(errors="replace")[-2000:]
    raise RuntimeError(f"server {url} did not get ready (exit code {process.poll()}):\n{tail}")


@contextlib.contextmanager
def _child(args: list[str], endpoints: Endpoints) -> Iterator[Endpoints]:
    with tempfile.TemporaryDirectory(prefix="taskanchor-bench-") as folder:
        log = Path(folder) / "server.log"
        with log.open("wb") as out:
            process = subprocess.Popen(args, stdout=out, stderr=subprocess.STDOUT)
        try:
            _wait_ready(process, endpoints.http_url, log)
            yield dataclasses.replace(endpoints, pid=process.pid)
        finally:
            process.terminate()
            try:
                process.wait(STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()


@contextlib.contextmanager
def policy_server(settings: PolicyServerSettings) -> Iterator[Endpoints]:
    """`taskanchor serve` with the shipped default policy, ready (model loaded and warm)."""
    endpoints = Endpoints(free_port(), free_port())
    with _child(settings.command(endpoints), endpoints) as ready:
        yield ready


@contextlib.contextmanager
def echo_server() -> Iterator[Endpoints]:
    """The transport floor (`echo_server`), ready; give it its replies with `store_replies`."""
    endpoints = Endpoints(free_port(), free_port())
    command = [
        sys.executable, "-m", "taskanchor_bench.latency.echo_server",
        "--host", HOST,
        "--http-port", str(endpoints.http_port),
        "--grpc-port", str(endpoints.grpc_port),
    ]  # fmt: skip
    with _child(command, endpoints) as ready:
        yield ready


@contextlib.contextmanager
def stub_server(settings: PolicyServerSettings) -> Iterator[Endpoints]:
    """The real server around a policy that does no work (`stub_server`), same batching."""
    endpoints = Endpoints(free_port(), free_port())
    command = [
        sys.executable, "-m", "taskanchor_bench.latency.stub_server",
        "--host", HOST,
        "--http-port", str(endpoints.http_port),
        "--grpc-port", str(endpoints.grpc_port),
        "--max-batch-size", str(settings.max_batch_size),
        "--max-wait-ms", str(settings.max_wait_ms),
    ]  # fmt: skip
    with _child(command, endpoints) as ready:
        yield ready
