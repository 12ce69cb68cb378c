"""Adapter overhead: the base policy alone vs base + adapter, per call (one session, B = 1).

- Paper shapes (`pi05`, `xvla`): the paper-size adapter on random tokens of the backbone's
  shapes, and a stand-in base (`stand_in.StandInBase`), whose own cost is reported beside it.
  Three calls are timed in turn: the base alone, the adapter step alone (serving path, a memory
  of `overhead_frames` frames, the new frame's terms included), and the adapter followed by the
  base reading X~ and the coordinate prompt.
- The shipped default policy: `act_batch` of the policy with its adapter vs the same backbone
  as a REACTIVE policy (no adapter), on the same observation, beside the adapter step alone on
  the encoded tokens; the policy's own `timing_ms` split (encode / adapter / action head) too.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import torch

from taskanchor.adapter import build_prompt
from taskanchor.backbone import BackboneConfig
from taskanchor.policy import PolicyInput, Variant, VLAPolicy, load_policy
from taskanchor_bench.latency.config import LatencyConfig
from taskanchor_bench.latency.flops import counted_flops, serving_step_flops
from taskanchor_bench.latency.memories import random_frames, serving_memory
from taskanchor_bench.latency.paper_shapes import paper_adapter, random_tokens
from taskanchor_bench.latency.stand_in import StandInBase
from taskanchor_bench.latency.timing import DeviceClock, LatencyStats, measure_interleaved

INSTRUCTION = "put the block back where it was"


def _overhead(base: LatencyStats, combined: LatencyStats) -> dict[str, float]:
    ms = combined.p50_ms - base.p50_ms
    return {"overhead_p50_ms": ms, "overhead_p50_pct": 100.0 * ms / base.p50_ms}


def paper_shapes(name: str, config: LatencyConfig) -> dict[str, Any]:
    """Base stand-in, adapter and both together at the named preset's shapes."""
    device = torch.device(config.device)
    generator = torch.Generator().manual_seed(1)
    adapter = paper_adapter(name, device)
    adapter_config = adapter.config
    backbone = BackboneConfig()
    base = StandInBase(adapter_config.d_b, adapter_config.layout.num_tokens, backbone)
    base = base.to(device).eval()
    X = random_tokens(adapter, generator)
    memory = serving_memory(adapter, random_frames(adapter, config.overhead_frames, generator))
    state = torch.randn((1, backbone.state_dim), generator=generator).to(device)
    noise = torch.randn((1, backbone.horizon, backbone.action_dim), generator=generator)
    noise = noise.to(device)
    plain_prompt = [build_prompt(INSTRUCTION, None)]

    def base_alone() -> object:
        return base(X, plain_prompt, state, noise)

    def adapter_alone() -> object:
        return adapter.step(X, [memory])

    def base_with_adapter() -> object:
        out, _ = adapter.step(X, [memory])
        prompt = [build_prompt(INSTRUCTION, p) for p in out.p.tolist()]
        return base(out.X_tilde, prompt, state, noise)

    with torch.inference_mode():
        stats = measure_interleaved(
            {"base": base_alone, "adapter": adapter_alone, "base_with_adapter": base_with_adapter},
            config.model_repeats,
            DeviceClock(device),
        )
    return {
        "preset": name,
        "tokens": adapter_config.layout.num_tokens,
        "d_b": adapter_config.d_b,
        "memory_frames": config.overhead_frames,
        "base_description": base.describe(),
        "base_gflop": counted_flops(base_alone) / 1e9,
        "adapter_gflop": sum(serving_step_flops(adapter_config).values()) / 1e9,
        **{key: value.to_dict() for key, value in stats.items()},
        **_overhead(stats["base"], stats["base_with_adapter"]),
    }


def _observation(policy: VLAPolicy, generator: np.random.Generator) -> dict[str, Any]:
    cameras = policy.metadata.cameras
    return {
        "images": {
            c.name: generator.integers(0, 256, (c.height, c.width, 3), dtype=np.uint8)
            for c in cameras
        },
        "state": generator.standard_normal(policy.metadata.state_dim).astype(np.float32),
    }


def default_policy(config: LatencyConfig) -> dict[str, Any]:
    """The shipped default policy with and without its adapter, through `act_batch`."""
    policy = load_policy("default", device=config.device)
    assert policy.adapter is not None  # the default policy is a TaskAnchor policy
    reactive = VLAPolicy(
        policy.backbone,
        None,
        Variant.REACTIVE,
        dataclasses.replace(policy.metadata, variant=Variant.REACTIVE.value),
    ).eval()
    generator = torch.Generator().manual_seed(2)
    frames = random_frames(policy.adapter, config.overhead_frames, generator)
    observation = _observation(policy, np.random.default_rng(2))
    with_memory = PolicyInput(
        images=observation["images"],
        state=observation["state"],
        instruction=INSTRUCTION,
        memory=serving_memory(policy.adapter, frames),
        noise_seed=0,
    )
    without_memory = dataclasses.replace(with_memory, memory=None)
    images = np.stack([observation["images"][c.name] for c in policy.metadata.cameras])
    with torch.inference_mode():
        X = policy.backbone.encode_images(torch.from_numpy(images[None]).to(config.device))
    stages: list[dict[str, float]] = []

    def base_alone() -> object:
        return reactive.act_batch([without_memory])

    def adapter_alone() -> object:
        with torch.inference_mode():
            return policy.adapter.step(X, [with_memory.memory])

    def base_with_adapter() -> object:
        output = policy.act_batch([with_memory])[0]
        stages.append(output.timing_ms)
        return output

    stats = measure_interleaved(
        {"base": base_alone, "adapter": adapter_alone, "base_with_adapter": base_with_adapter},
        config.model_repeats,
        DeviceClock(torch.device(config.device)),
    )
    measured = stages[config.model_repeats.burn_in :]
    stage_p50 = {
        stage: float(np.median([timing[stage] for timing in measured])) for stage in measured[0]
    }
    return {
        "preset": "default",
        "description": policy.metadata.description,
        "trained": policy.metadata.trained,
        "tokens": policy.adapter.config.layout.num_tokens,
        "d_b": policy.adapter.config.d_b,
        "memory_frames": config.overhead_frames,
        "adapter_gflop": sum(serving_step_flops(policy.adapter.config).values()) / 1e9,
        **{key: value.to_dict() for key, value in stats.items()},
        "stage_p50_ms": stage_p50,
        **_overhead(stats["base"], stats["base_with_adapter"]),
    }


def run(config: LatencyConfig) -> dict[str, Any]:
    results = {name: paper_shapes(name, config) for name in config.presets}
    results["default"] = default_policy(config)
    return results
