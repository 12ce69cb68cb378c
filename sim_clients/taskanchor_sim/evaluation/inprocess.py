"""Sessions on a policy in this process: the server's policy interface without a transport.

An `InProcessSession` numbers its steps, holds the episode's memory and derives each step's
sampling noise exactly as the server's sessions do, so an in-process episode and the same
episode over HTTP or gRPC produce the same actions. With `prompt_coordinate` the prompt carries
that coordinate instead of the policy's own (an oracle: `record --coordinate truth`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from typing import Any

import numpy as np

from taskanchor.policy import Policy, PolicyInput, step_noise_seed
from taskanchor_client.runtime import ExecutionProtocol
from taskanchor_client.types import ActResult


def execution_protocol(policy: Policy) -> ExecutionProtocol:
    """The chunk protocol a policy's metadata declares (what the server tells its clients)."""
    meta = policy.metadata
    return ExecutionProtocol(
        meta.prediction_horizon, meta.execution_horizon, meta.replanning_horizon
    )


class InProcessSession:
    def __init__(
        self,
        policy: Policy,
        instruction: str,
        seed: int,
        prompt_coordinate: Callable[[], float] | None = None,
    ) -> None:
        self.policy, self.instruction, self.seed = policy, instruction, seed
        self.prompt_coordinate = prompt_coordinate  # called at each step, before the forward
        self.memory = policy.new_memory()
        self.next_step = 0

    def act(self, observation: Mapping[str, Any]) -> ActResult:
        start = time.perf_counter()
        request = PolicyInput(
            images=observation["images"],
            state=np.asarray(observation["state"], dtype=np.float32),
            instruction=self.instruction,
            memory=self.memory,
            noise_seed=step_noise_seed(self.seed, self.next_step),
        )
        if self.prompt_coordinate is None:
            (out,) = self.policy.act_batch([request])
        else:  # VLAPolicy.act_batch's intervention argument
            (out,) = self.policy.act_batch([request], [self.prompt_coordinate()])  # type: ignore[call-arg]
        self.memory = out.memory
        step, self.next_step = self.next_step, self.next_step + 1
        return ActResult(
            session_id="in-process",
            step=step,
            actions=out.actions,
            coordinate=out.coordinate,
            memory_frames=out.memory_frames,
            timing_ms=out.timing_ms,
            latency_ms=(time.perf_counter() - start) * 1e3,
        )

    def close(self) -> None:
        self.memory = None


def in_process_opener(policy: Policy):
    """A session opener for `taskanchor_sim.evaluation`: (instruction, seed) -> session."""

    @contextmanager
    def open_session(instruction: str, seed: int) -> Iterator[InProcessSession]:
        session = InProcessSession(policy, instruction, seed)
        try:
            yield session
        finally:
            session.close()

    return open_session
