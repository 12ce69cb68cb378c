"""`taskanchor-sim record`: episodes as a LeRobotDataset v3 with milestone labels, driven by the
scripted expert (demonstrations, the default) or by a policy (its own episodes, DAgger-style).

Every frame carries its milestone m and coordinate p* = m / M, and where the task's objects are
relative to the gripper (`annotation.objects`, a training target only). Episodes the expert
fails are left out (and counted), so the dataset holds demonstrations of success only; seeds
are taken in order from `--seed-start`, so the same command writes the same dataset.

With `--misses P` (LiftThreeTimes) the arm leads that share of the lifts with a blind lift (it
descends beside the block, closes on nothing, rises, opens and goes home, then lifts for real)
while the clean expert labels every frame; `annotation.on_plan` marks the frames whose label
the arm did not follow (every frame of every recording carries it, True without misses).

With `--driver policy --checkpoint DIR` a checkpoint (the `policy` extra, loaded in this process)
drives every episode from its first step to its end: it is called every `--execute` steps (by
default its checkpoint's execution horizon) and that prefix of its chunk is executed, with a
fresh memory per episode and the serving path's noise seeds (`step_noise_seed(seed, call)`),
while the scripted expert follows the episode and labels every frame with its action there and
the task's true milestone (`run_handover_episode` with no handover). Every episode is written,
successes and failures alike (`success` says which), and the policy's success rate on those
seeds is printed. The policy's steps are off the expert's plan (`annotation.on_plan` False).
With `--handover-calls N` the policy drives only the first 1..N executed chunks (drawn from the
episode's seed, `handover_step`) and the expert finishes the episode from where the policy left
it: every frame is written as before, the expert's own steps on its plan, and only the episodes
that end in success are kept (a failure before or after the handover is left out and counted).
`--coordinate truth` puts the true coordinate m / M of the current state into the policy's
prompt in place of its own: the policy acts as if it knew the task state. The checkpoint's
camera size and state width are the `--image-size` and `--proprioception` (another one given is
refused). With `--workers N` each of N processes loads the checkpoint with `--threads / N` torch
threads and drives its share of the seeds; the dataset is written in seed order either way.

Cameras are stored as lossless PNG frames inside data/*.parquet, or with `--video` as H.264
mp4 files under videos/ (LeRobot's video-backed layout: far smaller, lossy by a few intensity
levels, see `taskanchor_data.VideoSettings`).
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from taskanchor_data import DatasetWriter, StorageSettings
from taskanchor_sim.env import (
    CAMERAS,
    CONTROL_HZ,
    OBJECT_NAMES,
    PROPRIOCEPTION,
    ROBOT_TYPE,
    TaskEnv,
    proprioception_for,
)
from taskanchor_sim.experts import MISS_TASKS
from taskanchor_sim.rollout import (
    ExpertEpisode,
    handover_step,
    make_env,
    run_expert_episode,
    run_handover_episode,
)
from taskanchor_sim.tasks import TASKS

PROG = "taskanchor-sim record"
DEFAULT_IMAGE_SIZE = 96
_NEVER = max(spec.horizon for spec in TASKS.values()) + 1  # a handover no episode reaches
Rollout = tuple[str, list[dict[str, Any]], bool]  # an episode's task name, frames and success


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "record",
        help="record expert demonstrations, or a policy's episodes labelled by the expert "
        "(LeRobot v3)",
    )
    parser.add_argument("--task", default="all", help="a task name or 'all' (default)")
    parser.add_argument("--episodes", type=_positive, required=True, help="episodes per task")
    parser.add_argument("--seed-start", type=int, default=0, help="first seed (default 0)")
    parser.add_argument("--out", type=Path, required=True, help="dataset folder (must not exist)")
    parser.add_argument(
        "--image-size",
        type=int,
        help=f"camera size in pixels (default {DEFAULT_IMAGE_SIZE}; "
        "with --driver policy the checkpoint's)",
    )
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
        help=(
            "what the state holds: the gripper's pose and opening (default), or those and "
            "their change over the last control step (pose+motion); with --driver policy the "
            "checkpoint's state width decides"
        ),
    )
    parser.add_argument(
        "--workers",
        type=_positive,
        default=1,
        help=(
            "parallel simulator processes (with --driver policy each loads the checkpoint and "
            "gets --threads / N torch threads)"
        ),
    )
    parser.add_argument("--overwrite", action="store_true", help="replace an existing dataset")
    parser.add_argument(
        "--driver",
        choices=("expert", "policy"),
        default="expert",
        help=(
            "who moves the arm: the scripted expert (default: demonstrations, failures left "
            "out) or a checkpoint (--checkpoint; its own episodes, every frame labelled by the "
            "expert, every episode written: DAgger)"
        ),
    )
    parser.add_argument(
        "--checkpoint", help="with --driver policy: a checkpoint folder or a shipped one's name"
    )
    parser.add_argument(
        "--coordinate",
        choices=("own", "truth"),
        help=(
            "with --driver policy: the coordinate in the policy's prompt, its own (default) or "
            "the true m / M of the current state"
        ),
    )
    parser.add_argument(
        "--execute",
        type=_positive,
        help=(
            "with --driver policy: actions of each chunk executed before the policy is called "
            "again (default: the checkpoint's execution horizon)"
        ),
    )
    parser.add_argument(
        "--handover-calls",
        type=_positive,
        metavar="N",
        help=(
            "with --driver policy: the policy runs 1..N executed chunks (drawn from each "
            "episode's seed), then the expert finishes the episode; only successes are written"
        ),
    )
    parser.add_argument(
        "--threads", type=_positive, help="with --driver policy: torch threads (default: torch's)"
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    names = list(TASKS) if args.task == "all" else [args.task]
    unknown = [n for n in names if n not in TASKS]
    if unknown:
        raise SystemExit(f"unknown task {unknown[0]!r}; choose from: all, {', '.join(TASKS)}")
    if args.driver == "policy":
        return _record_policy(args, names)
    for option in ("checkpoint", "coordinate", "execute", "handover_calls", "threads"):
        if getattr(args, option) is not None:
            flag = "--" + option.replace("_", "-")
            raise SystemExit(
                f"{PROG}: {flag} is an option of --driver policy; the expert drives here"
            )
    if args.misses > 0:
        without = [n for n in names if n not in MISS_TASKS]
        if without:
            raise SystemExit(
                f"{PROG}: --misses is an option of {', '.join(MISS_TASKS)}; "
                f"the {without[0]} expert makes no misses"
            )
        if args.action_noise > 0:
            raise SystemExit(f"{PROG}: --misses and --action-noise do not combine; choose one")
    image_size = DEFAULT_IMAGE_SIZE if args.image_size is None else args.image_size
    proprioception = args.proprioception or "pose"
    _check_video(args, image_size)
    jobs = [
        (name, seed, image_size, args.action_noise, proprioception, args.misses)
        for name in names
        for seed in range(args.seed_start, args.seed_start + args.episodes)
    ]
    failed: dict[str, int] = {}
    with _writer(args, proprioception) as w:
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


def _check_video(args: argparse.Namespace, image_size: int) -> None:
    if args.video and image_size % 2:
        raise SystemExit(
            f"{PROG}: --video needs an even --image-size (H.264 in yuv420p), got {image_size}"
        )


def _writer(args: argparse.Namespace, proprioception: str) -> DatasetWriter:
    try:
        return DatasetWriter(
            args.out,
            fps=CONTROL_HZ,
            robot_type=ROBOT_TYPE,
            state_names=PROPRIOCEPTION[proprioception],
            object_names=OBJECT_NAMES,
            on_plan=True,
            overwrite=args.overwrite,
            storage=StorageSettings(camera_dtype="video" if args.video else "image"),
        )
    except FileExistsError as error:
        raise SystemExit(f"{PROG}: {error}") from None


def _rollouts(jobs: list[tuple], workers: int) -> Iterator[Rollout]:
    if workers == 1:
        yield from map(_rollout, jobs)
        return
    with multiprocessing.get_context("spawn").Pool(workers) as pool:
        yield from pool.imap(_rollout, jobs, chunksize=4)


def _rollout(
    job: tuple[str, int, int, float, str, float],
) -> Rollout:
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


# ---- --driver policy ------------------------------------------------------------------------


def _record_policy(args: argparse.Namespace, names: list[str]) -> int:
    """A checkpoint drives every episode (up to its handover, if any), here or in `--workers`
    processes, the expert labels every frame; all are written, or after a handover the
    successes."""
    if args.checkpoint is None:
        raise SystemExit(
            f"{PROG}: --driver policy needs --checkpoint DIR (or a shipped checkpoint's name)"
        )
    if args.misses > 0:
        raise SystemExit(
            f"{PROG}: --misses is an option of --driver expert: the policy makes its own misses"
        )
    if args.action_noise > 0:
        raise SystemExit(
            f"{PROG}: --action-noise is an option of --driver expert: the policy's steps are "
            "already off the expert's plan"
        )
    threads = args.threads
    if args.workers > 1:
        threads = max(1, (args.threads or os.cpu_count() or 1) // args.workers)
    policy = _load_policy(args.checkpoint, threads)
    setup = _PolicySetup.of(args, policy, names)
    _check_video(args, setup.image_size)
    jobs = [(n, s) for n in names for s in range(args.seed_start, args.seed_start + args.episodes)]
    succeeded = {name: 0 for name in names}
    worker = _PolicyWorker(policy, setup, names, args.checkpoint)
    try:
        with _writer(args, setup.proprioception) as writer, tqdm(jobs, desc="record") as bar:
            for name, frames, success in _policy_rollouts(worker, jobs, args.workers, threads):
                succeeded[name] += success
                if success or setup.handover_calls is None:  # after a handover: successes only
                    writer.add_episode(task=TASKS[name].instruction, frames=frames)
                bar.update()
                bar.set_postfix(succeeded=sum(succeeded.values()))
            if setup.handover_calls is not None and not any(succeeded.values()):
                raise SystemExit(f"{PROG}: every episode failed, so none was written to {args.out}")
    finally:
        worker.close()
    _report_policy(args, setup, succeeded)
    return 0


class _PolicyWorker:
    """A loaded policy and one environment per task: what drives episodes in one process."""

    def __init__(self, policy: Any, setup: _PolicySetup, names: list[str], checkpoint: str) -> None:
        self.policy, self.setup, self.checkpoint = policy, setup, checkpoint
        self.envs: dict[str, TaskEnv] = {}
        for name in names:
            try:
                self.envs[name] = make_env(name, setup.image_size, setup.proprioception)
            except ValueError as error:
                self.close()
                raise SystemExit(f"{PROG}: checkpoint {checkpoint!r}: {error}") from None

    def rollout(self, job: tuple[str, int]) -> Rollout:
        name, seed = job
        episode = _policy_episode(self.policy, self.envs[name], seed, self.setup)
        success = episode.result.success
        return name, [frame | {"success": success} for frame in episode.frames], success

    def close(self) -> None:
        for env in self.envs.values():
            env.close()
        self.envs = {}


def _policy_rollouts(
    worker: _PolicyWorker, jobs: list[tuple[str, int]], workers: int, threads: int | None
) -> Iterator[Rollout]:
    """The jobs' episodes in job order, here or in `workers` processes of their own."""
    if workers == 1:
        yield from map(worker.rollout, jobs)
        return
    start = (worker.checkpoint, threads, worker.setup, list(worker.envs))
    worker.close()  # it checked the checkpoint against the tasks; each process loads its own
    with multiprocessing.get_context("spawn").Pool(workers, _start_worker, start) as pool:
        yield from pool.imap(_worker_rollout, jobs)


_WORKER: _PolicyWorker | None = None  # the policy a pool process drives with (_start_worker)


def _start_worker(checkpoint: str, threads: int | None, setup: _PolicySetup, names: list[str]):
    global _WORKER
    _WORKER = _PolicyWorker(_load_policy(checkpoint, threads), setup, names, checkpoint)


def _worker_rollout(job: tuple[str, int]) -> Rollout:
    assert _WORKER is not None, "a pool process starts with _start_worker"
    return _WORKER.rollout(job)


def _report_policy(
    args: argparse.Namespace, setup: _PolicySetup, succeeded: dict[str, int]
) -> None:
    """What was written, and how often the episodes succeeded, per task and over all of them."""
    episodes, total = args.episodes * len(succeeded), sum(succeeded.values())
    if setup.handover_calls is None:
        written, driven = episodes, "the policy drove, the expert labelled"
    else:
        written = total
        driven = f"the policy drove 1..{setup.handover_calls} calls, then the expert"
    print(
        f"wrote {written} episodes to {args.out} ({driven}; coordinate {setup.coordinate}, "
        f"{setup.execute} actions per call)",
        file=sys.stderr,
    )
    for name, count in succeeded.items():
        share = f"{count} of {args.episodes} episodes ({count / args.episodes:.0%})"
        if setup.handover_calls is None:
            print(f"  {name}: the policy succeeded in {share}", file=sys.stderr)
        else:
            failed = args.episodes - count
            print(f"  {name}: {share} succeeded; {failed} failed, left out", file=sys.stderr)
    if len(succeeded) > 1:
        print(f"  all tasks: {total} of {episodes} ({total / episodes:.0%})", file=sys.stderr)


@dataclass(frozen=True)
class _PolicySetup:
    """How the policy's episodes run: what its checkpoint takes, and the options that fit it."""

    proprioception: str
    image_size: int
    execute: int
    coordinate: str
    handover_calls: int | None  # None: the policy drives every episode to its end

    def handover(self, seed: int) -> int:
        """The step at which the expert takes over the episode of `seed`."""
        if self.handover_calls is None:
            return _NEVER
        return handover_step(seed, self.handover_calls, self.execute)

    @classmethod
    def of(cls, args: argparse.Namespace, policy: Any, names: list[str]) -> _PolicySetup:
        meta = policy.metadata
        where = f"checkpoint {args.checkpoint!r}"
        try:
            proprioception = proprioception_for(meta.state_dim)
        except ValueError as error:
            raise SystemExit(f"{PROG}: {where}: {error}") from None
        if args.proprioception not in (None, proprioception):
            given = len(PROPRIOCEPTION[args.proprioception])
            raise SystemExit(
                f"{PROG}: {where} takes a state of {meta.state_dim} values ({proprioception}); "
                f"--proprioception {args.proprioception} gives {given}"
            )
        image_size = meta.cameras[0].height
        if args.image_size not in (None, image_size):
            raise SystemExit(
                f"{PROG}: {where} sees {image_size} x {image_size} cameras; "
                f"--image-size {args.image_size} does not fit it"
            )
        missing = [c.name for c in meta.cameras if c.name not in CAMERAS]
        if missing:
            raise SystemExit(
                f"{PROG}: {where} wants a camera {missing[0]!r}; the tasks have "
                f"{', '.join(CAMERAS)}"
            )
        execute = meta.execution_horizon if args.execute is None else args.execute
        if execute > meta.prediction_horizon:
            raise SystemExit(
                f"{PROG}: --execute {execute}: {where} predicts chunks of "
                f"{meta.prediction_horizon} actions"
            )
        coordinate = args.coordinate or "own"
        variant = getattr(policy, "variant", None)
        if coordinate == "truth" and not getattr(variant, "uses_coordinate", True):
            raise SystemExit(
                f"{PROG}: --coordinate truth: {where} is a {variant} policy, whose prompt holds "
                "no coordinate to replace"
            )
        for name in names:
            try:
                policy.check_instruction(TASKS[name].instruction)
            except ValueError as error:
                raise SystemExit(
                    f"{PROG}: {where} cannot take {name}'s instruction: {error}"
                ) from None
        return cls(proprioception, image_size, execute, coordinate, args.handover_calls)


def _load_policy(checkpoint: str, threads: int | None) -> Any:
    try:
        import torch

        from taskanchor.policy import load_policy
    except ImportError as error:
        raise SystemExit(
            f"{PROG}: --driver policy needs the policy extra ({error.name} is missing): "
            "pip install 'taskanchor-sim[policy]'"
        ) from None
    if threads:
        torch.set_num_threads(threads)
    try:
        return load_policy(checkpoint, device="cpu")
    except (OSError, ValueError) as error:
        raise SystemExit(f"{PROG}: cannot load checkpoint {checkpoint!r}: {error}") from None


def _policy_episode(policy: Any, env: TaskEnv, seed: int, setup: _PolicySetup) -> ExpertEpisode:
    """One episode the policy drives up to its handover, every frame labelled by the expert."""
    from taskanchor_sim.evaluation.inprocess import InProcessSession

    task = env.task
    truth = setup.coordinate == "truth"  # drive() is called in the state the env is in now
    session = InProcessSession(
        policy,
        task.instruction,
        seed,
        prompt_coordinate=(lambda: env.milestone / task.num_milestones) if truth else None,
    )

    def drive(observation: dict[str, Any]) -> np.ndarray:
        return session.act(observation).actions[: setup.execute]

    try:
        return run_handover_episode(task.name, seed, drive, setup.handover(seed), env=env)
    finally:
        session.close()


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
