"""`taskanchor evaluate`: a checkpoint on the MuJoCo suite, in this process.

The JSON has the shape of `taskanchor-sim eval`'s results.json. Episodes run through the same
robot-loop runtime and the same policy interface the server uses.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "evaluate", help="evaluate a checkpoint on the suite, in-process"
    )
    parser.add_argument("--checkpoint", default="default", help="a checkpoint folder or 'default'")
    parser.add_argument("--task", default="all", help="a task name or 'all' (default)")
    parser.add_argument("--episodes", type=int, default=50, help="episodes per task")
    parser.add_argument(
        "--seed-start", type=int, default=10_000, help="first seed (eval seeds: 10000+)"
    )
    parser.add_argument("--json", type=Path, required=True, help="where to write the results")
    parser.add_argument("--out", type=Path, help="also write videos and coordinate plots here")
    parser.add_argument(
        "--video-episodes", type=int, default=0, help="videos of the first K episodes per task"
    )
    parser.add_argument("--memory-path", choices=("serving", "reference"), default="serving")
    parser.add_argument(
        "--flow-ensemble",
        type=int,
        help="flow samples averaged per call (default: the checkpoint's, 1 if unset)",
    )
    parser.add_argument("--threads", type=int, help="torch threads (default: torch's choice)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import torch

    from taskanchor.evaluation import execution_protocol, in_process_opener
    from taskanchor.policy import load_policy
    from taskanchor_sim.evaluation import (
        build_results,
        collect,
        plan_jobs,
        results_table,
        run_jobs,
        write_outputs,
    )
    from taskanchor_sim.tasks import TASKS

    if args.threads:
        torch.set_num_threads(args.threads)
    try:
        policy = load_policy(args.checkpoint, args.memory_path, flow_ensemble=args.flow_ensemble)
    except ValueError as error:
        raise SystemExit(f"taskanchor evaluate: {error}") from None
    meta = policy.metadata
    protocol = execution_protocol(policy)
    tasks = list(TASKS) if args.task == "all" else [args.task]
    jobs = plan_jobs(tasks, args.episodes, args.seed_start, args.video_episodes if args.out else 0)
    outcomes, wall_s = collect(
        run_jobs(jobs, in_process_opener(policy), protocol), len(jobs), progress=True
    )
    run_info = {
        "checkpoint": str(args.checkpoint),
        "policy": {"model_name": meta.model_name, "variant": meta.variant, "trained": meta.trained},
        "memory_path": args.memory_path,
        "flow_ensemble": policy.backbone.config.flow_ensemble,
        "seed_start": args.seed_start,
        "episodes_per_task": args.episodes,
        "protocol": str(protocol),
        "wall_s": wall_s,
        "finished": time.strftime("%Y-%m-%d %H:%M:%S"),
        "command": " ".join(sys.argv),
    }
    if args.out:
        results = write_outputs(args.out, outcomes, {}, run_info)
    else:
        results = build_results(outcomes, None, run_info)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(results, indent=2) + "\n")
    print(results_table(results))
    return 0
