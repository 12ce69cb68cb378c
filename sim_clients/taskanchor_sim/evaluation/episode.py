"""One evaluation episode: a task, a seed, a policy session, an execution protocol.

The episode runs in the client's robot-loop runtime (`taskanchor_client.runtime.RobotLoop`),
the same loop a real robot uses, so what is evaluated here is what a robot would execute.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from taskanchor_client.runtime import ExecutionProtocol, ReplyEvent, RobotLoop
from taskanchor_sim.env import TaskEnv
from taskanchor_sim.metrics import EpisodeResult
from taskanchor_sim.rollout import make_env


@dataclass(frozen=True, eq=False)
class CallRecord:
    """One replanning call: when, what the policy predicted, what the truth was."""

    tick: int
    coordinate: float | None  # predicted p_t (None for a policy without a coordinate)
    target: float  # ground-truth p*_t = m_t / M at that tick
    latency_ms: float
    chunk: np.ndarray | None = field(default=None, repr=False)  # the actions (H, A) it returned


@dataclass(frozen=True, eq=False)
class EpisodeTrace:
    """What happened at every tick (T executed actions, T + 1 observations): small enough to
    keep for every episode, for the rerun log."""

    states: np.ndarray  # (T + 1, S) float32, the state of every observation
    actions: np.ndarray  # (T, A) float32, the action executed at each tick
    milestones: np.ndarray  # (T + 1,) int64, m_t of every observation


@dataclass(frozen=True)
class EpisodeOutcome:
    result: EpisodeResult
    calls: tuple[CallRecord, ...]
    frames: tuple[np.ndarray, ...] = field(default=(), repr=False)  # main|wrist per tick if kept
    trace: EpisodeTrace | None = field(default=None, repr=False)

    @property
    def milestones(self) -> tuple[int, ...]:
        """m_t per observation (empty without a trace)."""
        return () if self.trace is None else tuple(int(m) for m in self.trace.milestones)

    @property
    def mean_latency_ms(self) -> float:
        return float(np.mean([c.latency_ms for c in self.calls])) if self.calls else 0.0

    @property
    def coordinate_mae(self) -> float | None:
        errors = [abs(c.coordinate - c.target) for c in self.calls if c.coordinate is not None]
        return float(np.mean(errors)) if errors else None

    def to_dict(self) -> dict[str, Any]:
        r = self.result
        return {
            "seed": r.seed,
            "success": r.success,
            "goal_reached": r.goal_reached,
            "stages": r.stages_completed,
            "num_milestones": r.num_milestones,
            "steps": r.steps,
            "failure": r.failure,
            "policy_calls": len(self.calls),
            "mean_latency_ms": self.mean_latency_ms,
            "coordinate_mae": self.coordinate_mae,
            "coordinates": [c.coordinate for c in self.calls],
            "targets": [c.target for c in self.calls],
        }


class _RecordingEnv:
    """The task env seen by the robot loop: reset with the episode's seed, and every tick's
    `info` (and, if asked, its images) kept for the outcome."""

    def __init__(self, env: TaskEnv, seed: int, keep_frames: bool) -> None:
        self.env, self.seed, self.keep_frames = env, seed, keep_frames
        self.infos: list[Mapping[str, Any]] = []
        self.frames: list[np.ndarray] = []
        self.states: list[np.ndarray] = []
        self.actions: list[np.ndarray] = []

    def _keep(self, observation: Mapping[str, Any], info: Mapping[str, Any]) -> None:
        self.infos.append(info)
        self.states.append(np.asarray(observation["state"], dtype=np.float32))
        if self.keep_frames:
            images = observation["images"]
            self.frames.append(np.concatenate([images["main"], images["wrist"]], axis=1))

    def reset(self) -> tuple[Any, Mapping[str, Any]]:
        observation, info = self.env.reset(seed=self.seed)
        self._keep(observation, info)
        return observation, info

    def step(self, action: np.ndarray) -> tuple[Any, float, bool, bool, Mapping[str, Any]]:
        action = np.asarray(action, dtype=np.float32)
        self.actions.append(action)
        observation, reward, terminated, truncated, info = self.env.step(action)
        self._keep(observation, info)
        return observation, reward, terminated, truncated, info


def run_episode(
    task: str,
    seed: int,
    policy: Any,
    protocol: ExecutionProtocol,
    *,
    env: TaskEnv | None = None,
    keep_frames: bool = False,
) -> EpisodeOutcome:
    """Run `policy` (anything with `act(observation)` returning `.actions` and optionally
    `.coordinate`, e.g. a client `PolicySession`) on one episode of `task`."""
    env = env or make_env(task)
    recording = _RecordingEnv(env, seed, keep_frames)
    replies: list[ReplyEvent] = []
    loop = RobotLoop(protocol, max_steps=env.task.horizon)
    record = loop.run(recording, policy, on_reply=replies.append)
    infos = recording.infos
    calls = tuple(
        CallRecord(
            tick=r.tick,
            coordinate=getattr(r.reply, "coordinate", None),
            target=infos[r.tick]["milestone"] / infos[r.tick]["num_milestones"],
            latency_ms=r.latency_ms,
            chunk=np.asarray(r.reply.actions, dtype=np.float32),
        )
        for r in replies
    )
    result = EpisodeResult.from_info(task, seed, record.steps, record.final_info)
    trace = EpisodeTrace(
        states=np.stack(recording.states),
        actions=np.array(recording.actions, dtype=np.float32),
        milestones=np.array([int(i["milestone"]) for i in infos], dtype=np.int64),
    )
    return EpisodeOutcome(result, calls, tuple(recording.frames), trace)
