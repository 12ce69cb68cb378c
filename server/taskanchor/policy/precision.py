"""Inference precisions: fp32; bf16 (autocast, where the device has bfloat16 units); int8
(dynamic quantisation of every linear layer, CPU only: weights int8, activations quantised at
each call). Their cost in speed, actions and successes is measured by `taskanchor-bench
precision` (benchmarks/results/precision.md)."""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Iterator

import torch
from torch import nn
from torch.ao.quantization import quantize_dynamic

from taskanchor.policy.routed import RoutedPolicy
from taskanchor.policy.vla_policy import VLAPolicy

PRECISIONS = ("fp32", "bf16", "int8")


class PrecisionError(ValueError):
    pass


def bf16_supported(device: torch.device) -> bool:
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    return device.type == "cpu" and torch.ops.mkldnn._is_mkldnn_bf16_supported()


def prepare(module: nn.Module, precision: str, device: torch.device) -> nn.Module:
    """Check that `precision` runs on `device`; for int8, quantise `module`'s linear layers in
    place. bf16 then needs `autocast` around the calls."""
    if precision not in PRECISIONS:
        raise PrecisionError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    if precision == "bf16" and not bf16_supported(device):
        raise PrecisionError(f"bf16: this {device.type} has no bfloat16 support; use fp32")
    if precision == "int8":
        if device.type != "cpu":
            raise PrecisionError(f"int8 is dynamic quantisation for the CPU, not {device.type}")
        with warnings.catch_warnings():  # torch.ao's eager API warns that torchao succeeds it
            warnings.simplefilter("ignore")
            quantize_dynamic(module, {nn.Linear}, dtype=torch.qint8, inplace=True)
    return module


@contextlib.contextmanager
def autocast(precision: str, device: torch.device) -> Iterator[None]:
    with torch.autocast(device.type, dtype=torch.bfloat16, enabled=precision == "bf16"):
        yield


def with_precision(policy: VLAPolicy | RoutedPolicy, precision: str) -> VLAPolicy | RoutedPolicy:
    """The policy computing at `precision` (changed in place; fp32 leaves it as it is); a policy
    set's every member."""
    if isinstance(policy, RoutedPolicy):
        for member in policy.members.values():
            with_precision(member, precision)
        return policy
    prepare(policy, precision, policy.device)
    if precision == "bf16":
        policy.autocast_dtype = torch.bfloat16
    return policy
