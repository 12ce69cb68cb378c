"""`taskanchor-sim eval`: run the suite against a TaskAnchor server, or a checkpoint in-process.

`--server URL` evaluates a running `taskanchor serve` over HTTP or gRPC; `--checkpoint DIR`
(or a shipped checkpoint's name) loads the policy into this process (the `policy` extra: torch
and the server package) and runs the same episodes through the same robot-loop runtime and
policy interface. Without `--task`, the tasks are those whose instructions the policy lists.

Writes OUT/results.json (per task SR, TSR, CSR, coordinate error, latency, every episode; the
run's wall time as `run.wall_s`), OUT/videos/*.mp4 for the first `--video-episodes` episodes of
each task, OUT/plots/*.png (predicted coordinate vs p* over the episode) for every episode, and
OUT/index.html, a page with the results table, the reference rows and every episode with its
video and plot inline. `--rerun FILE.rrd` (the `rerun` extra) also logs every episode for the
rerun viewer: cameras, state, actions, action chunks, p and p*, stage events.
Two reference rows run locally on the same seeds (unless --no-reference): the scripted expert
(closed-loop on the simulator state) and the present-only expert, the best policy without
memory (`taskanchor_sim.experts.present_only`), which measures each task's chance level.

Exit status: 0 done; 1 the server could not be reached, serves a policy this tool cannot run,
or an episode failed (one line on stderr says which and why); 2 bad arguments; 130 interrupted
(Ctrl-C: the workers end their episodes, close their sessions and exit; nothing is written).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from contextlib import closing
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from taskanchor_client.errors import PolicyServerError, TransportError
from taskanchor_client.runtime import ExecutionProtocol
from taskanchor_client.types import Metadata
from taskanchor_sim.env import proprioception_for
from taskanchor_sim.evaluation import (
    EpisodeFailed,
    EpisodeOutcome,
    collect,
    expert_reference,
    plan_jobs,
    results_table,
    run_jobs,
    write_outputs,
)
from taskanchor_sim.evaluation.remote import ServerTarget, run_remote
from taskanchor_sim.evaluation.rerun_log import RerunMissing, require_rerun
from taskanchor_sim.references import present_only_reference
from taskanchor_sim.tasks import TASKS, parse_tasks, tasks_of

PROG = "taskanchor-sim eval"


class UsageError(Exception):
    """Arguments that parse one by one but do not go together."""


class IncompatibleServer(Exception):
    """The server's policy is one this tool cannot run (e.g. an unsupported protocol)."""


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("eval", help="evaluate a policy on the suite")
    policy = parser.add_mutually_exclusive_group(required=True)
    policy.add_argument(
        "--server",
        type=_server_url,
        help="a running server, e.g. http://127.0.0.1:8000 or grpc://127.0.0.1:50051",
    )
    policy.add_argument(
        "--checkpoint",
        help="a checkpoint folder or a shipped one's name ('default'), run in this process",
    )
    parser.add_argument(
        "--task",
        type=_tasks,
        default=None,
        dest="tasks",
        help=f"'all', or tasks separated by commas: {', '.join(TASKS)} (default: the tasks "
        "whose instructions the policy lists, all if it lists none)",
    )
    parser.add_argument("--episodes", type=_positive, default=10, help="episodes per task")
    parser.add_argument(
        "--seed-start", type=int, default=10_000, help="first seed (eval seeds start at 10000)"
    )
    parser.add_argument("--workers", type=_positive, default=1, help="parallel simulator processes")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--transport", choices=("http", "grpc"), help="default: from the URL")
    parser.add_argument(
        "--encoding", choices=("msgpack", "json"), default="msgpack", help="HTTP bodies"
    )
    parser.add_argument("--api-key", help="bearer token, if the server asks for one")
    parser.add_argument(
        "--video-episodes",
        type=_non_negative,
        default=1,
        help="videos of the first K episodes per task",
    )
    parser.add_argument(
        "--ready-timeout",
        type=float,
        default=30.0,
        help="seconds to wait for the server to be reachable and ready (default 30)",
    )
    parser.add_argument(
        "--no-reference", action="store_true", help="skip the expert and no-memory reference rows"
    )
    parser.add_argument(
        "--no-plots", action="store_true", help="skip the per-episode coordinate plots"
    )
    parser.add_argument(
        "--rerun",
        type=Path,
        metavar="FILE.rrd",
        help="also write the episodes as a rerun recording (the rerun extra: rerun-sdk)",
    )
    parser.add_argument(
        "--memory-path",
        choices=("serving", "reference"),
        default="serving",
        help="with --checkpoint: the adapter's running sums (default) or its full recompute",
    )
    parser.add_argument("--threads", type=int, help="with --checkpoint: torch threads")
    parser.add_argument(
        "--precision",
        choices=("fp32", "bf16", "int8"),
        default="fp32",
        help="with --checkpoint: inference precision (default fp32)",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """The command; server failures and Ctrl-C end it with one line on stderr, no traceback."""
    try:
        return _evaluate(args)
    except TransportError as error:
        print(f"{PROG}: error: {error}; is `taskanchor serve` running there?", file=sys.stderr)
        return 1
    except (PolicyServerError, EpisodeFailed, IncompatibleServer) as error:
        print(f"{PROG}: error: {error}", file=sys.stderr)
        return 1
    except UsageError as error:
        print(f"{PROG}: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"\n{PROG}: interrupted; nothing written", file=sys.stderr)
        return 130


def _evaluate(args: argparse.Namespace) -> int:
    if args.rerun is not None:  # before any episode runs, not after
        try:
            require_rerun()
        except RerunMissing as error:
            raise UsageError(str(error)) from error
    if args.checkpoint is not None:
        return _evaluate_in_process(args)
    target = ServerTarget(args.server, args.transport, args.api_key, args.encoding)
    metadata = _server_metadata(target, args.ready_timeout)
    tasks = args.tasks = args.tasks or tasks_of(metadata.instructions)
    jobs = plan_jobs(tasks, args.episodes, args.seed_start, args.video_episodes)
    try:
        protocol = ExecutionProtocol.from_metadata(metadata)
        proprioception = proprioception_for(metadata.state_dim)
    except ValueError as error:
        raise IncompatibleServer(f"{target.url} serves {metadata.model_name}: {error}") from error
    runs = run_remote(jobs, target, protocol, args.workers, proprioception)
    with closing(runs) as episodes:
        finished, wall_s = collect(episodes, len(jobs), progress=True)
    outcomes = {task: finished[task] for task in tasks}  # in the suite's order, not finish order
    source = {"server": args.server, "transport": target.resolved_transport}
    return _finish(args, outcomes, wall_s, protocol, metadata, source)


def _evaluate_in_process(args: argparse.Namespace) -> int:
    """The same episodes on a checkpoint loaded here; one process, so one worker."""
    if args.workers != 1:
        raise UsageError("--checkpoint runs the policy in this process: --workers must be 1")
    try:
        import torch

        from taskanchor.policy import load_policy
        from taskanchor.policy.precision import with_precision
        from taskanchor_sim.evaluation.inprocess import execution_protocol, in_process_opener
    except ImportError as error:
        raise UsageError(
            f"--checkpoint needs the policy extra ({error.name} is missing): "
            "pip install 'taskanchor-sim[policy]'"
        ) from error
    if args.threads:
        torch.set_num_threads(args.threads)
    try:
        policy = with_precision(load_policy(args.checkpoint, args.memory_path), args.precision)
    except (OSError, ValueError) as error:
        raise UsageError(f"cannot load checkpoint {args.checkpoint!r}: {error}") from error
    protocol = execution_protocol(policy)
    try:
        proprioception = proprioception_for(policy.metadata.state_dim)
    except ValueError as error:
        raise UsageError(f"checkpoint {args.checkpoint!r}: {error}") from error
    args.tasks = args.tasks or tasks_of(policy.metadata.instructions)
    for task in args.tasks:  # a policy set takes only its members' instructions
        try:
            policy.check_instruction(TASKS[task].instruction)
        except ValueError as error:
            raise UsageError(f"checkpoint {args.checkpoint!r} cannot run {task}: {error}") from None
    jobs = plan_jobs(args.tasks, args.episodes, args.seed_start, args.video_episodes)
    runs = run_jobs(jobs, in_process_opener(policy), protocol, proprioception=proprioception)
    outcomes, wall_s = collect(runs, len(jobs), progress=True)
    source = {
        "checkpoint": str(args.checkpoint),
        "memory_path": args.memory_path,
        "precision": args.precision,
    }
    return _finish(args, outcomes, wall_s, protocol, policy.metadata, source)


def _finish(
    args: argparse.Namespace,
    outcomes: dict[str, list[EpisodeOutcome]],
    wall_s: float,
    protocol: ExecutionProtocol,
    policy: Any,
    source: dict[str, str],
) -> int:
    """The reference rows, then results.json and the rest of OUT. `policy`: its metadata (the
    client's `Metadata` or the server's `PolicyMetadata`); `source`: where the policy ran."""
    start = time.perf_counter()
    reference = _reference_rows(args)
    run_info = {
        **source,
        "workers": args.workers,
        "seed_start": args.seed_start,
        "episodes_per_task": args.episodes,
        "protocol": str(protocol),
        "policy": {
            "model_name": policy.model_name,
            "model_version": policy.model_version,
            "variant": policy.variant,
            "trained": policy.trained,
        },
        "wall_s": wall_s,
        "reference_wall_s": time.perf_counter() - start,
        "finished": time.strftime("%Y-%m-%d %H:%M:%S %z"),
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs",
        "command": " ".join(sys.argv),
    }
    results = write_outputs(
        args.out, outcomes, reference, run_info, plots=not args.no_plots, rerun=args.rerun
    )
    print(results_table(results))
    rerun = "" if args.rerun is None else f" and {args.rerun}"
    print(
        f"{sum(map(len, outcomes.values()))} episodes in {wall_s:.1f} s (wall time) with "
        f"{args.workers} worker(s); wrote {args.out}/results.json, {args.out}/index.html{rerun}"
    )
    return 0


def _reference_rows(args: argparse.Namespace) -> dict[str, Any]:
    if args.no_reference:
        return {}
    return {
        "expert": expert_reference(args.tasks, args.episodes, args.seed_start),
        "no-memory": present_only_reference(args.tasks, args.episodes, args.seed_start),
    }


def _server_metadata(target: ServerTarget, ready_timeout_s: float) -> Metadata:
    """The server's metadata once it is ready; `TransportError` if it is not within the time."""
    try:
        client = target.connect()
    except ValueError as error:  # e.g. a grpc:// address with --transport http
        raise UsageError(str(error)) from error
    try:
        if not client.ready():
            print(f"{PROG}: waiting up to {ready_timeout_s:g} s for {target.url}", file=sys.stderr)
            client.wait_until_ready(timeout_s=ready_timeout_s)
        return client.metadata()
    finally:
        client.close()


def _server_url(text: str) -> str:
    parts = urlsplit(text)
    if parts.scheme not in ("http", "https", "grpc") or not parts.netloc:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a server address: write http://HOST:PORT or grpc://HOST:PORT"
        )
    return text


def _tasks(text: str) -> list[str]:
    try:
        return parse_tasks(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _non_negative(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value
