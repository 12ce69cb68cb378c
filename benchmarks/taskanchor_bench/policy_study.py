"""What the commands that study one checkpoint on the suite share: their common options, the
policy and tasks those name, and a JSON report with the command that wrote it."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from taskanchor.policy import Policy, load_policy
from taskanchor_sim.tasks import TASKS

YAW, GRIP = 3, 4  # indices of the yaw and the grip command in a suite action


def closes(actions: np.ndarray) -> np.ndarray:
    """Which actions of a chunk command the gripper closed.   (H, A) -> (H,) bool"""
    return actions[:, GRIP] >= 0.5


def first_closing(actions: np.ndarray) -> int | None:
    """Index of the chunk's first closing action; None if it never closes."""
    closing = np.flatnonzero(closes(actions))
    return int(closing[0]) if len(closing) else None


def add_study_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--checkpoint", default="default", help="checkpoint folder or a shipped one's name"
    )
    parser.add_argument("--task", default="all", choices=["all", *TASKS], help="default: all")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    parser.add_argument("--threads", type=int, default=None, help="torch threads")


def study_setup(args: argparse.Namespace) -> tuple[Policy, list[str]]:
    """The policy (torch threads set first) and the tasks the options name."""
    if args.threads:
        torch.set_num_threads(args.threads)
    tasks = list(TASKS) if args.task == "all" else [args.task]
    return load_policy(args.checkpoint), tasks


def write_report(args: argparse.Namespace, name: str, payload: dict[str, Any]) -> Path:
    """`payload` as OUT/NAME.json, its summary stamped with the checkpoint and the command."""
    payload["summary"]["checkpoint"] = str(args.checkpoint)
    payload["summary"]["command"] = getattr(args, "command_line", f"taskanchor-bench {name}")
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / f"{name}.json"
    path.write_text(json.dumps(payload, indent=2) + "\n")
    return path
