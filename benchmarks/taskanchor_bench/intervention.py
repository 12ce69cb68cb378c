"""`taskanchor-bench intervention`: is the coordinate in the prompt causally used?

The paper's appendix intervention: same observation, same instruction, same memory, only the
coordinate in the prompt changed - to the previous or the next milestone's value. At each
decision point (a replanning call of an in-process episode, driven by the policy itself or, with
`--driver expert`, by the expert so that every milestone is reached) we compare:

    d_noise  distance between two chunks at the served coordinate with different sampling noise
    d_prev, d_next  distance between the served chunk and the chunk with the coordinate set to
             (m - 1) / M, resp. (m + 1) / M (same noise), m the true milestone there
    toward   the chunk with (m + 1) / M is closer than the served chunk to the chunk the policy
             actually produced at the first decision point of milestone m + 1 in that episode

Distances: mean over the executed actions (the first `execution` of the chunk) of the L2 norm
of the position part (x, y, z, in metres). The coordinate is causally used when d_prev and
d_next are well above d_noise.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from taskanchor.policy import load_policy
from taskanchor_bench.coordinate_plot import Trace, plot_traces
from taskanchor_bench.decision_points import (
    DRIVERS,
    DecisionPoint,
    Site,
    chunk_distance,
    policy_variant,
)
from taskanchor_sim.tasks import parse_tasks, tasks_of


@dataclass(frozen=True)
class Row(Site):
    d_noise: float = 0.0
    d_prev: float | None = None
    d_next: float | None = None
    toward: bool | None = None


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("intervention", help="coordinate intervention study")
    parser.add_argument(
        "--checkpoint", default="default", help="checkpoint folder or a shipped one's name"
    )
    parser.add_argument(
        "--task",
        help="'all', or tasks separated by commas (default: the tasks the policy lists)",
    )
    parser.add_argument("--episodes-per-task", type=int, default=3)
    parser.add_argument("--seed-start", type=int, default=10_000)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument(
        "--driver",
        choices=sorted(DRIVERS),
        default="policy",
        help="who acts in the episodes: the policy itself, or the expert (every milestone reached)",
    )
    parser.set_defaults(func=run)


def _chunk(policy, point: DecisionPoint, coordinate: float | None = None, noise_flip: int = 0):
    """The point's chunk, with the prompt's coordinate and the noise seed optionally changed."""
    request = dataclasses.replace(point.request, noise_seed=point.request.noise_seed ^ noise_flip)
    override = None if coordinate is None else [coordinate]
    return policy.act_batch([request], prompt_coordinates=override)[0].actions


def _study_episode(policy, points: list[DecisionPoint]) -> list[Row]:
    execution = policy.metadata.execution_horizon
    served = [_chunk(policy, p) for p in points]
    first_of: dict[int, np.ndarray] = {}
    for p, chunk in zip(points, served, strict=True):
        first_of.setdefault(p.milestone, chunk)
    rows = []
    for p, base in zip(points, served, strict=True):
        m, big_m = p.milestone, p.num_milestones
        d_noise = chunk_distance(base, _chunk(policy, p, noise_flip=1), execution)
        prev = _chunk(policy, p, (m - 1) / big_m) if m > 0 else None
        nxt = _chunk(policy, p, (m + 1) / big_m) if m < big_m - 1 else None
        toward = None
        if nxt is not None and (m + 1) in first_of:
            target = first_of[m + 1]
            toward = chunk_distance(nxt, target, execution) < chunk_distance(
                base, target, execution
            )
        d_prev = None if prev is None else chunk_distance(base, prev, execution)
        d_next = None if nxt is None else chunk_distance(base, nxt, execution)
        site = {f.name: getattr(p, f.name) for f in dataclasses.fields(Site)}
        rows.append(Row(**site, d_noise=d_noise, d_prev=d_prev, d_next=d_next, toward=toward))
    return rows


def summarize(rows: list[Row]) -> dict[str, Any]:
    d_noise = np.array([r.d_noise for r in rows])
    d_int = np.array([d for r in rows for d in (r.d_prev, r.d_next) if d is not None])
    noise_of_int = np.array(
        [r.d_noise for r in rows for d in (r.d_prev, r.d_next) if d is not None]
    )
    toward = [r.toward for r in rows if r.toward is not None]
    errors = [abs(r.predicted - r.milestone / r.num_milestones) for r in rows]
    return {
        "coordinate_mae": float(np.mean(errors)),
        "decision_points": len(rows),
        "interventions": len(d_int),
        "d_noise_median_m": float(np.median(d_noise)),
        "d_intervention_median_m": float(np.median(d_int)),
        "median_ratio": float(np.median(d_int / np.maximum(noise_of_int, 1e-9))),
        "fraction_above_noise": float(np.mean(d_int > noise_of_int)),
        "toward_next_stage_fraction": float(np.mean(toward)) if toward else None,
        "toward_cases": len(toward),
    }


def plot(rows: list[Row], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 4.5), dpi=110)
    for key, label in (
        ("d_prev", "coordinate -> previous milestone"),
        ("d_next", "coordinate -> next milestone"),
    ):
        pairs = [(r.d_noise, getattr(r, key)) for r in rows if getattr(r, key) is not None]
        if not pairs:  # e.g. no decision point past the first milestone
            continue
        ax.scatter(*zip(*pairs, strict=True), s=8, alpha=0.6, label=label)
    limits = [1e-4, 1.0]
    ax.plot(limits, limits, "k--", linewidth=1, label="equal to sampling noise")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlim(limits)
    ax.set_ylim(limits)
    ax.set_xlabel("sampling-noise distance (m)")
    ax.set_ylabel("intervention distance (m)")
    ax.set_title("Changing only the coordinate in the prompt", fontsize=10)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_coordinates(rows: list[Row], path: Path) -> None:
    """Predicted p_t against p*_t = m / M over the first episodes of each task: one each of
    four tasks or more, four of a single task."""
    tasks = list(dict.fromkeys(r.task for r in rows))
    traces = []
    for task in tasks:
        seeds = list(dict.fromkeys(r.seed for r in rows if r.task == task))
        for seed in seeds[: max(1, 4 // len(tasks))]:
            episode = [r for r in rows if r.task == task and r.seed == seed]
            targets = [r.milestone / r.num_milestones for r in episode]
            steps, predicted = [r.step for r in episode], [r.predicted for r in episode]
            traces.append(Trace(task, seed, steps, targets, predicted))
    plot_traces(traces, path)


def run(args: argparse.Namespace) -> int:
    try:
        chosen = None if args.task is None else parse_tasks(args.task)
    except ValueError as error:
        raise SystemExit(f"--task: {error}") from None
    if args.threads:
        torch.set_num_threads(args.threads)
    policy = load_policy(args.checkpoint)
    tasks = chosen or tasks_of(policy.metadata.instructions)
    if not policy_variant(policy).uses_coordinate:
        raise SystemExit(f"the {policy.metadata.variant} variant has no coordinate in its prompt")
    start = time.perf_counter()
    rows: list[Row] = []
    episodes = DRIVERS[args.driver](policy, tasks, args.episodes_per_task, args.seed_start)
    for points in episodes:
        rows += _study_episode(policy, points)
    summary = summarize(rows) | {
        "wall_s": time.perf_counter() - start,
        "checkpoint": str(args.checkpoint),
        "driver": args.driver,
    }
    summary["command"] = getattr(args, "command_line", "taskanchor-bench intervention")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"intervention-{args.driver}.json").write_text(
        json.dumps({"summary": summary, "rows": [asdict(r) for r in rows]}, indent=2) + "\n"
    )
    plot(rows, args.out / f"intervention-{args.driver}.png")
    plot_coordinates(rows, args.out / f"coordinates-{args.driver}.png")
    print(json.dumps(summary, indent=2))
    return 0
