"""A soak against a live `taskanchor serve`: concurrent sessions step through their episodes over
HTTP msgpack while 5 % of the steps are sent twice and 2 % of the requests are dropped on the
wire (half a body, or a whole one whose reply is never read) and then retried. At the end every
session holds exactly one memory frame per distinct step, every duplicate got the identical
reply, and the server counted no 5xx. Latency (p50, p99) and throughput are printed and written
to SOAK_RESULTS when that names a file (benchmarks/results/soak.md records a run)."""

from __future__ import annotations

import json
import os
import socket
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import numpy as np
import pytest
from support.server_process import server_errors
from support.tiny_policy import tiny_observation

from taskanchor_client import codec

MSGPACK = {"content-type": "application/msgpack"}
DUPLICATES, DROPS = 0.05, 0.02


@dataclass
class Episode:
    session_id: str
    latencies_s: list[float] = field(default_factory=list)
    duplicates: int = 0
    drops: int = 0


def _drop(url: str, path: str, body: bytes, half: bool) -> None:
    """Send the request on a raw socket and close it: mid-body, or before reading the reply."""
    host, port = url.removeprefix("http://").split(":")
    sent = body[: len(body) // 2] if half else body
    head = (
        f"POST {path} HTTP/1.1\r\nHost: {host}\r\nContent-Type: application/msgpack\r\n"
        f"Content-Length: {len(body)}\r\n\r\n"
    )
    with socket.create_connection((host, int(port))) as connection:
        connection.sendall(head.encode() + sent)


def _episode(url: str, index: int, steps: int) -> Episode:
    rng = np.random.default_rng(index)
    with httpx.Client(base_url=url, timeout=60.0) as client:
        created = client.post(
            "/v1/sessions", content=codec.packb({"instruction": "stack"}), headers=MSGPACK
        )
        assert created.status_code == 201, created.text
        episode = Episode(codec.unpackb(created.content)["session_id"])
        path = f"/v1/sessions/{episode.session_id}/act"
        for step in range(steps):
            body = codec.packb({"step": step, "observation": tiny_observation(rng)})
            if rng.random() < DROPS:
                _drop(url, path, body, half=bool(rng.integers(2)))
                episode.drops += 1
            started = time.perf_counter()
            reply = client.post(path, content=body, headers=MSGPACK)
            episode.latencies_s.append(time.perf_counter() - started)
            assert reply.status_code == 200, reply.content
            first = codec.unpackb(reply.content)
            if rng.random() < DUPLICATES:
                again = codec.unpackb(client.post(path, content=body, headers=MSGPACK).content)
                assert again["replayed"] is True
                np.testing.assert_array_equal(again["actions"], first["actions"])
                assert (again["coordinate"], again["memory_frames"], again["timing_ms"]) == (
                    first["coordinate"], first["memory_frames"], first["timing_ms"],
                )  # fmt: skip
                episode.duplicates += 1
    return episode


def soak(url: str, sessions: int, steps: int) -> dict[str, float]:
    before = server_errors(url)
    started = time.perf_counter()
    with ThreadPoolExecutor(sessions) as pool:
        episodes = list(pool.map(lambda i: _episode(url, i, steps), range(sessions)))
    wall_s = time.perf_counter() - started
    for episode in episodes:
        info = httpx.get(f"{url}/v1/sessions/{episode.session_id}").json()
        assert (info["memory_frames"], info["next_step"]) == (steps, steps), info
    assert server_errors(url) == before
    latencies = np.array([s for e in episodes for s in e.latencies_s]) * 1000.0
    return {
        "sessions": sessions,
        "steps": steps,
        "duplicates": sum(e.duplicates for e in episodes),
        "dropped": sum(e.drops for e in episodes),
        "p50_ms": float(np.percentile(latencies, 50)),
        "p99_ms": float(np.percentile(latencies, 99)),
        "steps_per_s": sessions * steps / wall_s,
        "wall_s": wall_s,
    }


def _report(result: dict[str, float]) -> None:
    print(json.dumps(result))
    target = os.environ.get("SOAK_RESULTS")
    if target:
        Path(target).write_text(json.dumps(result, indent=2) + "\n")


@pytest.fixture
def server(spawn_server, tiny_checkpoint):
    argv = ["taskanchor", "serve", "--checkpoint", str(tiny_checkpoint), "--no-grpc"]
    with spawn_server(argv) as s:
        yield s


def test_a_short_soak_loses_and_doubles_nothing(server):
    result = soak(server.http_url, sessions=8, steps=10)
    assert "Traceback" not in server.output()
    _report(result)


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_soak_32_sessions_of_40_steps(server):
    result = soak(server.http_url, sessions=32, steps=40)
    assert result["duplicates"] > 0 and result["dropped"] > 0  # both faults were injected
    assert "Traceback" not in server.output()
    _report(result)
