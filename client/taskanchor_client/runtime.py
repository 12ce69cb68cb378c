"""The robot-loop runtime: a prediction / execution / replanning protocol on any env and policy.

At each replanning point the policy gets the current observation and returns a chunk of
`prediction` actions; the first `execution` of them are executed, one per control tick, the rest
are dropped, and the policy is asked again (docs/method.md section 6). Observations between
replanning points go only to the environment loop: they are never sent to the policy, so they are
neither encoded nor added to the session's memory.

    RMBENCH      = 30/30/30: predict 30, execute all 30, replan.
    ROBOMEMARENA = 20/10/10: predict 20, execute the first 10, drop 10..19, replan.

Pacing: with `rate_hz` set, every action is applied on a fixed schedule (`pacing.Pacer`); with
`rate_hz=None` the loop runs as fast as it can (simulation).

Prefetch (`prefetch_lead=L`, off by default): the request for the next chunk goes out `L` ticks
before the replanning point, in a background thread, so that the reply is ready when the current
chunk runs out. The early request uses the observation returned by the environment after the
`execution - L`-th action of the current chunk, i.e. the observation of tick
`replanning_tick - L`, instead of the observation of the replanning tick itself. The new chunk is
still executed from its first action at the replanning tick; so with prefetch the policy plans
from an observation that is L ticks old. At most one policy call is in flight at a time.

The environment follows the gymnasium API: `reset() -> (obs, info)`,
`step(action) -> (obs, reward, terminated, truncated, info)`. The policy is anything with
`act(observation)` returning an object whose `.actions` is (prediction, action_dim), e.g. a
`PolicySession`.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass
from typing import Any, Protocol

import numpy as np

from taskanchor_client.pacing import JitterStats, Pacer, TickTiming
from taskanchor_client.types import Metadata


@dataclass(frozen=True)
class ExecutionProtocol:
    """How many actions the policy predicts, how many are executed, how often it is called.

    prediction: actions per chunk (the model's prediction horizon H).
    execution: actions executed from each chunk, its first ones (1 <= execution <= prediction).
    replanning: ticks between policy calls. Only replanning == execution is supported: with
    replanning < execution chunks would overlap and need a blending rule (temporal ensembling),
    with replanning > execution the robot would have no action for some ticks.
    """

    prediction: int
    execution: int
    replanning: int

    def __post_init__(self) -> None:
        if not 1 <= self.execution <= self.prediction:
            raise ValueError(
                f"need 1 <= execution <= prediction, got {self.execution} and {self.prediction}"
            )
        if self.replanning != self.execution:
            raise ValueError(
                f"replanning ({self.replanning}) must equal execution ({self.execution}): "
                "overlapping chunks (replanning < execution) are not supported"
            )

    @classmethod
    def from_metadata(cls, metadata: Metadata) -> ExecutionProtocol:
        """The protocol the server's model was trained for."""
        return cls(
            metadata.prediction_horizon, metadata.execution_horizon, metadata.replanning_horizon
        )

    def policy_calls(self, steps: int) -> int:
        """Policy calls an episode of `steps` executed actions makes: ceil(steps / replanning)."""
        return -(-steps // self.replanning)

    def __str__(self) -> str:
        return f"{self.prediction}/{self.execution}/{self.replanning}"


RMBENCH = ExecutionProtocol(prediction=30, execution=30, replanning=30)
ROBOMEMARENA = ExecutionProtocol(prediction=20, execution=10, replanning=10)


class Environment(Protocol):
    """A gymnasium-style environment."""

    def reset(self) -> tuple[Any, Mapping[str, Any]]: ...

    def step(self, action: np.ndarray) -> tuple[Any, float, bool, bool, Mapping[str, Any]]: ...


class ChunkReply(Protocol):
    actions: np.ndarray  # (prediction, action_dim)


class Policy(Protocol):
    """Anything that maps an observation to an action chunk; `PolicySession` is one."""

    def act(self, observation: Any) -> ChunkReply: ...


@dataclass(frozen=True, eq=False)
class StepEvent:
    """One executed action, passed to `on_step` (inside the control loop: keep hooks short).

    tick: 0-based index of the action in the episode.
    call_index / chunk_position: which reply the action came from and its index in that chunk.
    observation, reward, terminated, truncated, info: what `env.step(action)` returned.
    timing: the tick's pacing (None when the loop is not paced).
    """

    tick: int
    call_index: int
    chunk_position: int
    action: np.ndarray
    observation: Any
    reward: float
    terminated: bool
    truncated: bool
    info: Mapping[str, Any]
    timing: TickTiming | None


@dataclass(frozen=True, eq=False)
class ReplyEvent:
    """One policy reply, passed to `on_reply` when its chunk starts executing.

    latency_ms: from the request to the reply; waited_ms: how long the control loop was blocked
    waiting for it (equal to the latency without prefetch, ideally 0 with it).
    """

    call_index: int
    tick: int
    reply: ChunkReply
    latency_ms: float
    waited_ms: float


@dataclass(frozen=True, eq=False)
class EpisodeRecord:
    """What one episode did.

    steps: actions executed. policy_calls: policy calls made (a prefetched chunk the episode
    ended before using counts too; `unused_calls` says how many).
    terminated / truncated: as the environment reported at the last step; truncated is also
    True when `max_steps` ran out.
    latencies_ms: per call, request to reply, measured around `policy.act`.
    waits_ms: per chunk executed, how long the loop was blocked waiting for it.
    period_s: the control period, None when unpaced; ticks: every tick's timing when paced.
    jitter: statistics of the tick lateness when paced, else None.
    """

    protocol: ExecutionProtocol
    steps: int
    policy_calls: int
    unused_calls: int
    terminated: bool
    truncated: bool
    total_reward: float
    final_info: Mapping[str, Any]
    latencies_ms: tuple[float, ...]
    waits_ms: tuple[float, ...]
    period_s: float | None
    ticks: tuple[TickTiming, ...]
    jitter: JitterStats | None
    duration_s: float

    def summary(self) -> dict[str, Any]:
        """The scalar results as a JSON-friendly dict (no per-tick data, no final_info)."""
        latencies = np.array(self.latencies_ms) if self.latencies_ms else np.zeros(1)
        return {
            "protocol": str(self.protocol),
            "steps": self.steps,
            "policy_calls": self.policy_calls,
            "unused_calls": self.unused_calls,
            "terminated": self.terminated,
            "truncated": self.truncated,
            "total_reward": self.total_reward,
            "latency_ms_p50": float(np.percentile(latencies, 50)),
            "latency_ms_max": float(latencies.max()),
            "wait_ms_total": float(sum(self.waits_ms)),
            "period_s": self.period_s,
            "jitter": asdict(self.jitter) if self.jitter is not None else None,
            "duration_s": self.duration_s,
        }


def executed_prefix(protocol: ExecutionProtocol, reply: ChunkReply) -> np.ndarray:
    """The actions of a reply that run: (execution, action_dim) of (prediction, action_dim)."""
    actions = np.asarray(reply.actions)
    if actions.ndim != 2 or actions.shape[0] != protocol.prediction:
        raise ValueError(
            f"protocol {protocol} needs chunks of {protocol.prediction} actions, got actions of "
            f"shape {actions.shape}; build the protocol from the server with "
            "ExecutionProtocol.from_metadata(client.metadata())"
        )
    return actions[: protocol.execution]


class _TimedCall:
    """A policy call started now, synchronously or in the background; `result()` waits."""

    def __init__(
        self, policy: Policy, observation: Any, executor: ThreadPoolExecutor | None
    ) -> None:
        self._start = time.perf_counter()
        self._end = self._start
        self._future: Future[ChunkReply] | None = None
        self._reply: ChunkReply | None = None
        if executor is None:
            self._reply = policy.act(observation)
            self._end = time.perf_counter()
        else:
            self._future = executor.submit(self._run, policy, observation)

    def _run(self, policy: Policy, observation: Any) -> ChunkReply:
        reply = policy.act(observation)
        self._end = time.perf_counter()
        return reply

    def result(self) -> tuple[ChunkReply, float, float]:
        """(reply, latency ms, ms the caller was blocked for it); re-raises the policy's error.

        A synchronous call blocked its caller for its whole latency.
        """
        if self._future is None:
            assert self._reply is not None
            latency_ms = (self._end - self._start) * 1e3
            return self._reply, latency_ms, latency_ms
        wait_start = time.perf_counter()
        reply = self._future.result()
        waited_ms = (time.perf_counter() - wait_start) * 1e3
        return reply, (self._end - self._start) * 1e3, waited_ms


@dataclass(frozen=True)
class RobotLoop:
    """Runs episodes under one execution protocol.

    max_steps: actions per episode at most.
    rate_hz: control rate; None runs as fast as possible (simulation).
    prefetch_lead: ticks before each replanning point at which the next chunk is requested in
    the background (0 = off; else 1 <= prefetch_lead < execution). See the module docstring for
    the observation the early request uses.
    spin_s: how long before each deadline the pacer stops sleeping and spins.
    """

    protocol: ExecutionProtocol
    max_steps: int
    rate_hz: float | None = None
    prefetch_lead: int = 0
    spin_s: float = 1e-3

    def __post_init__(self) -> None:
        if self.max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {self.max_steps}")
        if self.rate_hz is not None and not self.rate_hz > 0:
            raise ValueError(f"rate_hz must be positive or None, got {self.rate_hz}")
        if self.prefetch_lead and not 1 <= self.prefetch_lead < self.protocol.execution:
            raise ValueError(
                f"prefetch_lead must be 0 (off) or in 1..{self.protocol.execution - 1} for "
                f"protocol {self.protocol}, got {self.prefetch_lead}"
            )

    def run(
        self,
        env: Environment,
        policy: Policy,
        *,
        observation_fn: Callable[[Any], Any] | None = None,
        on_step: Callable[[StepEvent], None] | None = None,
        on_reply: Callable[[ReplyEvent], None] | None = None,
    ) -> EpisodeRecord:
        """Reset `env` and run one episode with `policy`.

        observation_fn: maps an env observation to the policy's (identity by default); applied
        only to observations that are sent.
        """
        executor = ThreadPoolExecutor(1, "prefetch") if self.prefetch_lead else None
        try:
            episode = _Episode(self, env, policy, observation_fn, executor)
            return episode.run(on_step, on_reply)
        finally:
            if executor is not None:
                executor.shutdown(wait=True)


class _Episode:
    """The mutable state of one `RobotLoop.run`."""

    def __init__(
        self,
        loop: RobotLoop,
        env: Environment,
        policy: Policy,
        observation_fn: Callable[[Any], Any] | None,
        executor: ThreadPoolExecutor | None,
    ) -> None:
        self.loop = loop
        self.env = env
        self.policy = policy
        self.observe = observation_fn or (lambda observation: observation)
        self.executor = executor
        self.pacer = Pacer(loop.rate_hz, loop.spin_s) if loop.rate_hz is not None else None
        self.pending: _TimedCall | None = None
        self.calls = 0
        self.tick = 0
        self.latencies: list[float] = []
        self.waits: list[float] = []
        self.ticks: list[TickTiming] = []
        self.total_reward = 0.0
        self.terminated = self.truncated = False
        self.info: Mapping[str, Any] = {}
        self.observation: Any = None

    @property
    def over(self) -> bool:
        return self.terminated or self.truncated or self.tick == self.loop.max_steps

    def request(self, background: bool) -> None:
        """Ask the policy about the current observation (in the background: a prefetch)."""
        executor = self.executor if background else None
        self.pending = _TimedCall(self.policy, self.observe(self.observation), executor)
        self.calls += 1

    def run(
        self,
        on_step: Callable[[StepEvent], None] | None,
        on_reply: Callable[[ReplyEvent], None] | None,
    ) -> EpisodeRecord:
        start = time.perf_counter()
        self.observation, self.info = self.env.reset()
        self.request(background=False)
        while self.pending is not None and not self.over:
            reply, latency_ms, waited_ms = self.pending.result()
            self.pending = None
            chunk = executed_prefix(self.loop.protocol, reply)
            call_index = len(self.latencies)
            self.latencies.append(latency_ms)
            self.waits.append(waited_ms)
            if on_reply is not None:
                on_reply(ReplyEvent(call_index, self.tick, reply, latency_ms, waited_ms))
            self.execute(chunk, call_index, on_step)
            if self.pending is None and not self.over:  # no prefetch: ask at the replanning point
                self.request(background=False)
        unused = 0
        if self.pending is not None:  # the episode ended with a prefetched chunk in flight
            self.pending.result()
            unused = 1
        return self.record(unused, time.perf_counter() - start)

    def execute(
        self, chunk: np.ndarray, call_index: int, on_step: Callable[[StepEvent], None] | None
    ) -> None:
        """Run the chunk's actions one per tick, prefetching the next chunk when it is time."""
        lead, max_steps = self.loop.prefetch_lead, self.loop.max_steps
        for position, action in enumerate(chunk):
            timing = self.pacer.wait() if self.pacer is not None else None
            if timing is not None:
                self.ticks.append(timing)
            self.observation, reward, self.terminated, self.truncated, self.info = self.env.step(
                action
            )
            self.total_reward += float(reward)
            if on_step is not None:
                on_step(
                    StepEvent(
                        self.tick,
                        call_index,
                        position,
                        action,
                        self.observation,
                        float(reward),
                        self.terminated,
                        self.truncated,
                        self.info,
                        timing,
                    )
                )
            self.tick += 1
            if self.over:
                return
            ticks_to_replan = len(chunk) - position - 1
            if lead and ticks_to_replan == lead and self.tick + lead < max_steps:
                self.request(background=True)

    def record(self, unused: int, duration_s: float) -> EpisodeRecord:
        reached_limit = self.tick == self.loop.max_steps and not self.terminated
        return EpisodeRecord(
            protocol=self.loop.protocol,
            steps=self.tick,
            policy_calls=self.calls,
            unused_calls=unused,
            terminated=self.terminated,
            truncated=self.truncated or reached_limit,
            total_reward=self.total_reward,
            final_info=self.info,
            latencies_ms=tuple(self.latencies),
            waits_ms=tuple(self.waits),
            period_s=self.pacer.period_s if self.pacer is not None else None,
            ticks=tuple(self.ticks),
            jitter=JitterStats.from_ticks(self.ticks) if self.pacer is not None else None,
            duration_s=duration_s,
        )
