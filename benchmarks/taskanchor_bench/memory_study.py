"""`taskanchor-bench memory`: does the memory steer the chunk?

The coordinate intervention's counterpart (intervention.py): same observation, same instruction,
same coordinate in the prompt (the one the policy served), only the memory changed: emptied, or
swapped for the memory another episode of the task held at the same point of the task. The
expert drives, so every milestone is reached and each decision point carries the expert's own
chunk; the policy is called at every replanning frame, building its memory from those frames.

    d_noise  distance between two chunks of the served inputs with different sampling noise
    d_empty  distance between the served chunk and the chunk with an empty memory (same noise)
    d_swap   the same with the donor's memory: the next episode of the task, at its call with the
             same milestone and the same number of calls into it
    e_own, e_empty, e_swap  distance of each of those chunks to the expert's chunk

Distances as in the intervention study: the mean over the executed actions of the position's
L2 norm, in metres. The memory steers the chunk where d_empty and d_swap are well above d_noise;
it carries the episode's own history where e_own is below e_swap (a one-sided sign test over
the points where the two differ). A policy without a residual (coord-only) cannot be steered
here: its memory reaches the chunk only through the coordinate, which is held.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from taskanchor.policy import Policy, load_policy
from taskanchor_bench.decision_points import (
    DecisionPoint,
    Site,
    chunk_distance,
    expert_driven,
    policy_variant,
)
from taskanchor_sim.tasks import parse_tasks, tasks_of


@dataclass(frozen=True)
class Row(Site):
    d_noise: float = 0.0
    d_empty: float = 0.0
    e_own: float = 0.0
    e_empty: float = 0.0
    d_swap: float | None = None  # None: the donor never reached this point of the task
    e_swap: float | None = None


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "memory", help="memory study: the chunk with an empty or another episode's memory"
    )
    parser.add_argument(
        "--checkpoint", default="default", help="checkpoint folder or a shipped one's name"
    )
    parser.add_argument(
        "--task",
        help="'all', or tasks separated by commas (default: the tasks the policy lists)",
    )
    parser.add_argument(
        "--episodes-per-task",
        type=int,
        default=8,
        help="expert episodes per task (at least 2: each is the next one's donor)",
    )
    parser.add_argument("--seed-start", type=int, default=10_000)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    parser.add_argument("--threads", type=int, default=None)
    parser.set_defaults(func=run)


def _calls_into_milestone(points: list[DecisionPoint]) -> list[tuple[int, int]]:
    """Each point's (milestone, calls since that milestone began)."""
    keys, previous, k = [], None, 0
    for p in points:
        k = k + 1 if p.milestone == previous else 0
        previous = p.milestone
        keys.append((p.milestone, k))
    return keys


def _study_episode(
    policy: Policy, points: list[DecisionPoint], donor: list[DecisionPoint]
) -> list[Row]:
    """`donor`: another episode of the task, whose memories are swapped in."""
    execution = policy.metadata.execution_horizon
    donated = dict(zip(_calls_into_milestone(donor), donor, strict=True))
    fresh = policy.new_memory()
    holds = policy_variant(policy).uses_coordinate

    def chunk(point: DecisionPoint, coordinate: float | None, memory: Any = None, flip: int = 0):
        request = dataclasses.replace(
            point.request,
            memory=point.request.memory if memory is None else memory,
            noise_seed=point.request.noise_seed ^ flip,
        )
        held = None if coordinate is None else [coordinate]
        return policy.act_batch([request], prompt_coordinates=held)[0]

    rows = []
    for p, key in zip(points, _calls_into_milestone(points), strict=True):
        served = chunk(p, None)
        held = served.coordinate if holds else None
        own = served.actions
        empty = chunk(p, held, fresh).actions
        expert = p.expert_chunk
        d_swap = e_swap = None
        if key in donated:
            swapped = chunk(p, held, donated[key].request.memory).actions
            d_swap, e_swap = (
                chunk_distance(own, swapped, execution),
                chunk_distance(swapped, expert, execution),
            )
        site = {f.name: getattr(p, f.name) for f in dataclasses.fields(Site)}
        rows.append(
            Row(
                **site,
                d_noise=chunk_distance(own, chunk(p, None, flip=1).actions, execution),
                d_empty=chunk_distance(own, empty, execution),
                e_own=chunk_distance(own, expert, execution),
                e_empty=chunk_distance(empty, expert, execution),
                d_swap=d_swap,
                e_swap=e_swap,
            )
        )
    return rows


def sign_test(wins: int, trials: int) -> float:
    """One-sided sign test: P(at least `wins` of `trials` fair coin flips come up heads)."""
    return sum(math.comb(trials, k) for k in range(wins, trials + 1)) / 2**trials


def summarize(rows: list[Row]) -> dict[str, Any]:
    swapped = [r for r in rows if r.d_swap is not None]
    differ = [r for r in swapped if r.e_own != r.e_swap]
    wins = sum(r.e_own < r.e_swap for r in differ)
    noise = np.array([r.d_noise for r in rows])
    return {
        "decision_points": len(rows),
        "swapped_points": len(swapped),
        "d_noise_median_m": float(np.median(noise)),
        "d_empty_median_m": float(np.median([r.d_empty for r in rows])),
        "d_swap_median_m": float(np.median([r.d_swap for r in swapped])) if swapped else None,
        "swap_above_noise_fraction": (
            float(np.mean([r.d_swap > r.d_noise for r in swapped])) if swapped else None
        ),
        "e_own_mean_m": float(np.mean([r.e_own for r in rows])),
        "e_empty_mean_m": float(np.mean([r.e_empty for r in rows])),
        "e_swap_mean_m": float(np.mean([r.e_swap for r in swapped])) if swapped else None,
        "own_closer_than_swap": wins,
        "own_closer_than_swap_of": len(differ),
        "sign_test_p": sign_test(wins, len(differ)) if differ else None,
    }


def by_task(rows: list[Row]) -> dict[str, dict[str, Any]]:
    return {
        t: summarize([r for r in rows if r.task == t]) for t in dict.fromkeys(r.task for r in rows)
    }


def run(args: argparse.Namespace) -> int:
    try:
        chosen = None if args.task is None else parse_tasks(args.task)
    except ValueError as error:
        raise SystemExit(f"--task: {error}") from None
    if args.episodes_per_task < 2:
        raise SystemExit("--episodes-per-task: at least 2 (each episode is the next one's donor)")
    if args.threads:
        torch.set_num_threads(args.threads)
    policy = load_policy(args.checkpoint)
    if not policy_variant(policy).uses_adapter:
        raise SystemExit(f"the {policy.metadata.variant} variant has no memory")
    tasks = chosen or tasks_of(policy.metadata.instructions)
    start = time.perf_counter()
    rows: list[Row] = []
    for task in tasks:
        episodes = expert_driven(policy, [task], args.episodes_per_task, args.seed_start)
        for i, points in enumerate(episodes):
            rows += _study_episode(policy, points, episodes[(i + 1) % len(episodes)])
    summary = summarize(rows) | {
        "wall_s": time.perf_counter() - start,
        "checkpoint": str(args.checkpoint),
        "command": getattr(args, "command_line", "taskanchor-bench memory"),
    }
    result = {"summary": summary, "tasks": by_task(rows), "rows": [asdict(r) for r in rows]}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "memory.json").write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(summary | {"tasks": result["tasks"]}, indent=2))
    return 0
