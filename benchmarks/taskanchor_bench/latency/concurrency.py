"""Concurrency: N sessions acting back to back against one server, batching on vs off, and
batched throughput against the model's own ceiling.

Each session is a client process of its own (`back_to_back`) with the thin client over HTTP
msgpack or gRPC, calling `session.act` on the same observation in a loop: first `burn_in_s`
unrecorded (every batch shape warms up), then at least `duration_s` recorded, and on until
every session has a call in the window (on a loaded machine one call can outlast the shortest
window). Throughput = act calls completed in the recorded window / its length; latency = those
calls' own. The server's
batch-size histogram (`/metrics`) read at both ends of the window gives the mean batch size;
the CPU seconds of the server (/proc) and of the client processes (measured in them) over the
window say how much of this machine the clients took. Batching off is the same server with
`--max-batch-size 1`, over HTTP.

The ceiling: the default policy's `act_batch` for B sessions at once in this process, no
transport, no waiting, its memories warmed by `WARM_STEPS` steps as a session's are. It is
measured right before and right after each level's batched runs and the two are averaged, so
ratio and ceiling see the same machine (a shared machine's speed drifts over minutes).
"""

from __future__ import annotations

import multiprocessing
import os
import time
from pathlib import Path
from typing import Any

import httpx
import torch

from taskanchor.policy import Policy, PolicyInput, load_policy
from taskanchor_bench.latency.back_to_back import Run, act_back_to_back
from taskanchor_bench.latency.config import LatencyConfig
from taskanchor_bench.latency.servers import Endpoints
from taskanchor_bench.latency.timing import DeviceClock, LatencyStats, measure
from taskanchor_bench.latency.transports import INSTRUCTION
from taskanchor_client import Observation

TIMEOUT_S = 120.0
WARM_STEPS = 10
TRANSPORTS = ("http_msgpack", "grpc")


BATCHES = ("taskanchor_batch_size_sum", "taskanchor_batch_size_count")
BUSY = "taskanchor_model_busy_seconds_total"


def server_counters(url: str) -> dict[str, float]:
    """The server's batch-size histogram (sum, count) and model busy seconds, from /metrics."""
    totals = dict.fromkeys((*BATCHES, BUSY), 0.0)
    for line in httpx.get(f"{url}/metrics", timeout=TIMEOUT_S).text.splitlines():
        name, _, value = line.partition(" ")
        if name in totals:
            totals[name] = float(value)
    return totals


def batch_histogram(url: str) -> tuple[float, float]:
    """(sum, count) of the server's batch-size histogram."""
    totals = server_counters(url)
    return totals[BATCHES[0]], totals[BATCHES[1]]


def cpu_s(pid: int) -> float:
    """User + system seconds a process has run (/proc/PID/stat)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _target(endpoints: Endpoints, transport: str) -> str:
    return endpoints.http_url if transport == "http_msgpack" else f"grpc://{endpoints.grpc_target}"


def run_level(
    pool: Any,
    manager: Any,
    endpoints: Endpoints,
    transport: str,
    sessions: int,
    observation: Observation,
    config: LatencyConfig,
) -> dict[str, Any]:
    """`sessions` client processes of `pool`, one session each, against the server; `manager`
    makes the barrier they start at and the queue and event that close the window."""
    start, counted, stop = manager.Barrier(sessions + 1), manager.Queue(), manager.Event()
    run = Run(
        target=_target(endpoints, transport),
        instruction=INSTRUCTION,
        images=dict(observation.images),
        state=observation.state,
        start=start,
        counted=counted,
        stop=stop,
        burn_in_s=config.burn_in_s,
        duration_s=config.duration_s,
    )
    pending = pool.map_async(act_back_to_back, [run] * sessions)
    start.wait(TIMEOUT_S)
    window = run.window(time.monotonic())
    time.sleep(max(0.0, window[0] - time.monotonic()))
    before, server_before = server_counters(endpoints.http_url), cpu_s(endpoints.pid)
    time.sleep(max(0.0, window[1] - time.monotonic()))
    for _ in range(sessions):
        counted.get(timeout=TIMEOUT_S)
    end = time.monotonic()
    after, server_after = server_counters(endpoints.http_url), cpu_s(endpoints.pid)
    stop.set()
    done = pending.get(TIMEOUT_S + config.duration_s)
    seconds = end - window[0]
    inside = [(e - b) * 1e3 for one in done for b, e in one["calls"] if e <= end]
    delta = {name: after[name] - before[name] for name in after}
    forwards = delta[BATCHES[1]]
    calls = len(inside)
    client_cpu_share = sum(one["cpu_s"] / one["wall_s"] for one in done)
    return {
        "sessions": sessions,
        "calls": calls,
        "window_s": seconds,
        "throughput_per_s": calls / seconds,
        "latency": LatencyStats.from_samples(inside).to_dict(),
        "mean_batch_size": delta[BATCHES[0]] / forwards if forwards else None,
        # where throughput goes: the model's busy share, and its forwards' length in the server
        "model_busy_share": delta[BUSY] / seconds,
        "server_forward_ms": delta[BUSY] / forwards * 1e3 if forwards else None,
        "server_cpu_share": (server_after - server_before) / seconds,
        "client_cpu_share": client_cpu_share,
        "client_cpu_ms_per_call": client_cpu_share * seconds / calls * 1e3,
    }


def _warm_inputs(policy: Policy, observation: Observation, batch: int) -> list[PolicyInput]:
    """B sessions' inputs whose memories hold `WARM_STEPS` frames."""
    memories = [policy.new_memory() for _ in range(batch)]

    def inputs() -> list[PolicyInput]:
        return [
            PolicyInput(
                images=observation.images,
                state=observation.state,
                instruction=INSTRUCTION,
                memory=memory,
                noise_seed=i,
            )
            for i, memory in enumerate(memories)
        ]

    for _ in range(WARM_STEPS):
        memories = [output.memory for output in policy.act_batch(inputs())]
    return inputs()


def ceiling(policy: Policy, batch: int, observation: Observation, config: LatencyConfig) -> dict:
    """One forward of `act_batch` for `batch` warmed sessions: its timing and sessions/s."""
    inputs = _warm_inputs(policy, observation, batch)
    clock = DeviceClock(torch.device(config.device))
    stats = measure(lambda: policy.act_batch(inputs), config.model_repeats, clock)
    per_s = batch / stats.p50_ms * 1e3
    return {"batch": batch, "forward": stats.to_dict(), "throughput_per_s": per_s}


def _averaged(before: dict[str, Any], after: dict[str, Any]) -> dict[str, Any]:
    mean = (before["throughput_per_s"] + after["throughput_per_s"]) / 2
    return {**before, "throughput_per_s": mean, "before_after": [before, after]}


def run(config: LatencyConfig, servers: dict[str, Endpoints], observation: Observation) -> dict:
    """servers: "batched" and "unbatched" (max batch size 1), both ready."""
    policy = load_policy("default", device=config.device)
    results: dict[str, Any] = {"batched": {t: [] for t in TRANSPORTS}, "unbatched": []}
    scaling = []
    context = multiprocessing.get_context("spawn")
    with context.Pool(max(config.sessions)) as pool, context.Manager() as manager:

        def level(server: str, transport: str, sessions: int) -> dict[str, Any]:
            endpoints = servers[server]
            return run_level(pool, manager, endpoints, transport, sessions, observation, config)

        for n in config.sessions:
            before = ceiling(policy, n, observation, config)
            levels = {transport: level("batched", transport, n) for transport in TRANSPORTS}
            row = _averaged(before, ceiling(policy, n, observation, config))
            scaling.append(row)
            for transport, measured in levels.items():
                measured["of_ceiling"] = measured["throughput_per_s"] / row["throughput_per_s"]
                results["batched"][transport].append(measured)
            results["unbatched"].append(level("unbatched", "http_msgpack", n))
    most = max(config.sessions)
    results["most_sessions"] = most
    results["batched_over_unbatched"] = throughput_ratio(
        at_sessions(results["batched"]["http_msgpack"], most),
        at_sessions(results["unbatched"], most),
    )
    results["model_scaling"] = scaling
    ceilings = {row["batch"]: row["throughput_per_s"] for row in scaling}
    results["model_ceiling"] = ceilings[most] / ceilings[min(ceilings)]
    results["of_ceiling"] = {
        t: at_sessions(results["batched"][t], most)["of_ceiling"] for t in TRANSPORTS
    }
    return results


def at_sessions(rows: list[dict[str, Any]], sessions: int) -> dict[str, Any]:
    return next(row for row in rows if row["sessions"] == sessions)


def throughput_ratio(batched: dict[str, Any], unbatched: dict[str, Any]) -> float | None:
    """Batched / unbatched throughput; None when the unbatched run completed no call."""
    if not unbatched["throughput_per_s"]:
        return None
    return batched["throughput_per_s"] / unbatched["throughput_per_s"]
