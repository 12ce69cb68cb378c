"""`taskanchor train`: demonstrations (LeRobot v3 with milestones) -> a policy checkpoint."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from taskanchor.policy import Variant


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "train",
        help="train a policy variant on demonstrations",
        description="Stage 1 (reactive VLA) then stage 2 (the variant) on frozen visual features.",
    )
    parser.add_argument("--data", type=Path, required=True, help="LeRobot v3 dataset folder")
    parser.add_argument("--variant", choices=[v.value for v in Variant], required=True)
    parser.add_argument("--out", type=Path, required=True, help="checkpoint folder to write")
    parser.add_argument(
        "--pretrained",
        type=Path,
        help="a stage-1 checkpoint (e.g. OUT/stage1 of an earlier run) to start stage 2 from",
    )
    parser.add_argument("--quick", action="store_true", help="a smoke run of a few dozen steps")
    parser.add_argument("--stage1-steps", type=int, help="override the number of stage-1 updates")
    parser.add_argument("--stage2-steps", type=int, help="override the number of stage-2 updates")
    parser.add_argument("--seed", type=int, help="override the training seed")
    parser.add_argument("--lr", type=float, help="override the peak learning rate")
    parser.add_argument(
        "--flow-samples", type=int, help="override the (noise, tau) draws per chunk in the loss"
    )
    parser.add_argument("--threads", type=int, help="torch threads (default: torch's choice)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import torch

    from taskanchor.training import QUICK, TrainConfig, train

    if args.threads:
        torch.set_num_threads(args.threads)
    config = QUICK if args.quick else TrainConfig()
    overrides = {
        "stage1_steps": args.stage1_steps,
        "stage2_steps": args.stage2_steps,
        "seed": args.seed,
        "lr": args.lr,
        "flow_samples": args.flow_samples,
    }
    overrides = {k: v for k, v in overrides.items() if v is not None}
    if "stage2_steps" in overrides:
        overrides["adapter_warmup_steps"] = min(
            config.adapter_warmup_steps, overrides["stage2_steps"]
        )
    config = dataclasses.replace(config, **overrides)
    result = train(
        args.data,
        Variant(args.variant),
        args.out,
        config=config,
        pretrained=args.pretrained,
        progress=not args.no_progress,
    )
    summary = {"out": str(result.out), "wall_s": result.wall_s, "final": result.log[-1]}
    print(json.dumps(summary, indent=2))
    return 0
