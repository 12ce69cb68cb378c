"""`taskanchor-sim record`: expert demonstrations as a LeRobotDataset v3 with milestone labels.

Every frame carries its milestone m and coordinate p* = m / M, and where the task's objects are
relative to the gripper (`annotation.objects`, a training target only). Episodes the expert
fails are left out (and counted), so the dataset holds demonstrations of success only; seeds
are taken in order from `--seed-start`, so the same command writes the same dataset.

With `--misses P` (LiftThreeTimes) the arm leads that share of the lifts with a blind lift (it
descends beside the block, closes on nothing, rises, opens and goes home, then lifts for real)
while the clean expert labels every frame; `annotation.on_plan` marks the frames whose label
the arm did not follow (every frame of every recording carries it, True without misses).

Cameras are stored as lossless PNG frames inside data/*.parquet, or with `--video` as H.264
mp4 files under videos/ (LeRobot's video-backed layout: far smaller, lossy by a few intensity
levels, see `taskanchor_data.VideoSettings`).
"""

from __future__ import annotations

import argparse
import multiprocessing
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from tqdm import tqdm

from taskanchor_data import DatasetWriter, StorageSettings
from taskanchor_sim.env import CONTROL_HZ, OBJECT_NAMES, PROPRIOCEPTION, ROBOT_TYPE
from taskanchor_sim.experts import MISS_TASKS
from taskanchor_sim.rollout import run_expert_episode
from taskanchor_sim.tasks import TASKS


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("record", help="record expert demonstrations (LeRobot v3)")
    parser.add_argument("--task", default="all", help="a task name or 'all' (default)")
    parser.add_argument("--episodes", type=_positive, required=True, help="episodes per task")
    parser.add_argument("--seed-start", type=int, default=0, help="first seed (default 0)")
    parser.add_argument("--out", type=Path, required=True, help="dataset folder (must not exist)")
    parser.add_argument("--image-size", type=int, default=96, help="camera size in pixels")
    parser.add_argument(
        "--video",
        action="store_true",
        help="store the cameras as mp4 video files (LeRobot dtype 'video'; needs an even size)",
    )
    parser.add_argument(
        "--action-noise",
        type=float,
        default=0.0,
        help=(
            "DART noise on the executed action in metres (the label stays the clean action). "
            "Off by default: a chunk's later labels react to the noise of the steps before "
            "them, so chunk-predicting policies learn to replay that noise open-loop"
        ),
    )
    parser.add_argument(
        "--misses",
        type=_share,
        default=0.0,
        help=(
            f"the share of lifts led by a blind lift ({', '.join(MISS_TASKS)} only; not with "
            "--action-noise): the clean expert labels every frame and the frames off its plan "
            "are marked (annotation.on_plan)"
        ),
    )
    parser.add_argument(
        "--proprioception",
        choices=sorted(PROPRIOCEPTION),
        default="pose",
        help=(
            "what the state holds: the gripper's pose and opening (default), or those and "
            "their change over the last control step (pose+motion)"
        ),
    )
    parser.add_argument("--workers", type=_positive, default=1, help="parallel simulator processes")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing dataset")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    names = list(TASKS) if args.task == "all" else [args.task]
    unknown = [n for n in names if n not in TASKS]
    if unknown:
        raise SystemExit(f"unknown task {unknown[0]!r}; choose from: all, {', '.join(TASKS)}")
    if args.misses > 0:
        without = [n for n in names if n not in MISS_TASKS]
        if without:
            raise SystemExit(
                f"taskanchor-sim record: --misses is an option of {', '.join(MISS_TASKS)}; "
                f"the {without[0]} expert makes no misses"
            )
        if args.action_noise > 0:
            raise SystemExit(
                "taskanchor-sim record: --misses and --action-noise do not combine; choose one"
            )
    if args.video and args.image_size % 2:
        raise SystemExit(
            f"taskanchor-sim record: --video needs an even --image-size (H.264 in yuv420p), "
            f"got {args.image_size}"
        )
    jobs = [
        (name, seed, args.image_size, args.action_noise, args.proprioception, args.misses)
        for name in names
        for seed in range(args.seed_start, args.seed_start + args.episodes)
    ]
    failed: dict[str, int] = {}
    try:
        writer = DatasetWriter(
            args.out,
            fps=CONTROL_HZ,
            robot_type=ROBOT_TYPE,
            state_names=PROPRIOCEPTION[args.proprioception],
            object_names=OBJECT_NAMES,
            on_plan=True,
            overwrite=args.overwrite,
            storage=StorageSettings(camera_dtype="video" if args.video else "image"),
        )
    except FileExistsError as error:
        raise SystemExit(f"taskanchor-sim record: {error}") from None
    with writer as w:
        for name, frames, success in tqdm(
            _rollouts(jobs, args.workers), total=len(jobs), desc="record"
        ):
            if not success:
                failed[name] = failed.get(name, 0) + 1
                continue
            w.add_episode(task=TASKS[name].instruction, frames=frames)
    written = len(jobs) - sum(failed.values())
    print(f"wrote {written} episodes to {args.out}", file=sys.stderr)
    for name, count in failed.items():
        print(f"  left out {count} failed expert episode(s) of {name}", file=sys.stderr)
    return 0


def _rollouts(jobs: list[tuple], workers: int) -> Iterator[tuple[str, list[dict[str, Any]], bool]]:
    if workers == 1:
        yield from map(_rollout, jobs)
        return
    with multiprocessing.get_context("spawn").Pool(workers) as pool:
        yield from pool.imap(_rollout, jobs, chunksize=4)


def _rollout(
    job: tuple[str, int, int, float, str, float],
) -> tuple[str, list[dict[str, Any]], bool]:
    name, seed, image_size, noise, proprioception, misses = job
    episode = run_expert_episode(
        name,
        seed,
        image_size=image_size,
        action_noise=noise,
        proprioception=proprioception,
        misses=misses,
    )
    success = episode.result.success
    frames = [frame | {"success": success} for frame in episode.frames]  # an episode-level flag
    return name, frames, success


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _share(text: str) -> float:
    value = float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must lie in [0, 1], got {value}")
    return value
