"""`taskanchor-bench latency`: what the adapter costs, how that grows with history, what the
server adds on top of the model, and what batching buys, measured side by side in one run.

    taskanchor-bench latency --out benchmarks/results          full run (minutes)
    taskanchor-bench latency --quick --json                    every section in seconds (CI)
    taskanchor-bench latency --device cuda --out results-gpu   the same on a GPU

Sections, in run order: adapter overhead, compute efficiency, history sweep (in this process),
then transports and concurrency (against `taskanchor serve` child processes on loopback).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from taskanchor_bench.latency import (
    adapter_overhead,
    compute_efficiency,
    concurrency,
    history_sweep,
    transports,
)
from taskanchor_bench.latency.config import LatencyConfig
from taskanchor_bench.latency.machine import CpuAccount, git_state, machine, now_utc
from taskanchor_bench.latency.plots import history_plot, transports_plot
from taskanchor_bench.latency.report import to_markdown
from taskanchor_bench.latency.servers import PolicyServerSettings, policy_server
from taskanchor_bench.latency.targets import evaluate
from taskanchor_client import HttpPolicyClient

log = logging.getLogger("taskanchor_bench.latency")
RESULT_FILES = ("latency.json", "latency.md", "history.png", "transports.png")


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "latency",
        help="adapter overhead, history growth, transports, concurrency, compute efficiency",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_arguments(parser)
    parser.set_defaults(func=run_command)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quick", action="store_true", help="tiny repeats and histories (CI)")
    parser.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N (default cpu)")
    parser.add_argument("--threads", type=int, help="torch CPU threads (default: all cores)")
    parser.add_argument("--frames", type=int, nargs="+", help="past frames of the history sweep")
    parser.add_argument("--presets", nargs="+", help="paper shapes (default pi05 xvla)")
    parser.add_argument("--sessions", type=int, nargs="+", help="concurrent sessions to try")
    parser.add_argument("--duration-s", type=float, help="recorded seconds per concurrency level")
    parser.add_argument(
        "--json",
        nargs="?",
        const="-",
        metavar="PATH",
        help="write the results as JSON to PATH, or to stdout without PATH",
    )
    parser.add_argument(
        "--out", type=Path, metavar="DIR", help="write " + ", ".join(RESULT_FILES) + " here"
    )
    parser.add_argument(
        "--report-from",
        type=Path,
        metavar="JSON",
        help="measure nothing: re-read the goals and rewrite the outputs of a saved run",
    )


def config_from_args(args: argparse.Namespace) -> LatencyConfig:
    overrides = {
        "device": args.device,
        "threads": args.threads,
        "frames": None if args.frames is None else tuple(args.frames),
        "presets": None if args.presets is None else tuple(args.presets),
        "sessions": None if args.sessions is None else tuple(args.sessions),
        "duration_s": args.duration_s,
    }
    given = {key: value for key, value in overrides.items() if value is not None}
    return LatencyConfig.quick_run(**given) if args.quick else LatencyConfig.full(**given)


def _server_sections(config: LatencyConfig) -> dict[str, Any]:
    batched = PolicyServerSettings(device=config.device, threads=config.threads)
    unbatched = dataclasses.replace(batched, max_batch_size=1)
    with policy_server(batched) as server:
        client = HttpPolicyClient(server.http_url)
        metadata = client.metadata()
        client.close()
        observation = transports.make_observation(metadata)
        log.info("transports (server and echo floor)")
        section = transports.run(config, server, batched, metadata, observation)
        log.info("concurrency: %s sessions, batching on and off", list(config.sessions))
        with policy_server(unbatched) as unbatched_server:
            servers = {"batched": server, "unbatched": unbatched_server}
            concurrency_results = concurrency.run(config, servers, observation)
    concurrency_results["server_commands"] = {
        "batched": batched.command_line(),
        "unbatched": unbatched.command_line(),
    }
    return {**section, "concurrency": concurrency_results}


def run(config: LatencyConfig, command: str) -> dict[str, Any]:
    """Every section; the results as one JSON-ready dict."""
    if config.device.startswith("cuda") and not torch.cuda.is_available():
        raise SystemExit("--device cuda: torch sees no CUDA device here; use --device cpu")
    torch.set_num_threads(config.threads)
    account = CpuAccount.start()
    results: dict[str, Any] = {
        "command": command,
        "date": now_utc(),
        "git": git_state(),
        "machine": machine(config.device, config.threads),
        "config": config.to_dict(),
    }
    log.info("adapter overhead: %s and the default policy", ", ".join(config.presets))
    results["adapter_overhead"] = adapter_overhead.run(config)
    log.info("compute efficiency")
    adapter_p50 = {n: results["adapter_overhead"][n]["adapter"]["p50_ms"] for n in config.presets}
    results["compute_efficiency"] = compute_efficiency.run(config, adapter_p50)
    log.info("history sweep: %s past frames", list(config.frames))
    results.update(history_sweep.to_results(history_sweep.run(config)))
    results.update(_server_sections(config))
    results["machine"]["load_average_1m_at_end"] = os.getloadavg()[0]
    results["machine"]["cpu_during_run"] = account.read()
    results["targets"] = [target.to_dict() for target in evaluate(results)]
    return results


def write_outputs(results: dict[str, Any], args: argparse.Namespace) -> None:
    text = json.dumps(results, indent=2) + "\n"
    if args.json == "-":
        sys.stdout.write(text)
    elif args.json:
        Path(args.json).write_text(text)
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "latency.json").write_text(text)
        (args.out / "latency.md").write_text(to_markdown(results))
        history_plot(history_sweep.by_preset(results), args.out / "history.png")
        transports_plot(results, args.out / "transports.png")
    if not args.json and not args.out:
        sys.stdout.write(to_markdown(results))


def run_command(args: argparse.Namespace) -> int:
    """args.command_line: the command as typed, recorded in the results."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s", stream=sys.stderr)
    logging.getLogger("httpx").setLevel(logging.WARNING)  # one line per request otherwise
    if args.report_from:
        results = json.loads(args.report_from.read_text())
        results["targets"] = [target.to_dict() for target in evaluate(results)]
        write_outputs(results, args)
        return 0
    try:
        config = config_from_args(args)
    except ValueError as error:
        log.error("invalid settings: %s", error)
        return 2
    write_outputs(run(config, args.command_line), args)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="taskanchor-bench latency", description=__doc__)
    add_arguments(parser)
    words = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(words)
    args.command_line = shlex.join(["taskanchor-bench", "latency", *words])
    return run_command(args)


if __name__ == "__main__":
    raise SystemExit(main())
