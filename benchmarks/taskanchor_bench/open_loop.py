"""`taskanchor-bench open-loop`: how well does the policy reproduce the expert, one call at a time?

The expert acts in episodes of the evaluation seeds (never trained on); at every replanning
frame the policy is called on the expert's observation (its memory built from those frames) and
its chunk is compared with the expert's next actions from that frame. This separates *can the
policy produce the right action here* from the closed-loop question of where its own actions
lead, and says which part of the chunk is off:

    end_error      xy distance at the last executed action (the end of what the robot runs)
    expert_motion  how far the expert moves in xy over that stretch (what a policy that holds
                   still would miss by)
    grasp_error    at the expert's closing action, for chunks in which the expert closes the
                   gripper: the largest per-axis (x, y, z) distance, and the yaw difference; the
                   suite grasps only inside the object's grasp window and within
                   GRASP_YAW_TOLERANCE; a call "would grasp" when every axis is within
                   GRASP_REACH, the window's across-the-jaw bound (its tightest horizontal one
                   for every object), and the yaw within (taking the expert's pose as the
                   object's)
    other_images_end_error
                   the same call with the present images taken from another episode of the
                   task at the same call (state, prompt and memory unchanged): if it is no
                   worse than end_error, the policy does not read its present images
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
from dataclasses import asdict, dataclass, replace

import numpy as np

from taskanchor.policy import Policy
from taskanchor_bench.decision_points import DecisionPoint, expert_driven
from taskanchor_bench.policy_study import (
    YAW,
    add_study_arguments,
    closes,
    first_closing,
    study_setup,
    write_report,
)
from taskanchor_sim.gripper import FINGER_HALF_DEPTH, GRASP_YAW_TOLERANCE
from taskanchor_sim.poses import yaw_distance

GRASP_REACH = FINGER_HALF_DEPTH
MOTION_BINS_M = (0.0, 0.02, 0.08, float("inf"))  # expert motion: holding still, short, long


@dataclass(frozen=True)
class Call:
    task: str
    seed: int
    step: int
    end_error_m: float
    expert_motion_m: float
    grasp_error_m: float | None  # None: the expert does not close the gripper in this chunk
    grasp_yaw_error_rad: float | None
    grip_agreement: float  # fraction of executed actions with the same open / closed command
    other_images_end_error_m: float | None  # None: no other episode has a call this late


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "open-loop", help="the policy's chunks against the expert's on evaluation seeds"
    )
    add_study_arguments(parser)
    parser.add_argument("--episodes-per-task", type=int, default=5)
    parser.add_argument("--seed-start", type=int, default=10_000)
    parser.add_argument("--name", default="open-loop", help="file name of the JSON (no suffix)")
    parser.set_defaults(func=run)


def compare(policy: Policy, point: DecisionPoint, other: DecisionPoint | None = None) -> Call:
    """The policy's chunk at one decision point against the expert's chunk from there; with
    `other`, also the chunk from `other`'s present images in place of the point's own."""
    execution = policy.metadata.execution_horizon
    predicted = policy.act_batch([point.request])[0].actions[:execution]
    expert = point.expert_chunk[:execution]
    swapped_error = None
    if other is not None:
        swapped = replace(point.request, images=other.request.images)
        moved = policy.act_batch([swapped])[0].actions[:execution]
        swapped_error = float(np.linalg.norm(moved[-1, :2] - expert[-1, :2]))
    xy_now = point.request.state[:2]
    k = first_closing(expert)
    grasp = grasp_yaw = None
    if k is not None and k > 0:  # the expert closes within the stretch, starting open
        grasp = float(np.abs(predicted[k, :3] - expert[k, :3]).max())
        grasp_yaw = yaw_distance(float(predicted[k, YAW]), float(expert[k, YAW]))
    return Call(
        task=point.task,
        seed=point.seed,
        step=point.step,
        end_error_m=float(np.linalg.norm(predicted[-1, :2] - expert[-1, :2])),
        expert_motion_m=float(np.linalg.norm(expert[-1, :2] - xy_now)),
        grasp_error_m=grasp,
        grasp_yaw_error_rad=grasp_yaw,
        grip_agreement=float(np.mean(closes(predicted) == closes(expert))),
        other_images_end_error_m=swapped_error,
    )


def summarize(calls: list[Call]) -> dict:
    end = np.array([c.end_error_m for c in calls])
    motion = np.array([c.expert_motion_m for c in calls])
    swaps = [c for c in calls if c.other_images_end_error_m is not None]
    grasp_calls = [c for c in calls if c.grasp_error_m is not None]
    grasps = np.array([c.grasp_error_m for c in grasp_calls])
    yaws = np.array([c.grasp_yaw_error_rad for c in grasp_calls])
    within = (grasps <= GRASP_REACH) & (yaws <= GRASP_YAW_TOLERANCE)
    bins = []
    for low, high in itertools.pairwise(MOTION_BINS_M):
        inside = (motion >= low) & (motion < high)
        if inside.any():
            bins.append(
                {
                    "expert_motion_m": [low, high],
                    "calls": int(inside.sum()),
                    "end_error_median_m": float(np.median(end[inside])),
                    "hold_still_error_median_m": float(np.median(motion[inside])),
                }
            )
    return {
        "calls": len(calls),
        "end_error_median_m": float(np.median(end)),
        "hold_still_error_median_m": float(np.median(motion)),
        "by_expert_motion": bins,
        "grasp_calls": len(grasps),
        "grasp_error_median_m": float(np.median(grasps)) if len(grasps) else None,
        "grasp_yaw_error_median_rad": float(np.median(yaws)) if len(yaws) else None,
        "would_grasp_fraction": float(np.mean(within)) if len(grasps) else None,
        "grasp_reach_m": GRASP_REACH,
        "grasp_yaw_tolerance_rad": GRASP_YAW_TOLERANCE,
        "grip_agreement": float(np.mean([c.grip_agreement for c in calls])),
        "other_images_calls": len(swaps),
        "end_error_own_images_median_m": _median([c.end_error_m for c in swaps]),
        "end_error_other_images_median_m": _median([c.other_images_end_error_m for c in swaps]),
    }


def _median(values: list[float]) -> float | None:
    return float(np.median(values)) if values else None


def pair_calls(
    episodes: list[list[DecisionPoint]],
) -> list[tuple[DecisionPoint, DecisionPoint | None]]:
    """Each call with the same call of the task's next episode (cyclically), if that has one."""
    by_task: dict[str, list[list[DecisionPoint]]] = {}
    for points in episodes:
        if points:
            by_task.setdefault(points[0].task, []).append(points)
    pairs = []
    for group in by_task.values():
        for j, points in enumerate(group):
            others = group[(j + 1) % len(group)] if len(group) > 1 else []
            pairs += [(p, others[k] if k < len(others) else None) for k, p in enumerate(points)]
    return pairs


def run(args: argparse.Namespace) -> int:
    policy, tasks = study_setup(args)
    start = time.perf_counter()
    episodes = expert_driven(policy, tasks, args.episodes_per_task, args.seed_start)
    calls = [compare(policy, point, other) for point, other in pair_calls(episodes)]
    summary = summarize(calls) | {
        "wall_s": time.perf_counter() - start,
        "variant": policy.variant.value,
        "seeds": [args.seed_start, args.seed_start + args.episodes_per_task - 1],
    }
    write_report(args, args.name, {"summary": summary, "calls": [asdict(c) for c in calls]})
    print(json.dumps(summary, indent=2))
    return 0
