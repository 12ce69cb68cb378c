"""The stateful policy server: one `PolicyService` (sessions, idempotent steps, micro-batching)
behind HTTP, gRPC and an openpi-compatible WebSocket. The wire protocol is docs/protocol.md."""

from taskanchor.policy import step_noise_seed
from taskanchor.serving.auth import ApiKeys
from taskanchor.serving.batching import BatchingConfig, MicroBatcher
from taskanchor.serving.config import ModelConfig, ServerConfig
from taskanchor.serving.server import PolicyServer, checkpoint_loader, serve
from taskanchor.serving.service import PolicyService, RequestTiming
from taskanchor.serving.sessions import (
    EvictionReason,
    InMemorySessionStore,
    Session,
    SessionLimits,
    SessionStore,
    StepReply,
)

__all__ = [
    "ApiKeys",
    "BatchingConfig",
    "EvictionReason",
    "InMemorySessionStore",
    "MicroBatcher",
    "ModelConfig",
    "PolicyServer",
    "PolicyService",
    "RequestTiming",
    "ServerConfig",
    "Session",
    "SessionLimits",
    "SessionStore",
    "StepReply",
    "checkpoint_loader",
    "serve",
    "step_noise_seed",
]
