"""The deployment of deploy/ as plain processes on loopback: redis-server, `taskanchor serve`
replicas with `--session-store redis://...`, and HAProxy with deploy/haproxy/haproxy.cfg itself.

`RedisRecorder` reads Redis's MONITOR stream and keeps what the commits wrote (the record fields
the Lua scripts set): every stored reply, by session and step, whichever replica wrote it.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from support.redis_process import RedisProcess
from support.server_process import free_port, wait_until_ready

REPO = Path(__file__).resolve().parents[2]
HAPROXY_CONFIG = REPO / "deploy" / "haproxy" / "haproxy.cfg"
VENV_BIN = Path(sys.executable).parent
REPLICAS = 3  # the servers deploy/haproxy/haproxy.cfg names without DNS


def haproxy_binary() -> str:
    """haproxy (in /usr/sbin, not on every PATH); scripts/system-deps.sh installs it."""
    found = shutil.which("haproxy") or shutil.which("haproxy", path="/usr/sbin:/usr/local/sbin")
    assert found, "haproxy is missing: run scripts/system-deps.sh"
    return found


@dataclass(kw_only=True)
class _LoopbackProcess:
    """A process serving HTTP on a loopback port of its own, its output in `log`."""

    log: Path
    port: int = field(default_factory=free_port)
    process: subprocess.Popen | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def _spawn(self, argv: Sequence[str], env: dict[str, str]) -> None:
        with self.log.open("a") as sink:
            self.process = subprocess.Popen(
                list(argv), env=env, stdout=sink, stderr=subprocess.STDOUT
            )

    def kill(self) -> None:
        """SIGKILL: no shutdown of any kind, as a crashed machine."""
        if self.process is not None and self.process.poll() is None:
            self.process.send_signal(signal.SIGKILL)
            self.process.wait(30)

    def stop(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.terminate()
            self.process.wait(30)

    def output(self) -> str:
        return self.log.read_text()


@dataclass(kw_only=True)
class Replica(_LoopbackProcess):
    name: str
    argv: Sequence[str]

    def start(self, wait: bool = True) -> None:
        env = {
            **os.environ,
            "PATH": f"{VENV_BIN}{os.pathsep}{os.environ.get('PATH', '')}",
            "TASKANCHOR_HTTP_PORT": str(self.port),
            "TASKANCHOR_THREADS": "1",
        }
        self._spawn(self.argv, env)
        if wait:
            self.wait_ready()

    def wait_ready(self) -> None:
        assert self.process is not None
        wait_until_ready(self.process, self.url, self.log)


@dataclass(kw_only=True)
class Proxy(_LoopbackProcess):
    replicas: Sequence[Replica]

    def start(self) -> None:
        env = {**os.environ, "TASKANCHOR_PROXY_BIND": f"127.0.0.1:{self.port}"}
        for number, replica in enumerate(self.replicas, start=1):
            env[f"TASKANCHOR_REPLICA_{number}"] = f"127.0.0.1:{replica.port}"
        argv = [haproxy_binary(), "-db", "-f", str(HAPROXY_CONFIG)]
        self._spawn(argv, env)
        deadline = time.monotonic() + 20
        while True:
            assert self.process.poll() is None, self.log.read_text()
            with contextlib.suppress(httpx.TransportError):
                if httpx.get(f"{self.url}/readyz", timeout=2).status_code == 200:
                    return
            assert time.monotonic() < deadline, f"the proxy got no replica ready:\n{self.output()}"
            time.sleep(0.1)

    def routes(self) -> dict[str, list[str]]:
        """Session id -> the replica that answered each of its act calls, in order."""
        routes: dict[str, list[str]] = defaultdict(list)
        for line in self.output().splitlines():
            match = re.match(r'(\S+) (\d+) \+?\d+ "POST /v1/sessions/([0-9a-f]+)/act ', line)
            if match and match.group(2) == "200":
                routes[match.group(3)].append(match.group(1))
        return routes

    def closed(self) -> set[str]:
        return set(re.findall(r'"DELETE /v1/sessions/([0-9a-f]+) ', self.output()))


def serve_argv(checkpoint: str, store: str, *extra: str) -> list[str]:
    return [
        "taskanchor", "serve", "--host", "127.0.0.1", "--no-grpc", "--checkpoint", checkpoint,
        "--session-store", store, "--log-level", "warning", *extra,
    ]  # fmt: skip


@dataclass
class Fleet:
    redis: RedisProcess
    replicas: list[Replica]
    proxy: Proxy

    def replica(self, name: str) -> Replica:
        return next(r for r in self.replicas if r.name == name)


@contextlib.contextmanager
def running_fleet(
    redis: RedisProcess, checkpoint: str, directory: Path, *extra: str
) -> Iterator[Fleet]:
    """`REPLICAS` replicas on `redis` (started in parallel) behind HAProxy, stopped after."""
    argv = serve_argv(checkpoint, redis.url, *extra)
    replicas = [
        Replica(name=f"replica{n}", argv=argv, log=directory / f"replica{n}.log")
        for n in range(1, REPLICAS + 1)
    ]
    proxy = Proxy(replicas=replicas, log=directory / "haproxy.log")
    try:
        for replica in replicas:
            replica.start(wait=False)
        for replica in replicas:
            replica.wait_ready()
        proxy.start()
        yield Fleet(redis, replicas, proxy)
    finally:
        proxy.stop()
        for replica in replicas:
            replica.kill()


# ---- what the commits wrote, from Redis's MONITOR stream ---------------------------------------

_ARGUMENT = re.compile(rb'"((?:[^"\\]|\\.)*)"')
_ESCAPES = {b"n": b"\n", b"r": b"\r", b"t": b"\t", b"a": b"\a", b"b": b"\b"}


def _unescape(quoted: bytes) -> bytes:
    """An argument as MONITOR quotes it (sdscatrepr) back to its bytes."""
    out, i = bytearray(), 0
    while i < len(quoted):
        if quoted[i] != ord("\\"):
            out.append(quoted[i])
            i += 1
        elif quoted[i + 1 : i + 2] == b"x":
            out.append(int(quoted[i + 2 : i + 4], 16))
            i += 4
        else:
            char = quoted[i + 1 : i + 2]
            out += _ESCAPES.get(char, char)
            i += 2
    return bytes(out)


@dataclass(frozen=True)
class StoredStep:
    step: int
    actions: np.ndarray
    coordinate: float | None
    memory_frames: int


class RedisRecorder:
    """Every record the scripts wrote: the sessions' (instruction, seed) and their steps."""

    def __init__(self, port: int) -> None:
        self._socket = socket.create_connection(("127.0.0.1", port))
        self._socket.sendall(b"MONITOR\r\n")
        self.sessions: dict[str, tuple[str, int]] = {}  # id -> (instruction, seed)
        self.steps: dict[str, list[StoredStep]] = defaultdict(list)  # in commit order
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self._socket.shutdown(socket.SHUT_RDWR)
        self._socket.close()
        self._thread.join(10)

    def committed(self) -> int:
        return sum(len(steps) for steps in self.steps.values())

    def episodes(self) -> dict[tuple[str, int], list[StoredStep]]:
        """(instruction, seed) -> its stored steps in order."""
        return {self.sessions[sid]: steps for sid, steps in self.steps.items()}

    def _read(self) -> None:
        with contextlib.suppress(OSError, ValueError), self._socket.makefile("rb") as stream:
            for line in stream:
                self._parse(line.rstrip(b"\r\n"))

    def _parse(self, line: bytes) -> None:
        if b' lua] "HSET" "taskanchor:{' not in line:
            return
        args = [_unescape(a) for a in _ARGUMENT.findall(line)]
        key, pairs = args[1].decode(), args[2:]
        if not key.endswith(":record"):
            return
        session_id = key.split("{", 1)[1].split("}", 1)[0]
        fields = dict(zip(pairs[::2], pairs[1::2], strict=True))
        if b"meta" in fields:
            meta = json.loads(fields[b"meta"])
            self.sessions[session_id] = (meta["instruction"], meta["seed"])
        reply = json.loads(fields[b"state"])["reply"] if b"state" in fields else None
        if reply is not None:
            actions = np.frombuffer(fields[b"actions"], "<f4").reshape(reply["shape"])
            self.steps[session_id].append(
                StoredStep(reply["step"], actions, reply["coordinate"], reply["memory_frames"])
            )


def assert_same_episodes(
    got: dict[tuple[str, int], list[StoredStep]],
    expected: dict[tuple[str, int], list[StoredStep]],
) -> None:
    """Each episode's stored steps are 0, 1, ... once each, with the expected replies."""
    assert set(got) == set(expected)
    for episode, steps in got.items():
        assert [s.step for s in steps] == list(range(len(steps))), episode
        assert [s.memory_frames for s in steps] == [s.step + 1 for s in steps], episode
        reference = expected[episode]
        assert len(steps) == len(reference), episode
        for step, want in zip(steps, reference, strict=True):
            np.testing.assert_allclose(step.actions, want.actions, rtol=1e-5, atol=1e-5)
            assert abs(step.coordinate - want.coordinate) <= 1e-5, (episode, step.step)


def session_json(url: str, session_id: str) -> Any:
    return httpx.get(f"{url}/v1/sessions/{session_id}", timeout=10).json()
