"""Policies the server runs: a VLA backbone with an optional TaskAnchor adapter."""

from taskanchor.policy.checkpoint import (
    CheckpointError,
    build_policy,
    load_checkpoint,
    load_policy,
    save_checkpoint,
    small_adapter_config,
)
from taskanchor.policy.interface import (
    CameraSpec,
    MemoryCodec,
    Policy,
    PolicyEntry,
    PolicyInput,
    PolicyMetadata,
    PolicyOutput,
    step_noise_seed,
)
from taskanchor.policy.routed import RoutedMemory, RoutedPolicy, write_policy_set
from taskanchor.policy.variants import Variant
from taskanchor.policy.vla_policy import VLAPolicy

__all__ = [
    "CameraSpec",
    "CheckpointError",
    "MemoryCodec",
    "Policy",
    "PolicyEntry",
    "PolicyInput",
    "PolicyMetadata",
    "PolicyOutput",
    "RoutedMemory",
    "RoutedPolicy",
    "VLAPolicy",
    "Variant",
    "build_policy",
    "load_checkpoint",
    "load_policy",
    "save_checkpoint",
    "small_adapter_config",
    "step_noise_seed",
    "write_policy_set",
]
