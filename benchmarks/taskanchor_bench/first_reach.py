"""`taskanchor-bench first-reach`: is the first reach's target in the frozen visual features?

At an episode's first frame the gripper is at home, so proprioception is the same in every
episode: where the expert reaches first (which pad, which block) is in the images alone. For
each task, the target is the xy of the expert's first closing action, and three predictions of
it are compared on evaluation-seed episodes:

    probe   ridge regression from the policy's frozen encoder tokens of the first frame,
            fitted on training-seed episodes: is the target *in* the features?
    policy  the policy's own first chunk: the xy of its first closing action (its last action
            if it does not close): does the policy *use* it?
    mean    the training episodes' mean target: what a policy that ignores the images does

Tasks whose expert first closes later than one chunk ahead (it waits for a cue) are reported
without a policy column.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict, dataclass

import numpy as np
import torch

from taskanchor.policy import Policy, PolicyInput
from taskanchor_bench.policy_study import (
    add_study_arguments,
    closes,
    first_closing,
    study_setup,
    write_report,
)
from taskanchor_sim.experts import make_expert
from taskanchor_sim.rollout import make_env
from taskanchor_sim.tasks import TASKS

RIDGE = 100.0  # on standardised features; a few thousand dimensions, tens of episodes


@dataclass(frozen=True)
class FirstFrame:
    images: dict[str, np.ndarray]
    state: np.ndarray
    target_xy: np.ndarray  # (2,) the expert's first closing action
    steps_to_close: int


@dataclass(frozen=True)
class TaskRow:
    task: str
    train_episodes: int
    eval_episodes: int
    steps_to_close_median: float
    probe_error_median_m: float
    mean_error_median_m: float
    policy_error_median_m: float | None  # None: the expert closes beyond one chunk


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "first-reach", help="is the first reach's target in the frozen visual features?"
    )
    add_study_arguments(parser)
    parser.add_argument("--train-episodes", type=int, default=60, help="seeds 0.. (training)")
    parser.add_argument("--eval-episodes", type=int, default=20, help="seeds 10000..")
    parser.set_defaults(func=run)


def first_frame(task: str, seed: int, env) -> FirstFrame:
    """The first observation and where the expert first closes the gripper."""
    obs, _ = env.reset(seed=seed)
    expert = make_expert(env)
    expert.reset()
    for step in range(env.task.horizon):
        action = expert.act()
        if closes(action[None])[0]:
            return FirstFrame(obs["images"], obs["state"], action[:2].copy(), step)
        env.step(action)
    raise RuntimeError(f"{task} seed {seed}: the expert never closed the gripper")


def ridge_probe(train: np.ndarray, targets: np.ndarray, test: np.ndarray) -> np.ndarray:
    """Ridge regression in its dual form (fewer episodes than features).
    train: (n, d)  targets: (n, k)  test: (m, d)  ->  (m, k)"""
    mean, std = train.mean(0), train.std(0) + 1e-6
    a, b = (train - mean) / std, (test - mean) / std
    offset = targets.mean(0)
    alpha = np.linalg.solve(a @ a.T + RIDGE * np.eye(len(a)), targets - offset)
    return b @ (a.T @ alpha) + offset


def _features(policy: Policy, frames: list[FirstFrame]) -> np.ndarray:
    cameras = policy.metadata.cameras
    images = np.stack([np.stack([f.images[c.name] for c in cameras]) for f in frames])
    with torch.no_grad():
        X = policy.backbone.encode_images(torch.from_numpy(images))  # (n, T, d_b)
    return X.flatten(1).double().numpy()


def _policy_reach(policy: Policy, frame: FirstFrame, instruction: str, seed: int) -> np.ndarray:
    request = PolicyInput(
        images=frame.images,
        state=np.asarray(frame.state, np.float32),
        instruction=instruction,
        memory=policy.new_memory(),
        noise_seed=seed,
    )
    chunk = policy.act_batch([request])[0].actions
    k = first_closing(chunk)
    return chunk[-1 if k is None else k, :2]


def study_task(policy: Policy, task: str, train_n: int, eval_n: int) -> TaskRow:
    env = make_env(task)
    train = [first_frame(task, s, env) for s in range(train_n)]
    evaluation = [first_frame(task, s, env) for s in range(10_000, 10_000 + eval_n)]
    env.close()
    targets = np.stack([f.target_xy for f in train])
    truth = np.stack([f.target_xy for f in evaluation])
    probe = ridge_probe(_features(policy, train), targets, _features(policy, evaluation))
    steps = np.array([f.steps_to_close for f in evaluation])
    policy_error = None
    if np.median(steps) < policy.metadata.prediction_horizon:
        instruction = TASKS[task].instruction
        reaches = np.stack(
            [_policy_reach(policy, f, instruction, 10_000 + i) for i, f in enumerate(evaluation)]
        )
        policy_error = float(np.median(np.linalg.norm(reaches - truth, axis=-1)))
    return TaskRow(
        task=task,
        train_episodes=train_n,
        eval_episodes=eval_n,
        steps_to_close_median=float(np.median(steps)),
        probe_error_median_m=float(np.median(np.linalg.norm(probe - truth, axis=-1))),
        mean_error_median_m=float(np.median(np.linalg.norm(targets.mean(0) - truth, axis=-1))),
        policy_error_median_m=policy_error,
    )


def run(args: argparse.Namespace) -> int:
    policy, tasks = study_setup(args)
    start = time.perf_counter()
    rows = [study_task(policy, t, args.train_episodes, args.eval_episodes) for t in tasks]
    summary = {"wall_s": time.perf_counter() - start}
    payload = {"summary": summary, "tasks": [asdict(r) for r in rows]}
    write_report(args, "first-reach", payload)
    print(json.dumps(payload, indent=2))
    return 0
