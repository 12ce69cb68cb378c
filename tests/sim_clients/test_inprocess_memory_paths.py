"""The serving path (running sums) and the reference path (the whole memory bank) give the same
evaluation: same seeds and sampling noise, the same actions within float32 tolerance.

Both sessions see the same observation at every call (the serving path's actions drive the
episode): a closed-loop comparison would let float32 rounding, amplified by the trained flow
head, move the two episodes apart, and then compare different observations.
"""

import numpy as np
import pytest
import torch

from taskanchor.policy import load_policy
from taskanchor_client.runtime import ExecutionProtocol
from taskanchor_sim.evaluation import run_episode
from taskanchor_sim.evaluation.inprocess import InProcessSession
from taskanchor_sim.tasks import TASKS


class Lockstep:
    """Asks both sessions at every call; acts on the serving path's reply."""

    def __init__(self, task: str, seed: int) -> None:
        self.sessions = {
            path: InProcessSession(
                load_policy("default", memory_path=path), TASKS[task].instruction, seed
            )
            for path in ("serving", "reference")
        }
        self.replies = {path: [] for path in self.sessions}

    def act(self, observation):
        for path, session in self.sessions.items():
            self.replies[path].append(session.act(observation))
        return self.replies["serving"][-1]

    def close(self) -> None:
        for session in self.sessions.values():
            session.close()


@pytest.mark.parametrize("task, seed", [("PutBackBlock", 10_000), ("Checkout", 10_001)])
def test_serving_and_reference_memory_paths_evaluate_alike(task, seed):
    torch.set_num_threads(1)
    lockstep = Lockstep(task, seed)
    meta = lockstep.sessions["serving"].policy.metadata
    protocol = ExecutionProtocol(
        meta.prediction_horizon, meta.execution_horizon, meta.replanning_horizon
    )
    run_episode(task, seed, lockstep, protocol)
    serving, reference = lockstep.replies["serving"], lockstep.replies["reference"]
    assert len(serving) >= 3
    for a, b in zip(serving, reference, strict=True):
        np.testing.assert_allclose(a.actions, b.actions, rtol=1e-4, atol=1e-4)
        assert abs(a.coordinate - b.coordinate) < 1e-4
        assert a.memory_frames == b.memory_frames
    assert serving[-1].memory_frames == len(serving)


@pytest.mark.parametrize("task, seed", [("PutBackBlock", 10_000), ("Checkout", 10_001)])
def test_closed_loop_episodes_of_both_paths_end_alike(task, seed):
    """Each path driving its own episode: the actions part after some calls (float32 rounding,
    amplified), but the evaluation result, what SR, TSR and CSR are computed from, is the same;
    the step at which an episode ends and the guard that ends a failing one move with the
    actions, so they are left out."""
    torch.set_num_threads(1)
    results = []
    for path in ("serving", "reference"):
        policy = load_policy("default", memory_path=path)
        meta = policy.metadata
        protocol = ExecutionProtocol(
            meta.prediction_horizon, meta.execution_horizon, meta.replanning_horizon
        )
        session = InProcessSession(policy, TASKS[task].instruction, seed)
        result = run_episode(task, seed, session, protocol).result
        results.append((result.success, result.goal_reached, result.stages_completed))
    assert results[0] == results[1]
