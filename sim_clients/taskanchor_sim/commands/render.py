"""`taskanchor-sim render`: an mp4 of one expert episode, main | wrist, milestone on each frame."""

from __future__ import annotations

import argparse
from pathlib import Path

from taskanchor_sim.rollout import run_expert_episode
from taskanchor_sim.tasks import TASKS
from taskanchor_sim.video import compose_frame, write_mp4


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("render", help="write a video of an expert episode")
    parser.add_argument("--task", required=True, choices=sorted(TASKS))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, required=True, help="output .mp4 path")
    parser.add_argument("--hidden", type=int, default=None, help="force the hidden variable")
    parser.add_argument("--image-size", type=int, default=96)
    parser.add_argument("--scale", type=int, default=3, help="upscaling of the 96 px views")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    episode = run_expert_episode(args.task, args.seed, args.image_size, hidden=args.hidden)
    frames = (
        compose_frame(
            f["images"]["main"],
            f["images"]["wrist"],
            f["milestone"],
            f["num_milestones"],
            args.scale,
        )
        for f in episode.frames
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    count = write_mp4(args.out, frames)
    result = episode.result
    outcome = "success" if result.success else f"failure: {result.failure or 'timed out'}"
    print(f"wrote {args.out} ({count} frames, {outcome})")
    return 0
