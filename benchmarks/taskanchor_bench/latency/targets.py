"""The project's latency goals, each read from one run's results as a ratio.

A goal whose inputs the run did not measure (a `--quick` run has no 1000-frame history) is
reported as not measured, never as passed.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

TARGET_FRAMES, BASE_FRAMES, TARGET_SESSIONS = 1000, 10, 8
TRANSPORT_TARGETS = {"http_msgpack": "HTTP msgpack", "grpc": "gRPC", "websocket": "WebSocket"}


@dataclass(frozen=True)
class Target:
    number: str  # 3a-3c: the three transports of goal 3; 4a-4c: batching
    key: str
    goal: str
    ratio: str  # what the measured number is
    measured: float | None
    threshold: float
    at_most: bool  # passes when measured <= threshold (else when >=)
    note: str = ""

    @property
    def passed(self) -> bool | None:
        if self.measured is None:
            return None
        if self.at_most:
            return self.measured <= self.threshold
        return self.measured >= self.threshold

    @property
    def verdict(self) -> str:
        return {True: "PASS", False: "MISS", None: "NOT MEASURED"}[self.passed]

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "passed": self.passed, "verdict": self.verdict}


def _row(sweep: list[dict[str, Any]], frames: int) -> dict[str, Any] | None:
    return next((row for row in sweep if row["frames"] == frames), None)


def history_targets(sweep: list[dict[str, Any]]) -> list[Target]:
    short, long = _row(sweep, BASE_FRAMES), _row(sweep, TARGET_FRAMES)
    missing = f"needs {BASE_FRAMES} and {TARGET_FRAMES} frames in --frames"
    growth = (
        None if short is None or long is None else long["serving_p50_ms"] / short["serving_p50_ms"]
    )
    speedup = None if long is None else long["reference_p50_ms"] / long["serving_p50_ms"]
    return [
        Target(
            "1",
            "serving_growth",
            f"serving path at {TARGET_FRAMES} past frames <= 1.1x its latency at {BASE_FRAMES} "
            "(pi05 shapes)",
            f"serving p50 @{TARGET_FRAMES} / serving p50 @{BASE_FRAMES}",
            growth,
            1.1,
            at_most=True,
            note="" if growth is not None else missing,
        ),
        Target(
            "2",
            "reference_over_serving",
            f"reference path at {TARGET_FRAMES} frames >= 10x the serving path (pi05 shapes)",
            f"reference p50 @{TARGET_FRAMES} / serving p50 @{TARGET_FRAMES}",
            speedup,
            10.0,
            at_most=False,
            note="" if speedup is not None else missing,
        ),
    ]


def transport_targets(transports: dict[str, dict[str, Any]]) -> list[Target]:
    """Read from the stub columns: with the model taken out of both the server and the
    in-process service, the difference is the server's own code, not the model's run-to-run
    variation (a ~20 ms forward whose spread alone exceeds a ~1 ms floor)."""
    return [
        Target(
            f"3{letter}",
            f"server_overhead_{name}",
            f"server overhead over {label} (round trip - in-process call) <= 1.3x the echo "
            "floor for the same payload",
            f"(stub {label} p50 - stub in-process p50) / {label} echo p50",
            transports[name]["stub_overhead_over_floor"] if name in transports else None,
            1.3,
            at_most=True,
            note="the model taken out (stub server): the server's own code",
        )
        for letter, (name, label) in zip("abc", TRANSPORT_TARGETS.items(), strict=True)
    ]


CEILING_TRANSPORTS = {"http_msgpack": "HTTP msgpack", "grpc": "gRPC"}


def concurrency_targets(concurrency: dict[str, Any]) -> list[Target]:
    measured = concurrency["batched_over_unbatched"]
    most = concurrency["most_sessions"]
    if most != TARGET_SESSIONS:
        note = f"needs {TARGET_SESSIONS} in --sessions"
    elif measured is None:
        note = "no unbatched call completed in the window; raise --duration-s"
    else:
        note = ""
    of_ceiling = [
        Target(
            f"4{letter}",
            f"batching_of_ceiling_{name}",
            f"with {TARGET_SESSIONS} concurrent sessions over {label}, batched throughput >= "
            "0.85 of the policy's own `act_batch` at that batch (measured around it)",
            f"calls/s over {label} / act_batch sessions/s @{most}",
            concurrency["of_ceiling"][name] if most == TARGET_SESSIONS else None,
            0.85,
            at_most=False,
            note=f"needs {TARGET_SESSIONS} in --sessions" if most != TARGET_SESSIONS else "",
        )
        for letter, (name, label) in zip("bc", CEILING_TRANSPORTS.items(), strict=True)
    ]
    return [batched_target(measured, most, note), *of_ceiling]


def batched_target(measured: float | None, most: int, note: str) -> Target:
    return Target(
        "4a",
        "batching_throughput",
        f"with {TARGET_SESSIONS} concurrent sessions, batched throughput >= 3x unbatched",
        f"throughput batched / unbatched @{most} sessions",
        measured if most == TARGET_SESSIONS else None,
        3.0,
        at_most=False,
        note=note,
    )


def efficiency_target(efficiency: dict[str, Any]) -> Target:
    pi05 = efficiency["presets"].get("pi05")
    return Target(
        "5",
        "compute_efficiency",
        "adapter compute efficiency >= 50 % of measured GEMM throughput at pi05 shapes",
        "adapter GFLOP/s / square fp32 GEMM GFLOP/s",
        None if pi05 is None else pi05["fraction_of_gemm"],
        0.5,
        at_most=False,
        note="" if pi05 is not None else "needs pi05 in --presets",
    )


def evaluate(results: dict[str, Any]) -> list[Target]:
    """Every goal from the sections of `results` (the `latency` command's output)."""
    return [
        *history_targets(results["history_sweep"]),
        *transport_targets(results["transports"]),
        *concurrency_targets(results["concurrency"]),
        efficiency_target(results["compute_efficiency"]),
    ]
