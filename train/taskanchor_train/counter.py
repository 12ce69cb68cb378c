"""The milestone counter's fit (docs/method.md section 2): a stage after stage 2.

The trained checkpoint stays frozen: nothing the action head reads moves. Every dataset's
frames at the checkpoint's call stride are encoded once, each call's logged frame (every view's
Phi(X)) is stacked with the calls before it, as serving does (`MilestoneCounter.episode_windows`),
and the window is labelled 1 where the true milestone rose at that call. An MLP learns it with
binary cross-entropy; every fifth episode is held out and the weights of the best held-out loss
are kept. The data should hold the policy's own episodes (`taskanchor-sim record --driver
policy`): what the counter must not count, failed grasps, happens there and not in demos.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from taskanchor.adapter import CounterConfig, MilestoneCounter, TaskAnchorAdapter
from taskanchor.policy import VLAPolicy, load_checkpoint, save_checkpoint
from taskanchor.policy.checkpoint import read_config
from taskanchor_train.config import TrainConfig
from taskanchor_train.data import DemoData, concatenate, load_demos
from taskanchor_train.features import encode_all

HOLDOUT_EVERY = 5  # episode e is held out when e % 5 == 0
CHECK_EVERY = 50  # updates between two held-out losses


@dataclass(frozen=True)
class Windows:
    """Z: (N, calls * L * d_b) windows   fired: (N,) the milestone rose at the window's call
    held_out: (N,) bool, the window's episode is held out"""

    Z: torch.Tensor
    fired: torch.Tensor
    held_out: torch.Tensor


@dataclass(frozen=True)
class CounterResult:
    policy: VLAPolicy
    out: Path
    summary: dict[str, Any]


def fit_counter(
    checkpoint: Path,
    data_dirs: Sequence[Path],
    out: Path,
    config: TrainConfig,
    progress: bool = True,
    record: dict[str, Any] | None = None,
) -> CounterResult:
    """Fit a counter onto the TaskAnchor `checkpoint` with the datasets' true milestones and
    write the counted policy to `out`."""
    if config.counter_steps < 1:
        raise ValueError("this recipe fits no counter (counter_steps is 0)")
    policy = load_checkpoint(Path(checkpoint))
    if policy.adapter is None:
        raise ValueError(f"{checkpoint}: a {policy.variant.value} policy has no adapter to count")
    wall: dict[str, float] = {}
    t = time.perf_counter()
    stride = policy.metadata.replanning_horizon
    spec = policy.backbone.spec
    data = concatenate(
        [load_demos(d, spec.cameras, spec.horizon, stride, progress) for d in data_dirs]
    )
    wall["load_data"] = time.perf_counter() - t
    milestones = milestones_of(data)
    (task,) = data.instructions
    if task not in policy.metadata.instructions:
        raise ValueError(f"{checkpoint} was not trained on the data's task {task!r}")
    t = time.perf_counter()
    counted = _with_counter(policy.adapter, config, milestones)
    windows = _windows(policy, counted, data, progress)
    wall["encode_features"] = time.perf_counter() - t
    t = time.perf_counter()
    best = _fit(counted.counter, windows, config, progress)
    wall["fit"] = time.perf_counter() - t
    policy.adapter = counted.eval()
    summary = {
        "from": str(checkpoint),
        "data": [str(d) for d in data_dirs],
        "episodes": data.num_episodes,
        "windows": len(windows.fired),
        "milestones_reached": int(windows.fired.sum()),
        **best,
        "wall_s": wall,
    }
    training = {**(record or {}), "counter": summary, "command": " ".join(sys.argv)}
    base = read_config(Path(checkpoint)).get("training", {})
    # the count is of this task's milestones: the counted policy takes its instruction alone
    policy.metadata = dataclasses.replace(
        policy.metadata,
        description=policy.metadata.description + ", milestones counted",
        instructions=(task,),
    )
    save_checkpoint(policy, out, training={**base, "counter_fit": training})
    return CounterResult(policy, Path(out), summary)


def milestones_of(data: DemoData) -> int:
    """M of the one task the data holds, from its labels p* = m / M."""
    if len(data.instructions) != 1:
        raise ValueError(
            f"a counter counts one task's milestones; the data holds {len(data.instructions)} "
            "tasks (serve one counted checkpoint per task)"
        )
    reached = data.milestone > 0
    values = np.unique(np.round(data.milestone[reached] / data.coordinate[reached]))
    if len(values) != 1:
        raise ValueError(f"the data's labels disagree on M: {values}")
    return int(values[0])


def _with_counter(adapter: TaskAnchorAdapter, config: TrainConfig, milestones: int):
    counter = CounterConfig(milestones, calls=config.counter_calls, hidden=config.counter_hidden)
    counted = TaskAnchorAdapter(dataclasses.replace(adapter.config, counter=counter))
    counted.load_state_dict(adapter.state_dict(), strict=False)  # all but the counter's weights
    torch.manual_seed(config.seed)
    for layer in counted.counter.net:  # PyTorch's own initialisation, not the adapter's 0.02
        if isinstance(layer, torch.nn.Linear):
            layer.reset_parameters()
    return counted


@torch.inference_mode()
def _windows(
    policy: VLAPolicy, adapter: TaskAnchorAdapter, data: DemoData, progress: bool
) -> Windows:
    X = encode_all(policy.backbone, data.images, progress=progress)
    logged = torch.cat([adapter.log_frames(x.float()) for x in X.split(1024)])  # (N, L, d_b)
    Z, fired, held_out = [], [], []
    for e in range(data.num_episodes):
        start, end = data.offsets[e], data.offsets[e + 1]
        if end - start < 2:
            continue
        Z.append(adapter.counter.episode_windows(logged[start:end]).flatten(1))
        fired.append(torch.from_numpy(np.diff(data.milestone[start:end]) > 0))
        held_out.append(torch.full((end - start - 1,), e % HOLDOUT_EVERY == 0))
    return Windows(torch.cat(Z), torch.cat(fired).float(), torch.cat(held_out))


def _fit(
    counter: MilestoneCounter, windows: Windows, config: TrainConfig, progress: bool
) -> dict[str, Any]:
    """AdamW on the held-in windows; the counter keeps the weights of the best held-out loss."""
    train, held = ~windows.held_out, windows.held_out
    if not held.any() or not windows.fired[train].any():
        raise ValueError("too little data to fit a counter: no held-out episode or no milestone")
    counter.mean.copy_(windows.Z[train].mean(0))
    counter.std.copy_(windows.Z[train].std(0) + 1e-3)  # a constant feature must not divide by 0
    Z_train, y_train = windows.Z[train], windows.fired[train]
    optimiser = torch.optim.AdamW(
        counter.net.parameters(), lr=config.counter_lr, weight_decay=config.counter_weight_decay
    )
    generator = torch.Generator().manual_seed(config.seed)
    best: dict[str, Any] = {"held_out_loss": float("inf")}
    weights = None
    for step in tqdm(range(config.counter_steps), desc="counter", disable=not progress):
        counter.train()
        batch = torch.randint(0, len(y_train), (config.counter_batch,), generator=generator)
        with config.autocast(Z_train.device):
            logits = counter.logits(Z_train[batch])
        loss = F.binary_cross_entropy_with_logits(logits.float(), y_train[batch])
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        if (step + 1) % CHECK_EVERY == 0:
            check = _held_out(counter, windows.Z[held], windows.fired[held])
            if check["held_out_loss"] < best["held_out_loss"]:
                best = {"step": step + 1, **check}
                weights = {k: v.clone() for k, v in counter.state_dict().items()}
    if weights is not None:
        counter.load_state_dict(weights)
    return best


@torch.no_grad()
def _held_out(counter: MilestoneCounter, Z: torch.Tensor, fired: torch.Tensor) -> dict[str, Any]:
    counter.eval()
    logits = counter.logits(Z)
    hit = logits > 0
    return {
        "held_out_loss": F.binary_cross_entropy_with_logits(logits, fired).item(),
        "held_out_true_fires": int((hit & (fired > 0)).sum()),
        "held_out_false_fires": int((hit & (fired == 0)).sum()),
        "held_out_missed": int((~hit & (fired > 0)).sum()),
    }
