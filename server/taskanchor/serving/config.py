"""The configuration of one server process: what to load, where to listen, and the limits."""

from __future__ import annotations

from dataclasses import dataclass, field
from urllib.parse import urlsplit

from taskanchor.policy.precision import PRECISIONS
from taskanchor.policy.vla_policy import MEMORY_PATHS
from taskanchor.serving.batching import BatchingConfig
from taskanchor.serving.sessions import SessionLimits


@dataclass(frozen=True)
class ModelConfig:
    """checkpoint: "default" (the shipped policy) or a checkpoint folder; memory_path: the
    adapter's constant-size running sums ("serving") or the paper's full memory bank
    ("reference"); device: a torch device, or "auto" (cuda when there is one); threads: torch
    CPU threads (None: torch's default); policy: "module:factory", a lab's own backbone with an
    adapter attached (taskanchor.policy.plugin), instead of a checkpoint; precision: fp32, bf16
    or int8 inference (taskanchor.policy.precision)."""

    checkpoint: str = "default"
    memory_path: str = "serving"
    device: str = "auto"
    threads: int | None = None
    policy: str | None = None
    precision: str = "fp32"

    def __post_init__(self) -> None:
        if not self.checkpoint:
            raise ValueError(
                "checkpoint must be a shipped checkpoint's name or a checkpoint folder"
            )
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {PRECISIONS}, got {self.precision!r}")
        if self.policy is not None and self.checkpoint != "default":
            raise ValueError("give a checkpoint or a policy factory, not both")
        if self.memory_path not in MEMORY_PATHS:
            raise ValueError(f"memory_path must be one of {MEMORY_PATHS}, got {self.memory_path!r}")
        if self.threads is not None and self.threads < 1:
            raise ValueError(f"threads must be >= 1, got {self.threads}")


def check_session_store(store: str) -> None:
    """`memory` (this process) or `redis://HOST[:PORT][/DB]`; a ValueError saying which part
    is wrong otherwise."""
    if store == "memory":
        return
    url = urlsplit(store)
    if url.scheme != "redis" or not url.hostname:
        raise ValueError(f"session_store must be 'memory' or redis://HOST:PORT/DB, got {store!r}")
    url.port  # noqa: B018  (raises ValueError for a port that is not a number in 0..65535)
    db = url.path.lstrip("/") or "0"
    if not db.isdigit():
        raise ValueError(f"the Redis database of {store!r} must be a number, got {db!r}")


@dataclass(frozen=True)
class ServerConfig:
    """grpc_port None: no gRPC server. Port 0: any free port (the tests use it).
    session_store: "memory", or redis://HOST:PORT/DB shared by replicas, which write a session's
    whole memory every `snapshot_every` steps and only the step's new frame in between."""

    host: str = "0.0.0.0"
    http_port: int = 8000
    grpc_port: int | None = 50051
    max_request_bytes: int = 16 * 2**20
    shutdown_grace_s: float = 10.0  # in-flight calls get this long to finish on SIGTERM
    model: ModelConfig = field(default_factory=ModelConfig)
    batching: BatchingConfig = field(default_factory=BatchingConfig)
    sessions: SessionLimits = field(default_factory=SessionLimits)
    session_store: str = "memory"
    snapshot_every: int = 32

    def __post_init__(self) -> None:
        check_session_store(self.session_store)
        if self.snapshot_every < 1:
            raise ValueError(f"snapshot_every must be >= 1, got {self.snapshot_every}")
        for name in ("http_port", "grpc_port"):
            port = getattr(self, name)
            if port is not None and not 0 <= port <= 65535:
                raise ValueError(f"{name} must be in 0..65535, got {port}")
        if self.http_port != 0 and self.http_port == self.grpc_port:
            raise ValueError(f"http_port and grpc_port are both {self.http_port}")
        if self.max_request_bytes < 1024:
            raise ValueError(f"max_request_bytes must be >= 1024, got {self.max_request_bytes}")
        if self.shutdown_grace_s < 0:
            raise ValueError(f"shutdown_grace_s must be >= 0, got {self.shutdown_grace_s}")

    @property
    def sweep_interval_s(self) -> float:
        """How often idle sessions are swept out (they also expire when next looked up)."""
        return min(30.0, self.sessions.idle_ttl_s / 4)
