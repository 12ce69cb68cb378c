"""A real `redis-server` on a free loopback port, its data in a folder of the test's, so it can be
stopped and started again with its data (append-only file, as deploy/ configures it)."""

from __future__ import annotations

import contextlib
import shutil
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import redis

from support.server_process import free_port

START_TIMEOUT_S = 10.0


def redis_server_binary() -> str:
    """redis-server; scripts/system-deps.sh installs it."""
    found = shutil.which("redis-server")
    assert found, "redis-server is missing: run scripts/system-deps.sh"
    return found


@dataclass
class RedisProcess:
    directory: Path
    port: int = field(default_factory=free_port)
    process: subprocess.Popen | None = None

    @property
    def url(self) -> str:
        return f"redis://127.0.0.1:{self.port}/0"

    def client(self) -> redis.Redis:
        return redis.Redis(host="127.0.0.1", port=self.port)

    def start(self) -> None:
        argv = [
            redis_server_binary(),
            "--port", str(self.port),
            "--bind", "127.0.0.1",
            "--dir", str(self.directory),
            "--save", "",
            "--appendonly", "yes",
            "--appendfsync", "everysec",
        ]  # fmt: skip
        log = (self.directory / "redis.log").open("a")
        self.process = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + START_TIMEOUT_S
        while True:
            assert self.process.poll() is None, (self.directory / "redis.log").read_text()
            with contextlib.suppress(redis.ConnectionError):
                if self.client().ping():
                    return
            assert time.monotonic() < deadline, "redis-server did not start"
            time.sleep(0.02)

    def stop(self) -> None:
        """SIGTERM: Redis flushes its append-only file and exits."""
        if self.process is not None and self.process.poll() is None:
            self.process.terminate()
            self.process.wait(10)
        self.process = None


@contextlib.contextmanager
def running_redis(directory: Path) -> Iterator[RedisProcess]:
    directory.mkdir(parents=True, exist_ok=True)
    server = RedisProcess(directory)
    server.start()
    try:
        yield server
    finally:
        server.stop()
