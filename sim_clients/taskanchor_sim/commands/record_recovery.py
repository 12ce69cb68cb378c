"""`taskanchor-sim record-recovery`: a policy drives, the expert takes over; a LeRobot v3 dataset.

See `taskanchor_sim.recovery`. Seeds are taken in order from `--seed-start` (keep them
apart from the demonstrations' and the evaluation's), so the same command writes the same data.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "record-recovery",
        help="record recovery demonstrations from the states a policy visits",
        description=(
            "A checkpoint drives each episode for 1..N executed chunks, then the scripted expert "
            "takes over; the frames after the handover (--from-start: all of them) are written as "
            "a LeRobot v3 dataset."
        ),
    )
    parser.add_argument("--checkpoint", required=True, help="a checkpoint folder or 'default'")
    parser.add_argument("--task", default="all", help="a task name or 'all' (default)")
    parser.add_argument("--episodes", type=_positive, required=True, help="episodes per task")
    parser.add_argument(
        "--seed-start",
        type=int,
        default=20_000,
        help="first seed (default 20000, apart from "
        "the demonstrations' 0.. and the evaluation's 10000..)",
    )
    parser.add_argument("--out", type=Path, required=True, help="dataset folder (must not exist)")
    parser.add_argument(
        "--max-handover-calls",
        type=_positive,
        default=10,
        help="the policy runs 1..N executed chunks before the expert takes over (default 10)",
    )
    parser.add_argument(
        "--from-start",
        action="store_true",
        help="write every frame, the policy's steps labelled with the expert's actions and the "
        "true progress and marked off plan (they train the memory, not the action head); the "
        "memory's training needs episodes whole from their start",
    )
    parser.add_argument("--threads", type=int, help="torch threads (default: torch's choice)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import torch

    from taskanchor.policy import load_policy
    from taskanchor_sim.recovery import RecoveryConfig, record_recovery
    from taskanchor_sim.tasks import TASKS

    if args.threads:
        torch.set_num_threads(args.threads)
    tasks = list(TASKS) if args.task == "all" else [args.task]
    if args.task != "all" and args.task not in TASKS:
        raise SystemExit(f"unknown task {args.task!r}; choose from: all, {', '.join(TASKS)}")
    policy = load_policy(args.checkpoint)
    try:
        summary = record_recovery(
            policy,
            tasks,
            args.episodes,
            args.seed_start,
            args.out,
            RecoveryConfig(max_handover_calls=args.max_handover_calls, from_start=args.from_start),
        )
    except FileExistsError as error:
        raise SystemExit(f"taskanchor-sim record-recovery: {error}") from None
    print(f"wrote {sum(summary.written.values())} episodes to {args.out}", file=sys.stderr)
    print(summary, file=sys.stderr)
    return 0


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value
