"""The serving path (running sums) and the reference path (the whole memory bank) give the same
evaluation: same seeds and sampling noise, the same actions within float32 tolerance."""

import numpy as np
import pytest
import torch

from taskanchor.evaluation import InProcessSession
from taskanchor.policy import load_policy
from taskanchor_client.runtime import ExecutionProtocol
from taskanchor_sim.evaluation import run_episode
from taskanchor_sim.tasks import TASKS


class Recording(InProcessSession):
    def __init__(self, *args):
        super().__init__(*args)
        self.replies = []

    def act(self, observation):
        reply = super().act(observation)
        self.replies.append(reply)
        return reply


def episode(memory_path: str, task: str, seed: int):
    policy = load_policy("default", memory_path=memory_path)
    meta = policy.metadata
    protocol = ExecutionProtocol(
        meta.prediction_horizon, meta.execution_horizon, meta.replanning_horizon
    )
    session = Recording(policy, TASKS[task].instruction, seed)
    return run_episode(task, seed, session, protocol), session.replies


@pytest.mark.parametrize("task, seed", [("PutBackBlock", 10_000), ("Checkout", 10_001)])
def test_serving_and_reference_memory_paths_evaluate_alike(task, seed):
    torch.set_num_threads(1)
    serving, serving_replies = episode("serving", task, seed)
    reference, reference_replies = episode("reference", task, seed)
    assert len(serving_replies) == len(reference_replies) >= 3
    for a, b in zip(serving_replies, reference_replies, strict=True):
        np.testing.assert_allclose(a.actions, b.actions, rtol=1e-4, atol=1e-4)
        assert abs(a.coordinate - b.coordinate) < 1e-4
        assert a.memory_frames == b.memory_frames
    assert serving.result == reference.result
