"""Transports: one observation of the default policy through the service in-process, HTTP
msgpack, HTTP JSON, gRPC and the openpi WebSocket, each beside the echo server of its stack.

    server overhead = round trip over the transport - in-process call   (p50s)
    floor           = echo round trip, same client code, same request and reply bytes
    ratio           = server overhead / floor    (1.0: the server adds nothing over its stack)

The same is measured against the stub server (`stub_server`: the real server, the model taken
out) and its own in-process service: that overhead is the server's code alone, while the real
one also holds what a ~20 ms wait between request and reply costs (cold caches, wake-ups).
All calls are timed in turn, in blocks of `BLOCK` calls each, so that a change in the
machine's load reaches them alike. The servers are child processes, and so are the
in-process services (`ChildInProcessService`: timed inside the child, without the pipe).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from typing import Any

import httpx
import numpy as np

from taskanchor_bench.latency.config import LatencyConfig
from taskanchor_bench.latency.in_process import ChildInProcessService
from taskanchor_bench.latency.round_trips import (
    TRANSPORTS,
    GrpcRoundTrip,
    HttpRoundTrip,
    RoundTrip,
    WebSocketRoundTrip,
    openpi_frame,
)
from taskanchor_bench.latency.servers import (
    Endpoints,
    PolicyServerSettings,
    echo_server,
    stub_server,
)
from taskanchor_bench.latency.timing import WALL_CLOCK, LatencyStats, measure_interleaved
from taskanchor_client import HttpPolicyClient, Metadata, Observation

INSTRUCTION = "put the block back where it was"
BLOCK = 10  # consecutive calls of one kind before the next kind's turn
_ECHO_KIND = {"http_msgpack": "msgpack", "http_json": "json"}  # the echo server's reply names


def make_observation(metadata: Metadata, seed: int = 0) -> Observation:
    """A random observation of the cameras and state size the server's metadata lists."""
    rng = np.random.default_rng(seed)
    images = {
        c.name: rng.integers(0, 256, (c.height, c.width, 3), dtype=np.uint8)
        for c in metadata.cameras
    }
    return Observation(images=images, state=rng.standard_normal(metadata.state_dim, np.float32))


@contextlib.contextmanager
def round_trips(
    endpoints: Endpoints, metadata: Metadata, observation: Observation, sessions: bool
) -> Iterator[dict[str, RoundTrip]]:
    """One round trip per transport to `endpoints`, each on a session of its own (`sessions`
    False: the echo server, which keeps none)."""
    client = HttpPolicyClient(endpoints.http_url)

    def session_id() -> str:
        return client.create_session(INSTRUCTION).session_id if sessions else "echo"

    trips: dict[str, RoundTrip] = {
        "http_msgpack": HttpRoundTrip(endpoints.http_url, "msgpack", session_id(), observation),
        "http_json": HttpRoundTrip(endpoints.http_url, "json", session_id(), observation),
        "grpc": GrpcRoundTrip(endpoints.grpc_target, session_id(), observation),
        "websocket": WebSocketRoundTrip(
            endpoints.websocket_url, openpi_frame(metadata, observation, INSTRUCTION)
        ),
    }
    try:
        yield trips
    finally:
        for trip in trips.values():
            trip.close()
        client.close()


def store_replies(echo: Endpoints, real: dict[str, RoundTrip]) -> dict[str, int]:
    """Give the echo server the real server's reply bytes, one of each kind; their sizes."""
    captured = {name: real[name].capture() for name in TRANSPORTS}
    replies = {_ECHO_KIND.get(name, name): body for name, body in captured.items()}
    websocket = real["websocket"]
    assert isinstance(websocket, WebSocketRoundTrip)
    replies["websocket_metadata"] = websocket.metadata_frame
    for kind, body in replies.items():
        httpx.put(f"{echo.http_url}/echo/replies/{kind}", content=body).raise_for_status()
    return {name: len(body) for name, body in captured.items()}


def _p50(timings: list[dict[str, float]], stage: str) -> float | None:
    values = [t[stage] for t in timings if stage in t]
    return float(np.median(values)) if values else None


def _in_process_row(stats: LatencyStats, service: ChildInProcessService) -> dict[str, Any]:
    return {
        **stats.to_dict(),
        "service_total_p50_ms": _p50(service.server_timing, "total"),
        "service_infer_p50_ms": _p50(service.server_timing, "infer"),
    }


def _row(name: str, stats: dict[str, LatencyStats], trips: dict, reply_bytes: int) -> dict:
    real, stub = stats[f"server/{name}"], stats[f"stub/{name}"]
    floor = stats[f"echo/{name}"]
    overhead = real.p50_ms - stats["server/in_process"].p50_ms
    stub_overhead = stub.p50_ms - stats["stub/in_process"].p50_ms
    server = trips["server"][name]
    return {
        "p50_ms": real.p50_ms,
        "echo_p50_ms": floor.p50_ms,
        "in_process_p50_ms": stats["server/in_process"].p50_ms,
        "overhead_ms": overhead,
        "overhead_over_floor": overhead / floor.p50_ms,
        "stub_p50_ms": stub.p50_ms,
        "stub_overhead_ms": stub_overhead,
        "stub_overhead_over_floor": stub_overhead / floor.p50_ms,
        "round_trip": real.to_dict(),
        "echo": floor.to_dict(),
        "stub": stub.to_dict(),
        "server_total_p50_ms": _p50(server.server_timing, "total"),
        "server_infer_p50_ms": _p50(server.server_timing, "infer"),
        "request_bytes": server.request_bytes,
        "reply_bytes": reply_bytes,
    }


def _calls(
    services: dict[str, ChildInProcessService],
    trips: dict[str, dict[str, RoundTrip]],
) -> dict[str, Callable[[], object]]:
    """Every call to time, named `kind/transport` (kind: server, stub, echo)."""
    calls: dict[str, Callable[[], object]] = {
        f"{kind}/in_process": service for kind, service in services.items()
    }
    for kind, per_transport in trips.items():
        calls.update({f"{kind}/{name}": trip for name, trip in per_transport.items()})
    return calls


def run(
    config: LatencyConfig,
    server: Endpoints,
    settings: PolicyServerSettings,
    metadata: Metadata,
    observation: Observation,
) -> dict[str, Any]:
    """`server`: a ready `taskanchor serve` started with `settings`, whose `metadata`."""
    services = {
        "server": ChildInProcessService("policy", settings, INSTRUCTION),
        "stub": ChildInProcessService("stub", settings, INSTRUCTION),
    }
    for service in services.values():
        service.observation = observation.to_wire()
    try:
        with (
            stub_server(settings) as stub,
            echo_server() as echo,
            round_trips(server, metadata, observation, sessions=True) as real,
            round_trips(stub, metadata, observation, sessions=True) as stubbed,
        ):
            reply_bytes = store_replies(echo, real)  # before any echo connection opens
            with round_trips(echo, metadata, observation, sessions=False) as floor:
                trips = {"server": real, "stub": stubbed, "echo": floor}
                stats = measure_interleaved(
                    _calls(services, trips),
                    config.transport_repeats,
                    WALL_CLOCK,
                    block=BLOCK,
                )
            rows = {n: _row(n, stats, trips, reply_bytes[n]) for n in TRANSPORTS}
    finally:
        for service in services.values():
            service.close()
    return {
        "observation": {
            "cameras": [f"{c.name} {c.height}x{c.width}x3 uint8" for c in metadata.cameras],
            "state_dim": metadata.state_dim,
        },
        "server_command": settings.command_line(),
        "in_process": _in_process_row(stats["server/in_process"], services["server"]),
        "stub_in_process": _in_process_row(stats["stub/in_process"], services["stub"]),
        "transports": rows,
    }
