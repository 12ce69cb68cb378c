"""`taskanchor-sim expert`: run the scripted experts and report success rate, TSR and CSR.

With `--present-only` it runs the present-only experts instead (the same skills, no memory of
the episode, a random branch at every aliased moment), whose success rate is the task's chance
level. With `--json` the output is JSON Lines: one object per task (also for `--task all`)
with the keys `task`, `episodes`, `seed_start`, `success_rate`, `tsr`, `csr`, `mean_steps`,
`failures` (reason -> count) and `seconds`.
"""

from __future__ import annotations

import argparse
import json
import time

from tqdm import tqdm

from taskanchor_sim.env import TaskEnv
from taskanchor_sim.metrics import Aggregate, EpisodeResult
from taskanchor_sim.rollout import make_env, run_expert_episode, run_present_only_episode
from taskanchor_sim.tasks import TASKS


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("expert", help="evaluate the scripted experts")
    parser.add_argument("--task", default="all", help="a task name or 'all' (default)")
    parser.add_argument("--episodes", type=_positive, default=100, help="episodes per task")
    parser.add_argument("--seed-start", type=int, default=0, help="first seed (default 0)")
    parser.add_argument("--action-noise", type=float, default=0.0, help="DART noise, metres")
    parser.add_argument(
        "--present-only",
        action="store_true",
        help="the present-only experts (no memory): each task's chance level",
    )
    parser.add_argument("--json", action="store_true", help="JSON Lines, one object per task")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    names = list(TASKS) if args.task == "all" else [args.task]
    unknown = [n for n in names if n not in TASKS]
    if unknown:
        raise SystemExit(f"unknown task {unknown[0]!r}; choose from: all, {', '.join(TASKS)}")
    if args.present_only and args.action_noise:
        raise SystemExit("--action-noise applies to the scripted experts, not --present-only")
    for name in names:
        start = time.perf_counter()
        env = make_env(name)
        seeds = range(args.seed_start, args.seed_start + args.episodes)
        results = [
            _run_episode(args, name, seed, env) for seed in tqdm(seeds, desc=name, leave=False)
        ]
        env.close()
        summary = Aggregate.from_results(name, results)
        seconds = time.perf_counter() - start
        if args.json:
            record = summary.to_dict() | {"seed_start": args.seed_start, "seconds": seconds}
            print(json.dumps(record), flush=True)
        else:
            print(
                f"{name:16s} episodes {summary.episodes:4d}  success {summary.success_rate:.3f}"
                f"  TSR {summary.tsr:.3f}  CSR {summary.csr:.3f}"
                f"  steps {summary.mean_steps:6.1f}  {seconds:6.1f} s",
                flush=True,
            )
            for reason, count in summary.failures.items():
                print(f"    {count:4d} x {reason}")
    return 0


def _run_episode(args: argparse.Namespace, task: str, seed: int, env: TaskEnv) -> EpisodeResult:
    if args.present_only:
        return run_present_only_episode(task, seed, env=env).result
    return run_expert_episode(task, seed, action_noise=args.action_noise, env=env).result


def _positive(text: str) -> int:
    value = int(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {value}")
    return value
