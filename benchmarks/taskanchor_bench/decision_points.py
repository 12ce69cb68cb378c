"""Decision points: the policy's replanning calls in real episodes, each kept with its request.

Two drivers: the policy acts in its own episodes (`policy_driven`), or the expert acts and the
policy is called at every replanning frame of the expert's episode, building its memory from
those frames (`expert_driven`), so that every milestone has decision points; there each point
also carries the expert's own action chunk from that frame (the label of an open-loop check).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from taskanchor.policy import Policy, PolicyInput, Variant, step_noise_seed
from taskanchor_client.types import ActResult
from taskanchor_sim.env import proprioception_for
from taskanchor_sim.evaluation import run_episode
from taskanchor_sim.evaluation.inprocess import InProcessSession, execution_protocol
from taskanchor_sim.rollout import make_env, run_expert_episode
from taskanchor_sim.tasks import TASKS
from taskanchor_train.data import action_chunks


@dataclass(frozen=True)
class Site:
    """Where a decision was taken, and the coordinate the policy predicted there."""

    task: str
    seed: int
    step: int
    milestone: int
    num_milestones: int
    predicted: float


@dataclass(frozen=True)
class DecisionPoint(Site):
    request: Any = None  # the PolicyInput of the call, memory as it was before it
    expert_chunk: np.ndarray | None = None  # (H, A) the expert's next H actions (expert driver)


def policy_variant(policy: Policy) -> Variant:
    """The variant of a checkpoint or of a policy set whose members share one."""
    if policy.metadata.variant not in {v.value for v in Variant}:
        raise SystemExit(f"the policy set mixes variants ({policy.metadata.variant}): study one")
    return Variant(policy.metadata.variant)


def chunk_distance(a: np.ndarray, b: np.ndarray, execution: int) -> float:
    """Mean over the executed actions (the first `execution`) of the position's L2 distance, m."""
    return float(np.linalg.norm(a[:execution, :3] - b[:execution, :3], axis=-1).mean())


class RecordingSession(InProcessSession):
    """An in-process session that keeps every call's request, memory as it was before the call."""

    def __init__(self, policy: Policy, instruction: str, seed: int) -> None:
        super().__init__(policy, instruction, seed)
        self.requests: list[PolicyInput] = []

    def act(self, observation: Mapping[str, Any]) -> ActResult:
        self.requests.append(
            PolicyInput(
                images=observation["images"],
                state=np.asarray(observation["state"], np.float32),
                instruction=self.instruction,
                memory=self.memory,
                noise_seed=step_noise_seed(self.seed, self.next_step),
            )
        )
        return super().act(observation)


def policy_driven(
    policy: Policy, tasks: list[str], episodes: int, seed_start: int
) -> list[list[DecisionPoint]]:
    """Run in-process episodes; keep every call's request (memory before the call) and labels."""
    protocol = execution_protocol(policy)
    recorded = []
    for task in tasks:
        env = make_env(task, proprioception=proprioception_for(policy.metadata.state_dim))
        m_total = TASKS[task].num_milestones
        for seed in range(seed_start, seed_start + episodes):
            session = RecordingSession(policy, TASKS[task].instruction, seed)
            outcome = run_episode(task, seed, session, protocol, env=env)
            calls = zip(outcome.calls, session.requests, strict=True)
            recorded.append(
                [
                    DecisionPoint(
                        task, seed, i, round(c.target * m_total), m_total, c.coordinate, request=r
                    )
                    for i, (c, r) in enumerate(calls)
                ]
            )
        env.close()
    return recorded


def expert_driven(
    policy: Policy, tasks: list[str], episodes: int, seed_start: int
) -> list[list[DecisionPoint]]:
    """The expert drives; the policy is called at every replanning frame of the expert's
    episode (building its memory from those frames), so every milestone has decision points."""
    every, horizon = policy.metadata.replanning_horizon, policy.metadata.prediction_horizon
    recorded = []
    for task in tasks:
        env = make_env(task, proprioception=proprioception_for(policy.metadata.state_dim))
        for seed in range(seed_start, seed_start + episodes):
            frames = run_expert_episode(task, seed, env=env).frames
            starts = np.arange(0, len(frames), every)
            labels = action_chunks(np.stack([f["action"] for f in frames]), starts, horizon)
            session = RecordingSession(policy, TASKS[task].instruction, seed)
            points = []
            for i, (t, label) in enumerate(zip(starts, labels, strict=True)):
                frame = frames[t]
                out = session.act({"images": frame["images"], "state": frame["state"]})
                milestone, m_total = frame["milestone"], frame["num_milestones"]
                request = session.requests[-1]
                point = DecisionPoint(
                    task, seed, i, milestone, m_total, out.coordinate, request, label
                )
                points.append(point)
            recorded.append(points)
        env.close()
    return recorded


DRIVERS = {"policy": policy_driven, "expert": expert_driven}
