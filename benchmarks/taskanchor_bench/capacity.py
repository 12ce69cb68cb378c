"""`taskanchor-bench capacity`: how many robots one server serves at the protocol's pace.

Each simulated robot is a session of its own on the thin client, acting once per replanning
point with an observation of the served policy's real size: at `rate_hz` control ticks and the
protocol's replanning horizon (20/10/10 at 10 Hz: one call a second), paced as `RobotLoop`
paces, each robot's first call offset within the period. Robots run as threads in `workers`
client processes. The number of robots doubles until the p99 act latency exceeds the latency a
robot can hide (the protocol's execution window, or `--budget-ms`) or a call fails.

Per level and transport: robots, calls/s, p50/p99 act latency, late calls (a call that starts
after its tick because the previous one was still running), the server's mean batch, and the
CPU share of the server and of the client processes (their own, measured in them), so that
client load on a small machine is not mistaken for server cost.

    taskanchor-bench capacity --out benchmarks/results
"""

from __future__ import annotations

import argparse
import contextlib
import json
import multiprocessing
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from taskanchor_bench.latency.concurrency import batch_histogram, cpu_s
from taskanchor_bench.latency.machine import git_state, machine, now_utc
from taskanchor_bench.latency.round_trips import WebSocketRoundTrip, openpi_frame
from taskanchor_bench.latency.servers import PolicyServerSettings, policy_server
from taskanchor_bench.latency.transports import INSTRUCTION, make_observation
from taskanchor_client import ExecutionProtocol, HttpPolicyClient, connect

TRANSPORTS = ("http", "grpc", "websocket")
START_DELAY_S = 3.0  # for every client process to import, connect and open its sessions


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("capacity", help="robots served per transport at 10 Hz")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    parser.add_argument("--transports", default=",".join(TRANSPORTS))
    parser.add_argument("--rate-hz", type=float, default=10.0, help="control rate of a robot")
    parser.add_argument("--budget-ms", type=float, help="default: the execution window")
    parser.add_argument("--levels", default="1,2,4,8,16,32,64,128", help="robot counts to try")
    parser.add_argument("--duration-s", type=float, default=20.0, help="measured per level")
    parser.add_argument("--burn-in-s", type=float, default=3.0, help="unmeasured per level")
    parser.add_argument("--workers", type=int, default=2, help="client processes")
    parser.add_argument("--threads", type=int, default=1, help="the server's torch threads")
    parser.add_argument("--device", default="cpu", help="the server's torch device")
    parser.add_argument("--max-batch-size", type=int, default=16)
    parser.add_argument("--name", default="capacity", help="OUT/NAME.md, .json and .png")
    parser.set_defaults(func=run)


@dataclass(frozen=True)
class Fleet:
    """What the robots of one client process do, and when (time.monotonic seconds)."""

    transport: str
    http_url: str
    target: str  # the transport's own address
    robots: int
    first_robot: int
    total_robots: int
    period_s: float
    start: float
    window: tuple[float, float]  # the measured calls start inside it


def _session(fleet: Fleet, metadata: Any) -> tuple[Any, Any]:
    """(act, close) of one robot's session on its transport."""
    observation = make_observation(metadata)
    if fleet.transport == "websocket":
        trip = WebSocketRoundTrip(fleet.target, openpi_frame(metadata, observation, INSTRUCTION))
        return trip, trip.close
    client = connect(fleet.target)
    session = client.create_session(INSTRUCTION)

    def close() -> None:
        session.close()
        client.close()

    return (lambda: session.act(observation)), close


def _robot(fleet: Fleet, index: int, metadata: Any, calls: list, errors: list) -> None:
    try:
        act, close = _session(fleet, metadata)
    except Exception as error:  # reported by the fleet's process as a failed robot
        errors.append(repr(error))
        return
    try:
        tick = fleet.start + fleet.period_s * index / fleet.total_robots
        late = False  # the previous call was still running at this tick
        while tick < fleet.window[1]:
            time.sleep(max(0.0, tick - time.monotonic()))
            started = time.monotonic()
            act()
            ended = time.monotonic()
            if fleet.window[0] <= started:
                calls.append((started, ended - started, late))
            tick += fleet.period_s
            late = ended > tick
            tick = max(tick, ended)
    except Exception as error:
        errors.append(repr(error))
    finally:
        with contextlib.suppress(Exception):
            close()


def run_fleet(fleet: Fleet) -> dict[str, Any]:
    """One client process: its robots as threads; their calls, errors and its own CPU time."""
    with HttpPolicyClient(fleet.http_url) as client:
        metadata = client.metadata()
    calls: list[tuple[float, float, bool]] = []
    errors: list[str] = []
    cpu = time.process_time()
    robots = [
        threading.Thread(
            target=_robot, args=(fleet, fleet.first_robot + i, metadata, calls, errors)
        )
        for i in range(fleet.robots)
    ]
    for thread in robots:
        thread.start()
    for thread in robots:
        thread.join()
    return {"calls": calls, "errors": errors, "cpu_s": time.process_time() - cpu}


def _fleets(transport: str, endpoints: Any, robots: int, workers: int, period_s: float,
            args: argparse.Namespace) -> list[Fleet]:  # fmt: skip
    start = time.monotonic() + START_DELAY_S
    window = (start + args.burn_in_s, start + args.burn_in_s + args.duration_s)
    target = {
        "http": endpoints.http_url,
        "grpc": f"grpc://{endpoints.grpc_target}",
        "websocket": endpoints.websocket_url,
    }[transport]
    shares = [len(part) for part in np.array_split(np.arange(robots), min(workers, robots))]
    firsts = np.cumsum([0, *shares[:-1]])
    return [
        Fleet(transport, endpoints.http_url, target, n, int(first), robots, period_s, start, window)
        for n, first in zip(shares, firsts, strict=True)
    ]


def level(
    transport: str, endpoints: Any, robots: int, period_s: float, args: argparse.Namespace
) -> dict[str, Any]:
    fleets = _fleets(transport, endpoints, robots, args.workers, period_s, args)
    batches_before, server_before = batch_histogram(endpoints.http_url), cpu_s(endpoints.pid)
    with multiprocessing.get_context("spawn").Pool(len(fleets)) as pool:
        done = pool.map(run_fleet, fleets)
    batches_after, server_after = batch_histogram(endpoints.http_url), cpu_s(endpoints.pid)
    wall_s = time.monotonic() - fleets[0].start
    calls = [c for d in done for c in d["calls"]]
    latencies = np.array([c[1] for c in calls]) * 1000
    batched = batches_after[1] - batches_before[1]
    return {
        "robots": robots,
        "calls": len(calls),
        "calls_per_s": len(calls) / args.duration_s,
        "p50_ms": float(np.percentile(latencies, 50)) if len(calls) else None,
        "p99_ms": float(np.percentile(latencies, 99)) if len(calls) else None,
        "late_calls": sum(c[2] for c in calls),
        "mean_batch": (batches_after[0] - batches_before[0]) / batched if batched else None,
        "server_cpu": (server_after - server_before) / wall_s,
        "client_cpu": sum(d["cpu_s"] for d in done) / wall_s,
        "errors": [e for d in done for e in d["errors"]][:5],
    }


def transport_rows(
    transport: str, settings: PolicyServerSettings, budget_ms: float, period_s: float,
    args: argparse.Namespace,
) -> dict[str, Any]:  # fmt: skip
    rows: list[dict[str, Any]] = []
    with policy_server(settings) as endpoints:
        for robots in (int(n) for n in args.levels.split(",")):
            row = level(transport, endpoints, robots, period_s, args)
            rows.append(row)
            print(f"{transport} {robots} robots: p99 {row['p99_ms']} ms", flush=True)
            if row["errors"] or row["p99_ms"] is None or row["p99_ms"] > budget_ms:
                break
    served = [r["robots"] for r in rows if not r["errors"] and (r["p99_ms"] or 0) <= budget_ms]
    return {"robots_served": max(served, default=0), "levels": rows}


@contextlib.contextmanager
def _metadata(settings: PolicyServerSettings) -> Iterator[Any]:
    with policy_server(settings) as endpoints, HttpPolicyClient(endpoints.http_url) as client:
        yield client.metadata()


def run(args: argparse.Namespace) -> int:
    settings = PolicyServerSettings(args.device, args.threads, max_batch_size=args.max_batch_size)
    with _metadata(settings) as metadata:
        protocol = ExecutionProtocol.from_metadata(metadata)
    period_s = protocol.replanning / args.rate_hz
    budget_ms = args.budget_ms or 1000.0 * protocol.execution / args.rate_hz
    report = {
        "command": args.command_line,
        "date": now_utc(),
        "machine": machine(args.device, args.threads),
        "git": git_state(),
        "server": settings.command_line(),
        "policy": metadata.model_name,
        "protocol": str(protocol),
        "rate_hz": args.rate_hz,
        "budget_ms": budget_ms,
        "workers": args.workers,
        "duration_s": args.duration_s,
        "transports": {
            t: transport_rows(t, settings, budget_ms, period_s, args)
            for t in args.transports.split(",")
        },
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{args.name}.json").write_text(json.dumps(report, indent=2) + "\n")
    (args.out / f"{args.name}.md").write_text(markdown(report, f"{args.name}.png"))
    plot(report, args.out / f"{args.name}.png")
    print(markdown(report, f"{args.name}.png"))
    return 0


def plot(report: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(6, 4))
    for name, result in report["transports"].items():
        rows = [r for r in result["levels"] if r["p99_ms"] is not None]
        axes.plot([r["robots"] for r in rows], [r["p99_ms"] for r in rows], "o-", label=name)
    axes.axhline(report["budget_ms"], color="grey", linestyle="--", label="budget")
    axes.set(xscale="log", yscale="log", xlabel="robots", ylabel="p99 act latency (ms)")
    axes.legend()
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)


def markdown(r: dict[str, Any], image: str) -> str:
    m = r["machine"]
    lines = [
        "# Capacity: robots served by one server",
        "",
        f"Command: `{r['command']}`",
        "",
        f"Machine: {m['cpu_model']}, {m['cores']} cores, torch {m['torch']}, load"
        f" {m['load_average_1m_at_start']:.2f} at start; {r['date']}; commit {r['git']['commit']}"
        f"{' (with local changes)' if r['git']['dirty'] else ''}. The robots' client processes"
        f" ({r['workers']}) run on the same machine as the server.",
        "",
        f"Server: `{r['server']}`, policy {r['policy']}. Each robot acts at the {r['protocol']}"
        f" protocol at {r['rate_hz']:g} Hz and can hide {r['budget_ms']:.0f} ms of latency (the"
        f" execution window); each level is measured for {r['duration_s']:g} s.",
        "",
        "| transport | robots served |",
        "|---|---:|",
        *[f"| {t} | {x['robots_served']} |" for t, x in r["transports"].items()],
        "",
        f"![robots vs p99]({image})",
        "",
        "| transport | robots | calls/s | p50 ms | p99 ms | late calls | mean batch | server CPU |"
        " client CPU |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for name, result in r["transports"].items():
        for row in result["levels"]:
            batch = "" if row["mean_batch"] is None else f"{row['mean_batch']:.2f}"
            p50 = "" if row["p50_ms"] is None else f"{row['p50_ms']:.1f}"
            p99 = "" if row["p99_ms"] is None else f"{row['p99_ms']:.1f}"
            lines.append(
                f"| {name} | {row['robots']} | {row['calls_per_s']:.1f} | {p50} | {p99} |"
                f" {row['late_calls']} | {batch} | {row['server_cpu']:.0%} |"
                f" {row['client_cpu']:.0%} |"
            )
    lines += ["", "CPU: busy core-seconds per second (100 % is one core).", ""]
    return "\n".join(lines)
