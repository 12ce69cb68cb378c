"""The optimisation loop shared by every stage: AdamW (0.9, 0.95), gradient-norm clip 1.0,
linear warm-up then cosine decay, optionally an exponential average of the weights that the stage
ends on, a progress bar, periodic loss logs (stdout and JSONL), and the run's resumable state
saved between updates (resume.py)."""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Iterable, Sequence

import torch
from torch import nn
from tqdm import tqdm

from taskanchor_train.config import TrainConfig
from taskanchor_train.resume import Carry, Run

StepFn = Callable[[int], dict[str, torch.Tensor]]  # step -> losses; "loss" is minimised
UPDATE = "update"  # each update runs in a profiler range named "STAGE update"


def lr_factor(step: int, warmup: int, total: int, floor: float = 0.1) -> float:
    if step < warmup:
        return (step + 1) / warmup
    progress = (step - warmup) / max(1, total - warmup)
    return floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * min(1.0, progress)))


class WeightAverage(nn.Module):
    """An exponential moving average of `params` (Polyak averaging). Its decay ramps up as
    (1 + t) / (10 + t) over the first updates, so that a short stage does not end near its
    random start. A module, so that the run's state saves and restores it with the weights."""

    def __init__(self, params: Sequence[nn.Parameter], decay: float) -> None:
        super().__init__()
        self.decay = decay
        self.register_buffer("updates", torch.zeros((), dtype=torch.long))
        for index, param in enumerate(params):
            self.register_buffer(f"w{index}", param.detach().clone())

    @property
    def averages(self) -> list[torch.Tensor]:
        return [buffer for name, buffer in self.named_buffers() if name != "updates"]

    @torch.no_grad()
    def update(self, params: Sequence[nn.Parameter]) -> None:
        t = int(self.updates)
        decay = min(self.decay, (1 + t) / (10 + t))
        torch._foreach_lerp_(self.averages, [p.detach() for p in params], 1 - decay)
        self.updates += 1

    @torch.no_grad()
    def copy_to(self, params: Sequence[nn.Parameter]) -> None:
        for param, average in zip(params, self.averages, strict=True):
            param.copy_(average)


def optimise(
    parameters: Iterable[torch.nn.Parameter],
    step_fn: StepFn,
    steps: int,
    config: TrainConfig,
    stage: str,
    run: Run,
    carry: Carry,
    validate: Callable[[], dict[str, float]] | None = None,
    progress: bool = True,
) -> None:
    """Run `steps` updates, from where the run's state left off if it resumes in `stage`;
    `carry`: what `step_fn` reads besides the parameters (resume.Carry). Logs to `run`."""
    params = [p for p in parameters]
    device = params[0].device
    optimizer = torch.optim.AdamW(
        params, lr=config.lr, betas=config.betas, weight_decay=config.weight_decay
    )
    schedule = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda s: lr_factor(s, config.lr_warmup_steps, steps)
    )
    average = WeightAverage(params, config.ema_decay) if config.ema_decay else None
    if average is not None:
        carry = dataclasses.replace(carry, modules={**carry.modules, "average": average})
    phase = run.phase(stage, steps, optimizer, schedule, carry)
    start = time.perf_counter() - phase.elapsed_s
    desc = f"{stage} (resumed at {phase.update})" if phase.update else stage
    bar = tqdm(
        range(phase.update, steps),
        desc=desc,
        initial=phase.update,
        total=steps,
        disable=not progress,
        dynamic_ncols=True,
    )
    for step in bar:
        with torch.profiler.record_function(f"{stage} {UPDATE}"):
            optimizer.zero_grad(set_to_none=True)
            with config.autocast(device):
                losses = step_fn(step)
            losses["loss"].backward()
            trained = [p for p in params if p.grad is not None]
            torch.nn.utils.clip_grad_norm_(trained, config.grad_clip)
            optimizer.step()
            schedule.step()
            if average is not None:
                average.update(params)
        for name, value in losses.items():
            phase.window.setdefault(name, []).append(float(value.detach()))
        if (step + 1) % config.log_every == 0 or step + 1 == steps:
            row = {"stage": stage, "step": step + 1, "lr": schedule.get_last_lr()[0]}
            row.update({k: sum(v) / len(v) for k, v in phase.window.items()})
            if validate is not None:
                row.update({f"val_{k}": v for k, v in validate().items()})
            row["elapsed_s"] = time.perf_counter() - start
            phase.window = {}
            bar.set_postfix({k: f"{v:.4f}" for k, v in row.items() if "loss" in k})
            run.log(row)
            _print(row)
        phase.updated(step + 1, time.perf_counter() - start)
    if average is not None:
        average.copy_to(params)


def _print(row: dict[str, float]) -> None:
    losses = " ".join(f"{k}={v:.4f}" for k, v in row.items() if "loss" in k or "mae" in k)
    tqdm.write(f"[{row['stage']}] step {row['step']}: {losses} ({row['elapsed_s']:.0f} s)")
