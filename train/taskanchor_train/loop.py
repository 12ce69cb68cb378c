"""The optimisation loop shared by every stage: AdamW (0.9, 0.95), gradient-norm clip 1.0,
linear warm-up then cosine decay, a progress bar, and periodic loss logs (stdout and JSONL)."""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Iterable
from pathlib import Path

import torch
from tqdm import tqdm

from taskanchor_train.config import TrainConfig

StepFn = Callable[[int], dict[str, torch.Tensor]]  # step -> losses; "loss" is minimised
UPDATE = "update"  # each update runs in a profiler range named "STAGE update"


def lr_factor(step: int, warmup: int, total: int, floor: float = 0.1) -> float:
    if step < warmup:
        return (step + 1) / warmup
    progress = (step - warmup) / max(1, total - warmup)
    return floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * min(1.0, progress)))


def optimise(
    parameters: Iterable[torch.nn.Parameter],
    step_fn: StepFn,
    steps: int,
    config: TrainConfig,
    stage: str,
    log_path: Path | None = None,
    validate: Callable[[], dict[str, float]] | None = None,
    progress: bool = True,
) -> list[dict[str, float]]:
    """Run `steps` updates; returns the logged rows (mean losses per `log_every` window)."""
    params = [p for p in parameters]
    optimizer = torch.optim.AdamW(
        params, lr=config.lr, betas=config.betas, weight_decay=config.weight_decay
    )
    schedule = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda s: lr_factor(s, config.lr_warmup_steps, steps)
    )
    rows: list[dict[str, float]] = []
    window: dict[str, list[float]] = {}
    start = time.perf_counter()
    bar = tqdm(range(steps), desc=stage, disable=not progress, dynamic_ncols=True)
    for step in bar:
        with torch.profiler.record_function(f"{stage} {UPDATE}"):
            optimizer.zero_grad(set_to_none=True)
            losses = step_fn(step)
            losses["loss"].backward()
            trained = [p for p in params if p.grad is not None]
            torch.nn.utils.clip_grad_norm_(trained, config.grad_clip)
            optimizer.step()
            schedule.step()
        for name, value in losses.items():
            window.setdefault(name, []).append(float(value.detach()))
        if (step + 1) % config.log_every == 0 or step + 1 == steps:
            row = {"stage": stage, "step": step + 1, "lr": schedule.get_last_lr()[0]}
            row.update({k: sum(v) / len(v) for k, v in window.items()})
            if validate is not None:
                row.update({f"val_{k}": v for k, v in validate().items()})
            row["elapsed_s"] = time.perf_counter() - start
            rows.append(row)
            window = {}
            bar.set_postfix({k: f"{v:.4f}" for k, v in row.items() if "loss" in k})
            _log(row, log_path)
    return rows


def _log(row: dict[str, float], path: Path | None) -> None:
    if path is not None:
        with path.open("a") as f:
            f.write(json.dumps(row) + "\n")
    losses = " ".join(f"{k}={v:.4f}" for k, v in row.items() if "loss" in k or "mae" in k)
    tqdm.write(f"[{row['stage']}] step {row['step']}: {losses} ({row['elapsed_s']:.0f} s)")
