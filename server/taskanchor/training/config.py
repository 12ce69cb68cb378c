"""Training hyper-parameters (SPEC.md section 5, at the scale of a 2-core laptop)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any


def _require(condition: bool, message: str) -> None:
    if not condition:
        raise ValueError(message)


@dataclass(frozen=True)
class TrainConfig:
    stage1_steps: int = 5500  # reactive pre-training: encoder + fusion + action head
    state_dropout: float = 0.5  # stage 1: share of samples whose proprioception is blanked...
    pose_steps: int = 1500  # ...except in its last updates (a fresh schedule), pose always given
    recovery_rounds: int = 0  # stage-1 rounds of recovery data from the policy's own states
    recovery_episodes: int = 100  # handover episodes per task and round
    recovery_steps: int = 1500  # stage-1 updates after each round, on demos + recovery data
    recovery_seed_start: int = 20_000  # apart from the demonstrations' and evaluation's seeds
    max_handover_calls: int = 10  # the policy runs 1..N executed chunks before the handover
    stage2_steps: int = 1000  # post-training on frozen visual features (every variant); 0: none
    focus_fraction: float = 0.0  # share of each batch drawn by `focus_on` (focus.py)
    focus_neighbours: int = 16  # nearest frames in state that the ambiguity compares with
    focus_on: str = "ambiguity"  # what the focused share follows: "ambiguity" or "milestones"
    contrast_weight: float = 0.0  # stage 2: weight of the coordinate contrast (contrast.py)
    contrast_margin: float = 0.01  # by how much p* must explain the chunk better than p'
    twin_weight: float = 0.0  # stage 2: weight of the twin frames' counterfactual loss (twins.py)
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
    keypose_weight: float = 0.0  # stage-1 auxiliary regression of the next keypose (keypose.py)
    frame_stride: int = 2  # keep every n-th demonstration frame as a training sample
    replan_stride: int = 10  # control steps between replanning calls = between memory frames
    val_fraction: float = 0.05  # episodes held out for the periodic validation loss
    log_every: int = 50
    seed: int = 0

    def __post_init__(self) -> None:
        _require(self.stage1_steps >= 0 and self.stage2_steps >= 0, "step counts must be >= 0")
        _require(
            self.recovery_rounds >= 0 and self.recovery_episodes >= 1 and self.recovery_steps >= 1,
            "recovery rounds must be >= 0, their episodes and updates >= 1",
        )
        _require(self.max_handover_calls >= 1, "max_handover_calls must be >= 1")
        _require(0.0 <= self.focus_fraction <= 1.0, "focus_fraction must be in [0, 1]")
        _require(self.focus_neighbours >= 1, "focus_neighbours must be >= 1")
        _require(self.focus_on in ("ambiguity", "milestones"), "focus_on: ambiguity or milestones")
        _require(0.0 <= self.state_dropout < 1.0, "state_dropout must be in [0, 1)")
        _require(self.pose_steps >= 0, "pose_steps must be >= 0")
        _require(0 <= self.adapter_warmup_steps <= self.stage2_steps, "warm-up must fit in stage 2")
        _require(self.batch_size >= 1 and self.queries_per_episode >= 1, "batch sizes must be >= 1")
        _require(
            self.batch_size % self.queries_per_episode == 0,
            "batch_size must be a multiple of queries",
        )
        _require(self.flow_samples >= 1, "flow_samples must be >= 1")
        _require(self.contrast_margin >= 0, "contrast_margin must be >= 0")
        _require(
            self.contrast_weight == 0 or self.flow_samples == 1,
            "the coordinate contrast pairs one (noise, tau) draw per chunk: flow_samples must be 1",
        )
        _require(self.lr > 0 and self.grad_clip > 0, "lr and grad_clip must be > 0")
        _require(
            self.replan_stride % self.frame_stride == 0,
            "replan_stride must be a multiple of frame_stride",
        )
        _require(0.0 <= self.val_fraction < 0.5, "val_fraction must be in [0, 0.5)")
        _require(
            min(
                self.lambda_coord,
                self.recon_weight,
                self.keypose_weight,
                self.contrast_weight,
                self.twin_weight,
            )
            >= 0,
            "loss weights must be >= 0",
        )

    @property
    def stage1_phases(self) -> tuple[int, int]:
        """Stage-1 updates with the pose blanked in a `state_dropout` share of the samples, then
        with the pose always given: blanking makes the policy read its images, the second phase
        restores the precision that the pose gives (suite-notes.md, session 11)."""
        posed = self.stage1_steps if self.state_dropout == 0 else self.pose_steps
        posed = min(posed, self.stage1_steps)
        return self.stage1_steps - posed, posed

    @property
    def memory_stride(self) -> int:
        """Stored frames between two memory frames."""
        return self.replan_stride // self.frame_stride

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        """The inverse of `to_dict`, e.g. of the config a checkpoint's training record keeps."""
        return cls(**{**data, "betas": tuple(data["betas"])})


QUICK = TrainConfig(
    stage1_steps=40,
    pose_steps=20,
    stage2_steps=80,
    adapter_warmup_steps=10,
    batch_size=16,
    queries_per_episode=4,
    lr=1e-3,
    lr_warmup_steps=5,
    recovery_episodes=1,
    recovery_steps=20,
    max_handover_calls=2,
    log_every=10,
    val_fraction=0.0,
)
