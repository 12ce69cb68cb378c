"""The robot-loop runtime: which actions run, which observations reach the policy, pacing."""

import math
import threading
import time

import numpy as np
import pytest

from taskanchor_client.pacing import JitterStats, Pacer
from taskanchor_client.runtime import (
    RMBENCH,
    ROBOMEMARENA,
    ExecutionProtocol,
    RobotLoop,
)
from taskanchor_client.types import Metadata

ACTION_DIM = 2


class CountingPolicy:
    """Chunk k holds k * 1000 + position in every action dimension; records what it was shown."""

    def __init__(self, prediction, delay_s=0.0):
        self.prediction = prediction
        self.delay_s = delay_s
        self.seen: list[int] = []  # the tick of each observation it received
        self.threads: set[str] = set()

    def act(self, observation):
        call = len(self.seen)
        self.seen.append(observation["tick"])
        self.threads.add(threading.current_thread().name)
        if self.delay_s:
            time.sleep(self.delay_s)
        column = call * 1000 + np.arange(self.prediction, dtype=np.float32)
        return _Reply(np.repeat(column[:, None], ACTION_DIM, axis=1))


class _Reply:
    def __init__(self, actions):
        self.actions = actions


class RecordingEnv:
    """Observation = the index of the next tick; ends (terminated) after `terminate_at` steps."""

    def __init__(self, terminate_at=None):
        self.terminate_at = terminate_at
        self.executed: list[float] = []

    def reset(self):
        self.executed.clear()
        return {"tick": 0}, {"reset": True}

    def step(self, action):
        assert action.shape == (ACTION_DIM,) and action[0] == action[1]
        self.executed.append(float(action[0]))
        tick = len(self.executed)
        done = self.terminate_at is not None and tick >= self.terminate_at
        return {"tick": tick}, 1.0, done, False, {"tick": tick}


def _expected(protocol, steps):
    """Chunk k's first `execution` actions, in order, cut at `steps`."""
    actions = [
        k * 1000 + i for k in range(protocol.policy_calls(steps)) for i in range(protocol.execution)
    ]
    return actions[:steps]


@pytest.mark.parametrize("steps", [95, 90, 1, 31])
def test_rmbench_executes_every_action_of_every_chunk_once_in_order(steps):
    env, policy = RecordingEnv(), CountingPolicy(30)
    record = RobotLoop(RMBENCH, max_steps=steps).run(env, policy)
    assert env.executed == _expected(RMBENCH, steps)
    assert env.executed == [float(k * 1000 + i) for k in range(4) for i in range(30)][:steps]
    assert record.policy_calls == math.ceil(steps / 30) == len(policy.seen)
    assert policy.seen == [30 * k for k in range(record.policy_calls)]
    assert record.steps == steps and record.truncated and not record.terminated
    assert record.total_reward == steps and record.final_info == {"tick": steps}


@pytest.mark.parametrize("steps", [95, 100, 7])
def test_robomemarena_executes_the_first_ten_and_never_the_rest(steps):
    env, policy = RecordingEnv(), CountingPolicy(20)
    record = RobotLoop(ROBOMEMARENA, max_steps=steps).run(env, policy)
    assert env.executed == _expected(ROBOMEMARENA, steps)
    positions = {int(a) % 1000 for a in env.executed}
    assert positions <= set(range(10)) and positions.isdisjoint(range(10, 20))
    assert record.policy_calls == math.ceil(steps / 10)
    # only the replanning points' observations reach the policy
    assert policy.seen == [10 * k for k in range(record.policy_calls)]


def test_termination_stops_the_episode():
    env, policy = RecordingEnv(terminate_at=15), CountingPolicy(20)
    record = RobotLoop(ROBOMEMARENA, max_steps=100).run(env, policy)
    assert record.steps == 15 and record.terminated and not record.truncated
    assert record.policy_calls == 2 and env.executed == _expected(ROBOMEMARENA, 15)


@pytest.mark.parametrize(("protocol", "lead"), [(ROBOMEMARENA, 3), (RMBENCH, 1), (RMBENCH, 29)])
def test_prefetch_executes_the_same_actions(protocol, lead):
    plain_env, plain_policy = RecordingEnv(), CountingPolicy(protocol.prediction)
    plain = RobotLoop(protocol, max_steps=97).run(plain_env, plain_policy)
    env, policy = RecordingEnv(), CountingPolicy(protocol.prediction)
    record = RobotLoop(protocol, max_steps=97, prefetch_lead=lead).run(env, policy)
    assert env.executed == plain_env.executed
    assert record.policy_calls == plain.policy_calls and record.unused_calls == 0
    # the early requests carry the observation `lead` ticks before each replanning point
    replan = protocol.replanning
    assert policy.seen == [0] + [replan * k - lead for k in range(1, record.policy_calls)]
    assert any(name.startswith("prefetch") for name in policy.threads)


def test_prefetch_hides_latency_from_the_paced_loop():
    protocol = ExecutionProtocol(prediction=20, execution=10, replanning=10)
    env, policy = RecordingEnv(), CountingPolicy(20, delay_s=0.004)
    record = RobotLoop(protocol, max_steps=30, rate_hz=200, prefetch_lead=5).run(env, policy)
    assert env.executed == _expected(protocol, 30)
    assert record.waits_ms[0] == record.latencies_ms[0]  # the first chunk cannot be prefetched
    assert len(record.waits_ms) == 3 and len(record.latencies_ms) == 3


def test_prefetch_in_flight_when_the_episode_ends_is_awaited():
    env, policy = RecordingEnv(terminate_at=18), CountingPolicy(20)
    record = RobotLoop(ROBOMEMARENA, max_steps=100, prefetch_lead=4).run(env, policy)
    assert record.steps == 18 and record.policy_calls == 3 and record.unused_calls == 1
    assert policy.seen == [0, 6, 16]


def test_paced_loop_reports_its_period_and_jitter():
    env, policy = RecordingEnv(), CountingPolicy(20)
    record = RobotLoop(ROBOMEMARENA, max_steps=40, rate_hz=200).run(env, policy)
    assert record.period_s == pytest.approx(0.005)
    assert len(record.ticks) == 40 and record.jitter is not None and record.jitter.ticks == 39
    assert record.jitter.max_ms >= record.jitter.p50_ms >= 0
    # the pacer never runs ahead of its schedule: 39 periods at least between first and last
    assert record.ticks[-1].actual_s - record.ticks[0].scheduled_s >= 39 * 0.005 - 1e-9
    summary = record.summary()
    assert summary["protocol"] == "20/10/10" and summary["jitter"]["ticks"] == 39


def test_unpaced_loop_has_no_jitter():
    record = RobotLoop(RMBENCH, max_steps=5).run(RecordingEnv(), CountingPolicy(30))
    assert record.period_s is None and record.jitter is None and record.ticks == ()


def test_hooks_see_every_step_and_reply():
    steps, replies = [], []
    RobotLoop(ROBOMEMARENA, max_steps=25).run(
        RecordingEnv(),
        CountingPolicy(20),
        observation_fn=lambda obs: {"tick": obs["tick"]},
        on_step=steps.append,
        on_reply=replies.append,
    )
    assert [(e.tick, e.call_index, e.chunk_position) for e in steps[9:12]] == [
        (9, 0, 9),
        (10, 1, 0),
        (11, 1, 1),
    ]
    assert [e.observation["tick"] for e in steps] == list(range(1, 26))
    assert [(r.call_index, r.tick) for r in replies] == [(0, 0), (1, 10), (2, 20)]
    assert all(r.latency_ms >= 0 and r.reply.actions.shape == (20, 2) for r in replies)


def test_wrong_chunk_length_is_refused():
    with pytest.raises(ValueError, match="needs chunks of 20 actions, got actions of shape"):
        RobotLoop(ROBOMEMARENA, max_steps=5).run(RecordingEnv(), CountingPolicy(30))


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ((10, 20, 20), "execution <= prediction"),
        ((10, 0, 0), "1 <= execution"),
        ((20, 10, 5), "must equal execution"),
        ((20, 10, 15), "must equal execution"),
    ],
)
def test_protocol_validation(fields, message):
    with pytest.raises(ValueError, match=message):
        ExecutionProtocol(*fields)


def test_loop_validation():
    with pytest.raises(ValueError, match="prefetch_lead must be 0"):
        RobotLoop(ROBOMEMARENA, max_steps=10, prefetch_lead=10)
    with pytest.raises(ValueError, match="rate_hz"):
        RobotLoop(ROBOMEMARENA, max_steps=10, rate_hz=0)
    with pytest.raises(ValueError, match="max_steps"):
        RobotLoop(ROBOMEMARENA, max_steps=0)


def test_protocol_from_metadata(wire):
    protocol = ExecutionProtocol.from_metadata(Metadata.from_http(wire.metadata()))
    assert protocol == ROBOMEMARENA and str(protocol) == "20/10/10"


class FakeClock:
    """Time that moves only when slept on (oversleeping by `late_s`) or read (1 µs a read)."""

    def __init__(self, late_s=0.0):
        self.now = 100.0
        self.late_s = late_s
        self.sleeps: list[float] = []

    def clock(self):
        self.now += 1e-6
        return self.now

    def sleep(self, seconds):
        self.sleeps.append(seconds)
        self.now += seconds + self.late_s


def test_pacer_sleeps_then_spins_to_the_deadline():
    fake = FakeClock(late_s=0.0005)
    pacer = Pacer(100, spin_s=0.001, clock=fake.clock, sleep=fake.sleep)
    first = pacer.wait()
    second = pacer.wait()
    assert first.lateness_s == 0 and not first.overrun
    assert second.scheduled_s == pytest.approx(first.scheduled_s + 0.01)
    assert 0 <= second.lateness_s < 2e-6  # the spin absorbed the 0.5 ms oversleep
    assert fake.sleeps[0] == pytest.approx(0.009, abs=1e-5)  # stops sleeping 1 ms early


def test_pacer_counts_overruns_and_reanchors():
    fake = FakeClock()
    pacer = Pacer(100, clock=fake.clock, sleep=fake.sleep)
    first = pacer.wait()
    fake.now += 0.025  # the work of tick 0 took 2.5 periods
    late = pacer.wait()
    assert late.overrun and late.lateness_s == pytest.approx(0.015, abs=1e-5)
    on_time = pacer.wait()
    assert not on_time.overrun
    assert on_time.scheduled_s == pytest.approx(late.actual_s + 0.01)  # not back to back
    stats = JitterStats.from_ticks([first, late, on_time])  # the anchor tick is left out
    assert stats.ticks == 2 and stats.overruns == 1
    assert stats.max_ms == pytest.approx(late.lateness_s * 1e3, rel=1e-3)
