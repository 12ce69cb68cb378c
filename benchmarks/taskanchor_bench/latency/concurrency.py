"""Concurrency: N sessions acting back to back against one server, batching on vs off.

Each session is a thread with its own `HttpPolicyClient` (msgpack) and session, calling
`session.act` on the same observation in a loop: first `burn_in_s` unrecorded (every batch
shape warms up), then `duration_s` recorded. Throughput = act calls completed in the recorded
window / its length; latency = those calls' own (a call that ends in the window may have
started in the burn-in: the load was the same). The server's batch-size
histogram (`/metrics`) read at both ends of the window gives the mean batch size. Batching off
is the same server with `--max-batch-size 1`.

Beside it, the ceiling batching could reach with this model here: the default policy's
`act_batch` in this process at each batch size, with no transport and no waiting.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Any

import httpx
import torch

from taskanchor.policy import PolicyInput, load_policy
from taskanchor_bench.latency.config import LatencyConfig
from taskanchor_bench.latency.servers import Endpoints
from taskanchor_bench.latency.timing import DeviceClock, LatencyStats, measure
from taskanchor_bench.latency.transports import INSTRUCTION
from taskanchor_client import HttpPolicyClient, Observation, PolicySession

TIMEOUT_S = 120.0


@dataclass(frozen=True)
class Window:
    start: float  # perf_counter seconds
    end: float


def batch_histogram(url: str) -> tuple[float, float]:
    """(sum, count) of the server's batch-size histogram."""
    totals = {"taskanchor_batch_size_sum": 0.0, "taskanchor_batch_size_count": 0.0}
    for line in httpx.get(f"{url}/metrics", timeout=TIMEOUT_S).text.splitlines():
        name, _, value = line.partition(" ")
        if name in totals:
            totals[name] = float(value)
    return totals["taskanchor_batch_size_sum"], totals["taskanchor_batch_size_count"]


def _act_until(
    session: PolicySession, observation: Observation, end: float, calls: list, errors: list
) -> None:
    try:
        while time.perf_counter() < end:
            started = time.perf_counter()
            session.act(observation)
            calls.append((started, time.perf_counter()))
    except Exception as error:  # re-raised by the main thread, which owns the run
        errors.append(error)


def run_level(
    url: str, sessions: int, observation: Observation, config: LatencyConfig
) -> dict[str, Any]:
    """`sessions` concurrent sessions against the server at `url`."""
    clients = [HttpPolicyClient(url, timeout=TIMEOUT_S) for _ in range(sessions)]
    opened = [client.create_session(INSTRUCTION) for client in clients]
    start = time.perf_counter() + 0.1  # every thread is running by then
    window = Window(start + config.burn_in_s, start + config.burn_in_s + config.duration_s)
    calls: list[list[tuple[float, float]]] = [[] for _ in opened]
    errors: list[Exception] = []
    threads = [
        threading.Thread(target=_act_until, args=(s, observation, window.end, c, errors))
        for s, c in zip(opened, calls, strict=True)
    ]
    for thread in threads:
        thread.start()
    time.sleep(max(0.0, window.start - time.perf_counter()))
    batches_before = batch_histogram(url)
    time.sleep(max(0.0, window.end - time.perf_counter()))
    batches_after = batch_histogram(url)
    for thread in threads:
        thread.join()
    for session, client in zip(opened, clients, strict=True):
        session.close()
        client.close()
    if errors:
        raise RuntimeError(f"{len(errors)} of {sessions} sessions failed") from errors[0]
    every = [call for per_session in calls for call in per_session]
    inside = [(e - b) * 1e3 for b, e in every if window.start <= e <= window.end]
    forwards = batches_after[1] - batches_before[1]
    return {
        "sessions": sessions,
        "calls": len(inside),
        "throughput_per_s": len(inside) / config.duration_s,
        "latency": LatencyStats.from_samples(inside).to_dict() if inside else None,
        "mean_batch_size": (batches_after[0] - batches_before[0]) / forwards if forwards else None,
    }


def model_scaling(config: LatencyConfig, observation: Observation) -> list[dict[str, Any]]:
    """The default policy's forward for B sessions at once, B = each level of `sessions`."""
    policy = load_policy("default", device=config.device)
    clock = DeviceClock(torch.device(config.device))
    rows = []
    for batch in config.sessions:
        inputs = [
            PolicyInput(
                images=observation.images,
                state=observation.state,
                instruction=INSTRUCTION,
                memory=policy.new_memory(),
                noise_seed=i,
            )
            for i in range(batch)
        ]
        stats = measure(lambda inputs=inputs: policy.act_batch(inputs), config.model_repeats, clock)
        rows.append(
            {
                "batch": batch,
                "forward": stats.to_dict(),
                "throughput_per_s": batch / (stats.p50_ms / 1e3),
            }
        )
    return rows


def run(config: LatencyConfig, servers: dict[str, Endpoints], observation: Observation) -> dict:
    """servers: "batched" and "unbatched" (max batch size 1), both ready."""
    results: dict[str, Any] = {
        mode: [run_level(endpoints.http_url, n, observation, config) for n in config.sessions]
        for mode, endpoints in servers.items()
    }
    most = max(config.sessions)
    batched = next(r for r in results["batched"] if r["sessions"] == most)
    unbatched = next(r for r in results["unbatched"] if r["sessions"] == most)
    results["most_sessions"] = most
    results["batched_over_unbatched"] = throughput_ratio(batched, unbatched)
    scaling = model_scaling(config, observation)
    results["model_scaling"] = scaling
    results["model_ceiling"] = scaling[-1]["throughput_per_s"] / scaling[0]["throughput_per_s"]
    return results


def throughput_ratio(batched: dict[str, Any], unbatched: dict[str, Any]) -> float | None:
    """Batched / unbatched throughput; None when the unbatched run completed no call."""
    if not unbatched["throughput_per_s"]:
        return None
    return batched["throughput_per_s"] / unbatched["throughput_per_s"]
