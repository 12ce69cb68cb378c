"""Jitter of the robot-loop pacing (`taskanchor_client.pacing.Pacer`) at several control rates.

For each rate, a fake environment and a fake policy run under the RoboMemArena protocol
(20/10/10) through `RobotLoop`: first a short burn-in episode (not recorded), then the measured
one. Jitter is the lateness of each tick, actual - scheduled start of `env.step`, in ms; the first
(anchor) tick is left out. An overrun is a tick whose wait began after its deadline.

    python -m taskanchor_bench.runtime_jitter --output benchmarks/results/runtime_jitter.md
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from taskanchor_client.runtime import ROBOMEMARENA, ExecutionProtocol, RobotLoop

DEFAULT_RATES_HZ = (10.0, 50.0, 100.0)
BURN_IN_TICKS = 20


@dataclass(frozen=True)
class _Chunk:
    actions: np.ndarray  # (prediction, action_dim)


class FakePolicy:
    """Returns zeros after sleeping `latency_s` (a stand-in for a network round trip)."""

    def __init__(self, prediction: int, action_dim: int = 7, latency_s: float = 0.0) -> None:
        self._chunk = _Chunk(np.zeros((prediction, action_dim), np.float32))
        self._latency_s = latency_s

    def act(self, observation: Any) -> _Chunk:
        if self._latency_s:
            time.sleep(self._latency_s)
        return self._chunk


class FakeEnv:
    """A gymnasium-style env whose step costs `step_s` of busy work (a controller update)."""

    def __init__(self, step_s: float = 0.0) -> None:
        self._step_s = step_s
        self._observation = {"state": np.zeros(7, np.float32)}

    def reset(self) -> tuple[dict[str, Any], dict[str, Any]]:
        return self._observation, {}

    def step(self, action: np.ndarray) -> tuple[dict[str, Any], float, bool, bool, dict]:
        end = time.perf_counter() + self._step_s
        while time.perf_counter() < end:
            pass
        return self._observation, 0.0, False, False, {}


def measure_rate(
    rate_hz: float,
    seconds: float,
    protocol: ExecutionProtocol = ROBOMEMARENA,
    policy_latency_ms: float = 2.0,
    env_step_ms: float = 0.2,
    prefetch_lead: int = 0,
) -> dict[str, Any]:
    """One rate: burn-in, then `seconds` of paced ticks; the jitter statistics as a dict."""
    policy = FakePolicy(protocol.prediction, latency_s=policy_latency_ms / 1e3)
    env = FakeEnv(step_s=env_step_ms / 1e3)
    RobotLoop(protocol, BURN_IN_TICKS, rate_hz=rate_hz).run(env, policy)
    loop = RobotLoop(
        protocol, max(2, round(seconds * rate_hz)), rate_hz=rate_hz, prefetch_lead=prefetch_lead
    )
    record = loop.run(env, policy)
    assert record.jitter is not None
    worst = max(record.ticks[1:], key=lambda tick: tick.lateness_s)
    return {
        "rate_hz": rate_hz,
        "period_ms": 1e3 / rate_hz,
        "steps": record.steps,
        "policy_calls": record.policy_calls,
        "duration_s": record.duration_s,
        **asdict(record.jitter),
        # Whether the worst tick followed a policy call tells a slow call from a stall.
        "worst_tick": worst.index,
        "worst_tick_after_policy_call": worst.index % protocol.replanning == 0,
    }


def run(
    rates_hz: Sequence[float] = DEFAULT_RATES_HZ,
    seconds: float = 5.0,
    policy_latency_ms: float = 2.0,
    env_step_ms: float = 0.2,
    prefetch_lead: int = 0,
) -> dict[str, Any]:
    """Measure every rate; returns the configuration, the machine and one row per rate."""
    return {
        "config": {
            "protocol": str(ROBOMEMARENA),
            "seconds_per_rate": seconds,
            "burn_in_ticks": BURN_IN_TICKS,
            "policy_latency_ms": policy_latency_ms,
            "env_step_ms": env_step_ms,
            "prefetch_lead": prefetch_lead,
            "spin_ms": 1.0,
        },
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(),
            "python": platform.python_version(),
            "cpu_count": os.cpu_count(),
            "load_average_1m": os.getloadavg()[0],
        },
        "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "results": [
            measure_rate(
                rate,
                seconds,
                policy_latency_ms=policy_latency_ms,
                env_step_ms=env_step_ms,
                prefetch_lead=prefetch_lead,
            )
            for rate in rates_hz
        ],
    }


def to_markdown(results: dict[str, Any], command: str) -> str:
    """The results as the page committed under benchmarks/results/."""
    config, machine = results["config"], results["machine"]
    lines = [
        "# Robot-loop pacing jitter",
        "",
        f"Command: `{command}`",
        "",
        f"Machine: {machine['platform']}, {machine['processor']}, {machine['cpu_count']} CPUs, "
        f"Python {machine['python']}, load {machine['load_average_1m']:.2f} (1 min) at start; "
        f"{results['date']}.",
        "",
        f"Setup: `RobotLoop` with protocol {config['protocol']}, a fake env whose step busy-waits "
        f"{config['env_step_ms']} ms, a fake policy that sleeps {config['policy_latency_ms']} ms "
        f"per call (synchronous, prefetch_lead={config['prefetch_lead']}), the pacer sleeping "
        f"until {config['spin_ms']} ms before each deadline and spinning the rest; "
        f"{config['burn_in_ticks']} burn-in ticks, then {config['seconds_per_rate']} s measured "
        "per rate.",
        "",
        "Jitter = actual - scheduled start of each tick's `env.step` (the first, anchoring tick "
        "left out). Overrun = a tick whose wait began after its deadline. Worst tick: the index "
        "of the latest tick, and whether a (synchronous) policy call came right before it.",
        "",
        "| rate (Hz) | period (ms) | ticks | policy calls | jitter p50 (ms) | p95 (ms) | p99 (ms) "
        "| max (ms) | mean (ms) | overruns | worst tick |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in results["results"]:
        lines.append(
            f"| {row['rate_hz']:g} | {row['period_ms']:.1f} | {row['ticks']} | "
            f"{row['policy_calls']} | {row['p50_ms']:.4f} | {row['p95_ms']:.4f} | "
            f"{row['p99_ms']:.4f} | {row['max_ms']:.3f} | {row['mean_ms']:.4f} | "
            f"{row['overruns']} | {row['worst_tick']}"
            f"{' (after a policy call)' if row['worst_tick_after_policy_call'] else ''} |"
        )
    lines += [
        "",
        "The machine is shared (other processes compete for its CPUs), so the tail (p99, max) is",
        "an upper bound of what the loop does on a quiet, pinned core.",
        "",
    ]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--rates", type=float, nargs="+", default=list(DEFAULT_RATES_HZ), help="control rates, Hz"
    )
    parser.add_argument("--seconds", type=float, default=5.0, help="measured seconds per rate")
    parser.add_argument(
        "--policy-latency-ms", type=float, default=2.0, help="the fake policy's sleep per call"
    )
    parser.add_argument("--env-step-ms", type=float, default=0.2, help="the fake env's step cost")
    parser.add_argument(
        "--prefetch-lead", type=int, default=0, help="ticks of prefetch (0 = synchronous calls)"
    )
    parser.add_argument("--output", help="write the markdown page here (default: print it)")
    args = parser.parse_args(argv)
    results = run(
        args.rates, args.seconds, args.policy_latency_ms, args.env_step_ms, args.prefetch_lead
    )
    argv_text = " ".join(sys.argv[1:] if argv is None else argv)
    page = to_markdown(results, f"python -m taskanchor_bench.runtime_jitter {argv_text}".strip())
    if args.output:
        with open(args.output, "w") as out:
            out.write(page)
    print(page)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
