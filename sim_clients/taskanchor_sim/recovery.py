"""Recovery demonstrations (DAgger-style): the scripted expert takes over where a policy went.

A behaviour-cloned policy drifts off the demonstrations' states in closed loop, and nothing in
noise-free demonstrations shows how to come back. Here a trained policy drives each episode in
this process for a random number of replanning calls; then the task's expert, which followed the
episode from its first step, takes over. The frames from the handover on, labelled with the
expert's actions, are written as a LeRobot dataset like `taskanchor-sim record`'s, to train on
beside the demonstrations (`taskanchor-train --data DEMOS --data RECOVERY`). With `from_start`
every frame is written, the policy's own steps labelled with what the expert would have done
there and with the task's true progress (DAgger): an episode whole from its first frame is what
the memory trains on, and it holds the policy's own mistakes, such as a lift that missed. The
policy's steps are marked off the expert's plan (`annotation.on_plan` False): the arm did not
execute those labels, so training gives their chunks no action loss and they teach the memory
only; the expert's steps from the handover on train both.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from taskanchor.policy import Policy
from taskanchor_client.runtime import ExecutionProtocol, executed_prefix
from taskanchor_data import DatasetWriter
from taskanchor_sim.env import (
    CONTROL_HZ,
    OBJECT_NAMES,
    PROPRIOCEPTION,
    ROBOT_TYPE,
    TaskEnv,
    proprioception_for,
)
from taskanchor_sim.evaluation.inprocess import InProcessSession, execution_protocol
from taskanchor_sim.rollout import make_env, run_handover_episode
from taskanchor_sim.tasks import TASKS

_HANDOVER_STREAM = 11  # separates the handover draws from the episode's own seed streams


@dataclass(frozen=True)
class RecoveryConfig:
    """max_handover_calls: the policy runs 1..max executed chunks (uniform) before the handover;
    from_start: write the policy's steps too, with the expert's labels (DAgger)."""

    max_handover_calls: int = 10
    from_start: bool = False

    def __post_init__(self) -> None:
        if self.max_handover_calls < 1:
            raise ValueError(f"max_handover_calls must be >= 1, got {self.max_handover_calls}")


@dataclass(frozen=True)
class RecoverySummary:
    written: dict[str, int]  # task -> episodes written
    failed: dict[str, int]  # task -> episodes that failed, before or after the handover

    def __str__(self) -> str:
        lines = [
            f"{t}: {n} written, {self.failed.get(t, 0)} left out" for t, n in self.written.items()
        ]
        return "\n".join(lines)


def handover_step(seed: int, protocol: ExecutionProtocol, config: RecoveryConfig) -> int:
    """The episode's handover step: a whole number of executed chunks, drawn from its seed."""
    calls = np.random.default_rng([seed, _HANDOVER_STREAM]).integers(
        1, config.max_handover_calls + 1
    )
    return int(calls) * protocol.execution


def record_recovery(
    policy: Policy,
    tasks: Sequence[str],
    episodes: int,
    seed_start: int,
    out: Path,
    config: RecoveryConfig | None = None,
    progress: bool = True,
) -> RecoverySummary:
    """`episodes` handover episodes per task on seeds seed_start..; successful ones go to `out`."""
    config = config or RecoveryConfig()
    unknown = [t for t in tasks if t not in TASKS]
    if unknown:
        raise ValueError(f"unknown task {unknown[0]!r}; known tasks: {', '.join(TASKS)}")
    meta = policy.metadata
    protocol = execution_protocol(policy)
    written = {t: 0 for t in tasks}
    failed = {t: 0 for t in tasks}
    jobs = [(t, seed_start + i) for t in tasks for i in range(episodes)]
    size = meta.cameras[0].height  # the policy's camera size is what the env renders
    proprioception = proprioception_for(meta.state_dim)  # and its state what the env gives
    names = PROPRIOCEPTION[proprioception]
    envs: dict[str, TaskEnv] = {}
    try:
        with (
            DatasetWriter(
                out,
                fps=CONTROL_HZ,
                robot_type=ROBOT_TYPE,
                state_names=names,
                object_names=OBJECT_NAMES,
                on_plan=True,
            ) as writer,
            tqdm(
                jobs, desc="recovery", unit="episode", disable=not progress, dynamic_ncols=True
            ) as bar,
        ):
            for task, seed in bar:
                if task not in envs:
                    envs[task] = make_env(task, size, proprioception)
                session = InProcessSession(policy, TASKS[task].instruction, seed)

                def drive(observation: dict, session: InProcessSession = session) -> np.ndarray:
                    return executed_prefix(protocol, session.act(observation))

                handover = handover_step(seed, protocol, config)
                episode = run_handover_episode(
                    task, seed, drive, handover, env=envs[task], from_start=config.from_start
                )
                session.close()
                if not (episode.result.success and episode.frames):
                    failed[task] += 1
                    continue
                frames = [frame | {"success": True} for frame in episode.frames]
                writer.add_episode(task=TASKS[task].instruction, frames=frames)
                written[task] += 1
                bar.set_postfix(written=sum(written.values()))
    finally:
        for env in envs.values():
            env.close()
    return RecoverySummary(written, failed)
