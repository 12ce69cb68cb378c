"""What the Redis session store, HAProxy and failover cost (issue 26; results/scale.md).

1. Bytes written to Redis per act step (Redis's own `total_net_input_bytes`), and the time a
   replica with an empty cache takes to pick a session up (snapshot + logged frames read and
   folded), for several snapshot intervals K, with the default policy's memory.
2. Act round trips (p50/p99) with the Redis store vs the in-process store, for a stub model (the
   default policy's metadata and memory sizes, no computation) and the default policy.
3. Act round trips through HAProxy vs direct, and act calls per second of one replica.

    python -m taskanchor_bench.scale --out benchmarks/results/scale.md
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import multiprocessing
import os
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import redis
import torch

from taskanchor.adapter import RunningSums
from taskanchor.policy import Policy, PolicyInput, PolicyOutput, load_policy
from taskanchor.serving import (
    ApiKeys,
    ModelConfig,
    PolicyServer,
    ServerConfig,
    Session,
    SessionLimits,
    StepReply,
    checkpoint_loader,
    step_noise_seed,
)
from taskanchor.serving.redis_store import RedisSessionStore
from taskanchor_bench.latency.machine import cpu_model, git_state, now_utc
from taskanchor_bench.latency.stub_server import StubPolicy
from taskanchor_client import codec

REPOSITORY = Path(__file__).resolve().parents[2]
HAPROXY_CONFIG = REPOSITORY / "deploy" / "haproxy" / "haproxy.cfg"
INSTRUCTION = "put the block back where it was"
INTERVALS = (1, 8, 16, 32, 64)
STEPS = 63  # so the log holds K - 1 frames (the most a pick-up folds) for K = 8 .. 64
MSGPACK = {"content-type": "application/msgpack"}


class MemoryStub(StubPolicy):
    """The stub model with the default policy's memory: running sums of its size, and a frame
    of its size each step, so the store writes what it writes for the real model."""

    def __init__(self, policy: Policy) -> None:
        super().__init__(policy.metadata)
        self._empty = policy.new_memory()
        config = policy.adapter.config
        self._frame = bytes(4 * config.tokens_per_frame * config.d_b)

    @classmethod
    def of_default_policy(cls) -> MemoryStub:
        return cls(load_policy("default"))

    def new_memory(self) -> RunningSums:
        return self._empty

    def memory_nbytes(self, memory: RunningSums) -> int:
        return memory.nbytes

    def act_batch(self, inputs: Sequence[PolicyInput]) -> list[PolicyOutput]:
        outputs = super().act_batch(inputs)
        return [
            dataclasses.replace(
                output, memory=memory, memory_frames=memory.frames, frame=self._frame
            )
            for output, memory in zip(outputs, (self._next(i.memory) for i in inputs), strict=True)
        ]

    @staticmethod
    def _next(memory: RunningSums) -> RunningSums:
        return RunningSums(memory.s1, memory.s2, 0, memory.frames + 1)

    def memory_to_bytes(self, memory: RunningSums) -> bytes:
        return memory.to_bytes()

    def memory_from_bytes(self, blob: bytes) -> RunningSums:
        return RunningSums.from_bytes(blob)

    def fold_frames(self, memory: RunningSums, frames: Sequence[bytes]) -> RunningSums:
        return RunningSums(memory.s1, memory.s2, 0, memory.frames + len(frames))


# ---- processes: redis-server, servers, HAProxy ------------------------------------------------


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _wait(check: Any, what: str, timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    while True:
        with contextlib.suppress(Exception):
            if check():
                return
        if time.monotonic() > deadline:
            raise TimeoutError(f"{what} did not start")
        time.sleep(0.05)


@contextlib.contextmanager
def _ready(url: str, what: str, wait_exit: Callable[[], Any], process: Any) -> Iterator[None]:
    """Until the block ends: `process` answers GET /readyz at `url`; SIGTERM after."""
    try:
        _wait(lambda: httpx.get(f"{url}/readyz").status_code == 200, what)
        yield
    finally:
        process.terminate()
        wait_exit()


@contextlib.contextmanager
def redis_server(directory: Path) -> Iterator[int]:
    port = _free_port()
    argv = ["redis-server", "--port", str(port), "--bind", "127.0.0.1", "--dir", str(directory)]
    argv += ["--save", "", "--appendonly", "yes", "--appendfsync", "everysec"]
    process = subprocess.Popen(argv, stdout=subprocess.DEVNULL)
    try:
        _wait(redis.Redis(port=port).ping, "redis-server")
        yield port
    finally:
        process.terminate()
        process.wait(10)


def _serve(model: str, store: str, port: int) -> None:
    torch.set_num_threads(1)
    loader = MemoryStub.of_default_policy if model == "stub" else None
    config = ServerConfig(
        host="127.0.0.1",
        http_port=port,
        grpc_port=None,
        shutdown_grace_s=1.0,
        model=ModelConfig(device="cpu", threads=1),
        session_store=store,
    )

    async def main() -> None:
        stop = asyncio.Event()
        asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, stop.set)
        await PolicyServer(config, loader or checkpoint_loader(config.model), ApiKeys()).run(stop)

    asyncio.run(main())


@contextlib.contextmanager
def policy_server(model: str, store: str) -> Iterator[str]:
    """A server of `model` ("stub" or "default") on `store`, in a process of its own."""
    port = _free_port()
    process = multiprocessing.get_context("spawn").Process(target=_serve, args=(model, store, port))
    process.start()
    with _ready(f"http://127.0.0.1:{port}", "the server", lambda: process.join(30), process):
        yield f"http://127.0.0.1:{port}"


@contextlib.contextmanager
def haproxy(replica: str) -> Iterator[str]:
    """deploy/haproxy/haproxy.cfg with its three servers all at `replica` (host:port)."""
    port = _free_port()
    env = {**os.environ, "TASKANCHOR_PROXY_BIND": f"127.0.0.1:{port}"}
    env.update({f"TASKANCHOR_REPLICA_{n}": replica for n in (1, 2, 3)})
    binary = shutil.which("haproxy") or shutil.which("haproxy", path="/usr/sbin")
    argv = [str(binary), "-db", "-f", str(HAPROXY_CONFIG)]
    process = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL)
    with _ready(f"http://127.0.0.1:{port}", "haproxy", lambda: process.wait(10), process):
        yield f"http://127.0.0.1:{port}"


# ---- 1: bytes per step and pick-up time, at the store ------------------------------------------


def _episode(policy: Policy, steps: int) -> list[PolicyOutput]:
    rng = np.random.default_rng(0)
    memory, outputs = policy.new_memory(), []
    for step in range(steps):
        images = {
            c.name: rng.integers(0, 256, (c.height, c.width, 3), np.uint8)
            for c in policy.metadata.cameras
        }
        state = rng.standard_normal(policy.metadata.state_dim).astype(np.float32)
        inputs = PolicyInput(images, state, INSTRUCTION, memory, step_noise_seed(1, step))
        (output,) = policy.act_batch([inputs])
        memory = output.memory
        outputs.append(output)
    return outputs


def _record(session: Session, output: PolicyOutput, policy: Policy) -> Session:
    reply = StepReply(
        session.session_id,
        session.next_step,
        output.actions,
        output.coordinate,
        output.memory_frames,
        output.timing_ms,
    )
    return dataclasses.replace(
        session,
        memory=output.memory,
        memory_nbytes=policy.memory_nbytes(output.memory),
        memory_frames=output.memory_frames,
        next_step=session.next_step + 1,
        last_coordinate=output.coordinate,
        last_reply=reply,
        last_observation_digest="0" * 64,
        frame=output.frame,
    )


async def _store_costs(port: int, policy: Policy, interval: int, outputs) -> dict[str, float]:
    url = f"redis://127.0.0.1:{port}/0"
    client = redis.Redis(port=port)
    client.flushall()
    writer = RedisSessionStore(url, SessionLimits(), interval)
    await writer.bind(policy)
    memory = policy.new_memory()
    session = Session("0" * 32, INSTRUCTION, 1, None, memory, policy.memory_nbytes(memory))
    session = await writer.add(session)
    session = await writer.replace(_record(session, outputs[0], policy))  # loads the script
    client.config_resetstat()  # zeroes the byte counter too: read it after
    before = client.info("stats")["total_net_input_bytes"]
    for output in outputs[1:]:
        session = await writer.replace(_record(session, output, policy))
    written = client.info("stats")["total_net_input_bytes"] - before
    commit_us = client.info("commandstats")["cmdstat_evalsha"]["usec_per_call"]
    pickups = []
    for _ in range(10):
        reader = RedisSessionStore(url, SessionLimits(), interval)
        await reader.bind(policy)
        await reader.check()  # connected: the pick-up is the reads and the fold
        started = time.perf_counter()
        picked = await reader.get(session.session_id)
        pickups.append((time.perf_counter() - started) * 1000.0)
        assert torch.equal(picked.memory.s1, session.memory.s1)
        await reader.close()
    await writer.close()
    return {
        "bytes_per_step": written / (len(outputs) - 1),
        "logged_frames": client.llen(f"taskanchor:{{{session.session_id}}}:frames"),
        "pickup_ms": float(np.median(pickups)),
        "commit_us": commit_us,
    }


# ---- 2, 3: round trips and throughput over HTTP ------------------------------------------------


def _observation(rng: np.random.Generator) -> dict[str, Any]:
    images = {n: rng.integers(0, 256, (96, 96, 3), np.uint8) for n in ("main", "wrist")}
    return {"images": images, "state": rng.standard_normal(5).astype(np.float32)}


def _session(client: httpx.Client, seed: int) -> str:
    body = codec.packb({"instruction": INSTRUCTION, "seed": seed})
    return codec.unpackb(client.post("/v1/sessions", content=body, headers=MSGPACK).content)[
        "session_id"
    ]


def round_trips(url: str, calls: int, warmup: int = 10) -> dict[str, float]:
    """p50/p99 in ms of `calls` act steps of one session, one after another."""
    rng = np.random.default_rng(0)
    bodies = [_observation(rng) for _ in range(8)]
    with httpx.Client(base_url=url, timeout=60) as client:
        session_id = _session(client, 0)
        times = []
        for step in range(warmup + calls):
            body = codec.packb({"step": step, "observation": bodies[step % len(bodies)]})
            started = time.perf_counter()
            reply = client.post(f"/v1/sessions/{session_id}/act", content=body, headers=MSGPACK)
            elapsed = (time.perf_counter() - started) * 1000.0
            assert reply.status_code == 200, reply.content
            if step >= warmup:
                times.append(elapsed)
    return {"p50": float(np.percentile(times, 50)), "p99": float(np.percentile(times, 99))}


def throughput(url: str, sessions: int, steps: int) -> float:
    """Act calls per second of `sessions` concurrent sessions."""

    def episode(seed: int) -> None:
        rng = np.random.default_rng(seed)
        with httpx.Client(base_url=url, timeout=60) as client:
            session_id = _session(client, seed)
            for step in range(steps):
                body = codec.packb({"step": step, "observation": _observation(rng)})
                client.post(f"/v1/sessions/{session_id}/act", content=body, headers=MSGPACK)

    threads = [threading.Thread(target=episode, args=(seed,)) for seed in range(sessions)]
    started = time.perf_counter()
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    return sessions * steps / (time.perf_counter() - started)


# ---- the report ---------------------------------------------------------------------------------


def measure(calls: int, default_calls: int) -> dict[str, Any]:
    torch.set_num_threads(1)
    policy = load_policy("default", device="cpu")
    outputs = _episode(policy, STEPS)
    results: dict[str, Any] = {"memory_bytes": policy.memory_nbytes(policy.new_memory())}
    results["frame_bytes"] = len(outputs[0].frame)
    with tempfile.TemporaryDirectory() as directory, redis_server(Path(directory)) as port:
        results["store"] = {
            k: asyncio.run(_store_costs(port, policy, k, outputs)) for k in INTERVALS
        }
        store = f"redis://127.0.0.1:{port}/0"
        latency: dict[str, dict[str, float]] = {}
        for model, n in (("stub", calls), ("default", default_calls)):
            for name, where in (("memory", "memory"), ("redis", store)):
                with policy_server(model, where) as url:
                    latency[f"{model}/{name}"] = round_trips(url, n)
                    if model == "stub" and name == "redis":
                        with haproxy(url.removeprefix("http://")) as proxy:
                            latency["stub/redis/proxy"] = round_trips(proxy, n)
                    if model == "default" and name == "redis":
                        results["calls_per_s"] = throughput(url, sessions=8, steps=25)
        results["latency"] = latency
    return results


def render(results: dict[str, Any], command: str) -> str:
    memory, frame = results["memory_bytes"], results["frame_bytes"]
    lines = [
        "# Scale: the Redis session store, HAProxy and failover",
        "",
        f"Command: `{command}`  ",
        f"Machine: {cpu_model()}, {os.cpu_count()} cores (shared); torch 1 thread; "
        f"{_version('redis-server')}, "
        f"{_version('haproxy')}  ",
        f"Date: {now_utc()}; commit {_commit()}",
        "",
        f"The default policy's memory: {memory:,} bytes of running sums; one step's frame "
        f"(Phi tokens, raw float32): {frame:,} bytes ({100 * frame / memory:.1f} % of the memory).",
        "",
        "## Bytes written to Redis per act step, and a session's pick-up by another replica",
        "",
        f"An episode of {STEPS} steps committed through `RedisSessionStore` (Redis's "
        "`total_net_input_bytes` over steps 1..62, commands and protocol included). Pick-up: "
        "a replica with an empty cache reads snapshot + log in one transaction and folds the "
        "log (median of 10), after 63 steps, when the log holds 63 mod K frames.",
        "",
        "Redis's time per commit: `INFO commandstats`, EVALSHA usec_per_call (its single thread).",
        "",
        "| snapshot every K | bytes / step | % of the memory | commit µs in Redis "
        "| frames folded | pick-up ms |",
        "|---:|---:|---:|---:|---:|---:|",
    ]
    for k, row in results["store"].items():
        lines.append(
            f"| {k} | {row['bytes_per_step']:,.0f} | {100 * row['bytes_per_step'] / memory:.1f} | "
            f"{row['commit_us']:.0f} | {row['logged_frames']} | {row['pickup_ms']:.2f} |"
        )
    latency = results["latency"]
    lines += [
        "",
        "## Act round trips (HTTP, msgpack, one session, loopback)",
        "",
        "| model | store | path | p50 ms | p99 ms |",
        "|---|---|---|---:|---:|",
    ]
    for key, row in latency.items():
        model, store, *via = key.split("/")
        path = "through HAProxy" if via else "direct"
        lines.append(f"| {model} | {store} | {path} | {row['p50']:.2f} | {row['p99']:.2f} |")
    added = latency["stub/redis"]["p50"] - latency["stub/memory"]["p50"]
    proxy = latency["stub/redis/proxy"]["p50"] - latency["stub/redis"]["p50"]
    lines += [
        "",
        f"Added by Redis, stub model, p50: {added:+.2f} ms (target <= 2 ms). Added by HAProxy, "
        f"p50: {proxy:+.2f} ms. Default policy, Redis store: {results['calls_per_s']:.1f} act "
        "calls/s from one replica (8 concurrent sessions, micro-batched, 1 torch thread).",
        "",
    ]
    return "\n".join(lines)


def _commit() -> str:
    state = git_state()
    return f"{state['commit']}{' with uncommitted changes' if state['dirty'] else ''}"


def _version(binary: str) -> str:
    found = shutil.which(binary) or shutil.which(binary, path="/usr/sbin")
    done = subprocess.run([str(found), "-v"], capture_output=True, text=True)
    return done.stdout.splitlines()[0] if done.stdout else binary


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, help="markdown report (default: print it)")
    parser.add_argument("--calls", type=int, default=1000, help="act calls per stub row")
    parser.add_argument("--default-calls", type=int, default=100, help="per default-policy row")
    args = parser.parse_args(argv)
    command = shlex.join(["python", "-m", "taskanchor_bench.scale", *(argv or sys.argv[1:])])
    report = render(measure(args.calls, args.default_calls), command)
    if args.out is None:
        print(report)
    else:
        args.out.write_text(report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
