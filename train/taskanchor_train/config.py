"""Training hyper-parameters (docs/method.md section 5, at the scale of a 2-core laptop).

The defaults are the shipped default policy's values; `recipes.py` names the runs built on them."""

from __future__ import annotations

import contextlib
import dataclasses
from dataclasses import dataclass
from typing import Any

import torch


def _require(condition: bool, message: str) -> None:
    if not condition:
        raise ValueError(message)


PRECISIONS = ("fp32", "bf16")  # bf16: weights, optimiser and losses stay in float32


@dataclass(frozen=True)
class TrainConfig:
    stage1_steps: int = 5500  # reactive pre-training: encoder + fusion + action head
    state_dropout: float = 0.5  # stage 1: share of samples whose proprioception is blanked...
    pose_steps: int = 1500  # ...except in its last updates (a fresh schedule), pose always given
    stage2_steps: int = 3000  # post-training on frozen visual features (every variant); 0: none
    twin_weight: float = 0.3  # stage 2: weight of the twin frames' counterfactual loss (twins.py)
    adapter_warmup_steps: int = 200  # first stage-2 updates train only the adapter
    batch_size: int = 64  # samples per update (stage 2: episodes x queries)
    queries_per_episode: int = 8  # stage 2: replanning steps supervised per sampled episode
    lr: float = 1e-3
    weight_decay: float = 0.01
    betas: tuple[float, float] = (0.9, 0.95)
    grad_clip: float = 1.0
    lr_warmup_steps: int = 100
    flow_samples: int = 1  # (noise, tau) draws per chunk in the flow-matching loss
    lambda_coord: float = 1.0  # L = L_act + lambda_coord * L_coord
    recon_weight: float = 1.0  # stage-1 auxiliary image reconstruction (keeps features generic)
    object_weight: float = 0.0  # both stages: regress the objects' positions (objects.py); 0: off
    frame_stride: int = 2  # keep every n-th demonstration frame as a training sample
    replan_stride: int = 10  # control steps between replanning calls = between memory frames
    val_fraction: float = 0.05  # episodes held out for the periodic validation loss
    counter_steps: int = 0  # the milestone counter's fit after stage 2 (counter.py); 0: none
    counter_calls: int = 3  # consecutive calls a counter window holds
    counter_hidden: int = 256
    counter_batch: int = 512
    counter_lr: float = 1e-3
    counter_weight_decay: float = 0.1
    precision: str = "fp32"  # "bf16": every update's matrix products under bfloat16 autocast
    ema_decay: float = 0.0  # each stage ends on an exponential average of its weights; 0: off
    log_every: int = 50
    seed: int = 0

    def __post_init__(self) -> None:
        _require(self.stage1_steps >= 0 and self.stage2_steps >= 0, "step counts must be >= 0")
        _require(0.0 <= self.state_dropout < 1.0, "state_dropout must be in [0, 1)")
        _require(self.pose_steps >= 0, "pose_steps must be >= 0")
        _require(0 <= self.adapter_warmup_steps <= self.stage2_steps, "warm-up must fit in stage 2")
        _require(self.batch_size >= 1 and self.queries_per_episode >= 1, "batch sizes must be >= 1")
        _require(
            self.batch_size % self.queries_per_episode == 0,
            "batch_size must be a multiple of queries",
        )
        _require(self.flow_samples >= 1, "flow_samples must be >= 1")
        _require(self.lr > 0 and self.grad_clip > 0, "lr and grad_clip must be > 0")
        _require(
            self.replan_stride % self.frame_stride == 0,
            "replan_stride must be a multiple of frame_stride",
        )
        _require(0.0 <= self.val_fraction < 0.5, "val_fraction must be in [0, 0.5)")
        _require(self.precision in PRECISIONS, f"precision must be one of {', '.join(PRECISIONS)}")
        _require(0.0 <= self.ema_decay < 1.0, "ema_decay must be in [0, 1)")
        _require(self.counter_steps >= 0, "counter_steps must be >= 0")
        _require(self.counter_calls >= 2, "a counter window holds at least two calls")
        _require(min(self.counter_hidden, self.counter_batch) >= 1, "counter sizes must be >= 1")
        _require(
            min(self.lambda_coord, self.recon_weight, self.twin_weight, self.object_weight) >= 0,
            "loss weights must be >= 0",
        )

    @property
    def stage1_phases(self) -> tuple[int, int]:
        """Stage-1 updates with the pose blanked in a `state_dropout` share of the samples, then
        with the pose always given: blanking makes the policy read its images, the second phase
        restores the precision that the pose gives (docs/research.md)."""
        posed = self.stage1_steps if self.state_dropout == 0 else self.pose_steps
        posed = min(posed, self.stage1_steps)
        return self.stage1_steps - posed, posed

    def autocast(self, device: torch.device) -> contextlib.AbstractContextManager:
        """Where an update's forward pass runs: bfloat16 matrix products for "bf16" (1.4-1.9x
        faster updates on a CPU with AVX-512 BF16, docs/experiments.md), else as is."""
        if self.precision == "bf16":
            return torch.autocast(device.type, dtype=torch.bfloat16)
        return contextlib.nullcontext()

    @property
    def memory_stride(self) -> int:
        """Stored frames between two memory frames."""
        return self.replan_stride // self.frame_stride

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        """The inverse of `to_dict`, e.g. of the config a checkpoint's training record keeps.
        A record may name experiments this version no longer has, but only switched off."""
        used = sorted(k for k, off in RETIRED_SWITCHES.items() if data.get(k, off) != off)
        if used:
            raise ValueError(
                f"trained with retired experiments {used} (docs/experiments.md): "
                "this version cannot reproduce that run"
            )
        retired = RETIRED_PARAMETERS | RETIRED_SWITCHES.keys()
        kept = {k: v for k, v in data.items() if k not in retired}
        return cls(**{**kept, "betas": tuple(kept["betas"])})


# Experiments measured worse and removed (docs/experiments.md): each switch with its "off" value,
# then the switches' own parameters, which matter only when a switch is on. Older checkpoints
# record them; a record with every switch off is still a config of this version.
RETIRED_SWITCHES: dict[str, Any] = {
    "recovery_rounds": 0,
    "focus_fraction": 0.0,
    "contrast_weight": 0.0,
    "keypose_weight": 0.0,
}
RETIRED_PARAMETERS = frozenset(
    {
        "recovery_episodes",
        "recovery_steps",
        "recovery_seed_start",
        "max_handover_calls",
        "focus_neighbours",
        "focus_on",
        "contrast_margin",
    }
)


QUICK = TrainConfig(
    stage1_steps=40,
    pose_steps=20,
    stage2_steps=80,
    adapter_warmup_steps=10,
    batch_size=16,
    queries_per_episode=4,
    lr=1e-3,
    lr_warmup_steps=5,
    twin_weight=0.0,
    log_every=10,
    val_fraction=0.0,
)
