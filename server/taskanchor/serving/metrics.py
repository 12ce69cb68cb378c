"""Prometheus metrics of one server, in a registry of its own (so two servers in one process, as
in the tests, never share counters)."""

from __future__ import annotations

from prometheus_client import CONTENT_TYPE_LATEST as CONTENT_TYPE
from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest

from taskanchor.serving.sessions import EvictionReason, StoreStats
from taskanchor.serving.telemetry import Telemetry

# Stages of an act call, in the order they happen; the names of `timing_ms` in the reply, plus
# encode_reply (measured after the reply was built, so only here).
STAGES = ("decode", "queue", "encode", "adapter", "action_head", "infer", "encode_reply", "total")
CLIENT_CLOSED = "client_closed"  # the status of a request whose client left before its reply
_SECONDS = (0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0)
_BATCH_SIZES = (1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64, 128)
# The act calls of each transport: what the dashboard's per-transport rates and latencies count.
ACT_ENDPOINTS = frozenset({"/v1/sessions/{session_id}/act", "/act", "Act", "StreamAct", "/openpi"})

__all__ = ["CLIENT_CLOSED", "CONTENT_TYPE", "STAGES", "ServerMetrics"]


class ServerMetrics:
    def __init__(self) -> None:
        self.recent = Telemetry()  # the last minute, for the dashboard
        self.registry = CollectorRegistry()
        r = self.registry
        self.requests = Counter(
            "taskanchor_requests",
            "Requests answered, by transport (http, grpc, websocket), endpoint and status",
            ["transport", "endpoint", "status"],
            registry=r,
        )
        self.request_seconds = Histogram(
            "taskanchor_request_seconds",
            "Time from receipt to reply, by transport and endpoint",
            ["transport", "endpoint"],
            buckets=_SECONDS,
            registry=r,
        )
        self.stage_seconds = Histogram(
            "taskanchor_stage_seconds",
            "Time of each stage of an act call: " + ", ".join(STAGES),
            ["stage"],
            buckets=_SECONDS,
            registry=r,
        )
        self.batch_size = Histogram(
            "taskanchor_batch_size",
            "Act calls per model forward",
            buckets=_BATCH_SIZES,
            registry=r,
        )
        self.model_busy = Counter(
            "taskanchor_model_busy_seconds",
            "Wall time the model spent in forwards (its rate: the model's utilisation)",
            registry=r,
        )
        self.active_sessions = Gauge("taskanchor_active_sessions", "Open sessions", registry=r)
        self.session_memory_bytes = Gauge(
            "taskanchor_session_memory_bytes", "Memory held by all sessions", registry=r
        )
        self.sessions_created = Counter(
            "taskanchor_sessions_created", "Sessions created", registry=r
        )
        self.sessions_used = Counter(
            "taskanchor_sessions_used",
            "Act calls answered for a session: computed, or replayed from the stored reply",
            ["outcome"],
            registry=r,
        )
        self.sessions_evicted = Counter(
            "taskanchor_sessions_evicted", "Sessions evicted by the store", ["reason"], registry=r
        )
        self.sessions_closed = Counter(
            "taskanchor_sessions_closed", "Sessions closed by their client", registry=r
        )
        self.ready = Gauge("taskanchor_ready", "1 once the model is loaded and warm", registry=r)
        for reason in EvictionReason:
            self.sessions_evicted.labels(reason.value)
        for outcome in ("computed", "replayed"):
            self.sessions_used.labels(outcome)

    def observe_request(self, transport: str, endpoint: str, status: str, seconds: float) -> None:
        self.requests.labels(transport, endpoint, status).inc()
        self.request_seconds.labels(transport, endpoint).observe(seconds)
        if endpoint in ACT_ENDPOINTS:
            self.recent.requests.add(transport, seconds * 1000.0)

    def observe_stages(self, timing_ms: dict[str, float]) -> None:
        for stage, ms in timing_ms.items():
            self.stage_seconds.labels(stage).observe(ms / 1000.0)
            self.recent.stages.add(stage, ms)

    def observe_batch(self, size: int, seconds: float) -> None:
        self.batch_size.observe(size)
        self.model_busy.inc(seconds)
        self.recent.batches.add("", size)

    def observe_eviction(self, session_id: str, reason: EvictionReason) -> None:
        self.sessions_evicted.labels(reason.value).inc()
        self.recent.forget(session_id)

    def observe_store(self, stats: StoreStats) -> None:
        self.active_sessions.set(stats.sessions)
        self.session_memory_bytes.set(stats.memory_bytes)

    def render(self) -> bytes:
        """The Prometheus text exposition (`CONTENT_TYPE`)."""
        return generate_latest(self.registry)
