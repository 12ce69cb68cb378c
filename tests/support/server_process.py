"""A server in a process of its own: free ports, and waiting until it answers /readyz."""

from __future__ import annotations

import contextlib
import socket
import subprocess
import time
from pathlib import Path

import httpx

READY_TIMEOUT_S = 90.0


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def server_errors(http_url: str) -> list[str]:
    """The server's 5xx counters as their /metrics lines. Read them before and after the work a
    test checks: /readyz answers 503 while the model loads, which `wait_until_ready` sees."""
    return [
        line for line in httpx.get(f"{http_url}/metrics").text.splitlines()
        if line.startswith("taskanchor_requests_total{") and 'status="5' in line
    ]  # fmt: skip


def wait_until_ready(process: subprocess.Popen, http_url: str, log: Path) -> None:
    """Poll `GET /readyz` until 200; fail with the server's log if it exits or times out."""
    deadline = time.monotonic() + READY_TIMEOUT_S
    while True:
        assert process.poll() is None, f"the server exited:\n{log.read_text()}"
        assert time.monotonic() < deadline, f"the server did not get ready:\n{log.read_text()}"
        with contextlib.suppress(httpx.TransportError):
            if httpx.get(f"{http_url}/readyz", timeout=2).status_code == 200:
                return
        time.sleep(0.1)
