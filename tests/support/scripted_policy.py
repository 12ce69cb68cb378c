"""A scripted stand-in for a policy session, for evaluation tests that need no model."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from taskanchor_client.runtime import ExecutionProtocol

PROTOCOL = ExecutionProtocol(20, 10, 10)  # the default policy's: predict 20, execute 10


class HoldStill:
    """A policy that keeps the gripper where it is and reports a fixed coordinate."""

    coordinate = 0.25

    def __init__(self) -> None:
        self.calls = 0

    def act(self, observation):
        self.calls += 1
        target = np.concatenate([observation["state"][:4], [0.0]]).astype(np.float32)
        return SimpleNamespace(actions=np.tile(target, (20, 1)), coordinate=self.coordinate)
