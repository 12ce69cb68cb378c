"""`taskanchor-bench train-profile`: where the time of a policy's training recipe goes.

It runs a few updates of every phase of a checkpoint's recipe (the training config its
checkpoint records; for the default policy, `make default-policy`) under torch's profiler, and
splits the time of the updates alone (the loop's "STAGE update" ranges: loading, the feature
cache and validation are left out) by the kind of operation:

    matrix products   mm, addmm, bmm: the linear layers, forward and backward
    convolutions      the visual encoder and the stage-1 image decoder
    attention         the fused attention kernels
    random numbers    dropout masks, the flow-matching noise
    other             element-wise work, norms, copies, the optimizer, Python between the ops

The first three are the arithmetic itself. Their share of the recipe's update time (its phases
weighted by their update counts) is a floor on the recipe's training time on this machine as a
share of it, at the speed its kernels run them: its time if everything else took none. The
machine's rate on one large matrix product is reported beside it, for comparing machines.
(Only time is profiled: recording shapes, which FLOP counts need, keeps every profiled input
alive and ran out of memory on the full dataset.)
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from torch.autograd.profiler_util import FunctionEvent
from torch.optim.optimizer import register_optimizer_step_post_hook
from torch.profiler import ProfilerActivity, profile

from taskanchor.backbone import BackboneConfig
from taskanchor.policy import Variant
from taskanchor.policy.checkpoint import CheckpointError, read_config, resolve_checkpoint
from taskanchor_bench.latency.machine import CpuAccount, git_state, machine, now_utc
from taskanchor_train.config import TrainConfig
from taskanchor_train.loop import UPDATE
from taskanchor_train.pipeline import STAGE1_BLANKED, STAGE1_POSED, stage2_name, train

KINDS = ("matrix products", "convolutions", "attention", "random numbers", "other")
ARITHMETIC = KINDS[:3]
_MATRIX_PRODUCTS = {"aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm", "aten::addbmm"}
_RANDOM = {"aten::bernoulli_", "aten::normal_", "aten::uniform_", "aten::random_"}


def kind_of(op: str) -> str:
    """The kind of a profiled operation, by its name."""
    if op in _MATRIX_PRODUCTS:
        return "matrix products"
    if op.startswith("aten::") and "convolution" in op:
        return "convolutions"
    if "scaled_dot_product" in op:
        return "attention"
    if op in _RANDOM:
        return "random numbers"
    return "other"


@dataclass(frozen=True)
class Phase:
    """A run of updates of one cost: its name, its stage's name in the loop, its updates, and
    the training that runs it ("stage 1" or "stage 2")."""

    name: str
    stage: str
    updates: int
    training: str
    adapter_only: bool = False  # stage 2's warm-up, the first updates of its stage


def recipe_phases(config: TrainConfig, variant: Variant) -> list[Phase]:
    """The phases of the recipe `config` trains `variant` with, and their update counts."""
    blanked, posed = config.stage1_phases
    stage2 = stage2_name(variant)
    warmup = config.adapter_warmup_steps if variant.uses_adapter else 0
    phases = [
        Phase(STAGE1_BLANKED, STAGE1_BLANKED, blanked, "stage 1"),
        Phase(STAGE1_POSED, STAGE1_POSED, posed, "stage 1"),
        Phase(f"{stage2} (adapter only)", stage2, warmup, "stage 2", adapter_only=True),
        Phase(stage2, stage2, config.stage2_steps - warmup, "stage 2"),
    ]
    return [p for p in phases if p.updates > 0]


@dataclass(frozen=True)
class PhaseProfile:
    phase: str
    recipe_updates: int
    profiled_updates: int
    ms_per_update: float
    ms_by_kind: dict[str, float]  # per update

    @property
    def arithmetic_ms(self) -> float:
        return sum(self.ms_by_kind[k] for k in ARITHMETIC)

    def to_dict(self) -> dict:
        shares = {k: v / self.ms_per_update for k, v in self.ms_by_kind.items()}
        return asdict(self) | {
            "share_by_kind": shares,
            "recipe_min": self.recipe_updates * self.ms_per_update / 60_000,
            "floor_min": self.recipe_updates * self.arithmetic_ms / 60_000,
        }


def update_events(events: list[FunctionEvent], stage: str) -> list[FunctionEvent]:
    """The profiler ranges of one stage's updates, in the order they ran."""
    ranges = [e for e in events if e.name == f"{stage} {UPDATE}"]
    return sorted(ranges, key=lambda e: e.time_range.start)


def split_update(update: FunctionEvent) -> dict[str, float]:
    """One update's time by kind (us): every operation inside it by its own (self) time."""
    by_kind = dict.fromkeys(KINDS, 0.0)
    by_kind["other"] += update.self_cpu_time_total  # Python between the ops
    stack = list(update.cpu_children)
    while stack:
        event = stack.pop()
        stack.extend(event.cpu_children)
        by_kind[kind_of(event.name)] += event.self_cpu_time_total
    return by_kind


def summarize_phase(phase: Phase, updates: list[FunctionEvent]) -> PhaseProfile:
    if not updates:
        raise ValueError(f"no profiled updates of {phase.name}")
    totals = dict.fromkeys(KINDS, 0.0)
    for update in updates:
        by_kind = split_update(update)
        totals = {k: totals[k] + by_kind[k] for k in KINDS}
    n = len(updates)
    ms_by_kind = {k: v / n / 1000 for k, v in totals.items()}
    return PhaseProfile(
        phase=phase.name,
        recipe_updates=phase.updates,
        profiled_updates=n,
        ms_per_update=sum(ms_by_kind.values()),
        ms_by_kind=ms_by_kind,
    )


def large_product_gflops(size: int = 2048, repeats: int = 5) -> float:
    """The machine's best rate on one large square matrix product, at torch's threads."""
    a, b = torch.randn(size, size), torch.randn(size, size)
    a @ b  # the first call pays for the library's set-up
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - start)
    return 2 * size**3 / best / 1e9


def _profiled(training: Callable[[Path], object], out: Path) -> list[FunctionEvent]:
    """Profile `training` from its first optimizer step on. Loading and the feature cache come
    before it and stay out: profiling them slowed every later update by half (0.9 s against
    0.6 s per stage-1 update here), a profiler's cost, not the training's."""
    prof = profile(activities=[ProfilerActivity.CPU])
    started = False

    def start(*_: object) -> None:
        nonlocal started
        if not started:
            started = True
            prof.start()

    handle = register_optimizer_step_post_hook(start)
    try:
        training(out)
    finally:
        handle.remove()
        if started:
            prof.stop()
    if not started:
        raise ValueError("the training ran no update")
    return list(prof.events())


def _window(
    events: list[FunctionEvent], stage: str, ran: int, first: int, last: int
) -> list[FunctionEvent]:
    """The ranges of updates first .. last - 1 of a stage that ran `ran` updates. The update
    whose optimizer step started the profiler is cut short or missing, hence skip >= 1."""
    ranges = update_events(events, stage)
    offset = ran - len(ranges)  # 0 or 1: updates before the first recorded range
    return ranges[max(0, first - offset) : last - offset]


def profile_recipe(
    data: list[Path], checkpoint: Path, updates: int, skip: int, batch_size: int | None
) -> list[PhaseProfile]:
    """Each recipe phase: `skip` updates to warm up, then `updates` profiled ones. Stage 1 trains
    a new model with the checkpoint's architecture; stage 2 starts from the checkpoint's."""
    record = read_config(checkpoint)
    if "config" not in record.get("training", {}):
        raise ValueError(f"{checkpoint} records no training config: not trained by taskanchor")
    recipe = TrainConfig.from_dict(record["training"]["config"])
    if batch_size is not None:
        recipe = dataclasses.replace(recipe, batch_size=batch_size)
    variant = Variant(record["variant"])
    phases = recipe_phases(recipe, variant)
    runs = skip + updates
    blanked = any(p.stage == STAGE1_BLANKED for p in phases)
    stage1 = dataclasses.replace(
        recipe,
        stage1_steps=runs * (1 + blanked),
        pose_steps=runs,
        stage2_steps=0,
        adapter_warmup_steps=0,
    )
    warmup = runs if any(p.adapter_only for p in phases) else 0
    stage2 = dataclasses.replace(recipe, stage2_steps=warmup + runs, adapter_warmup_steps=warmup)
    backbone = BackboneConfig.from_dict(record["backbone"])
    trainings = {
        "stage 1": lambda out: train(data, variant, out, stage1, backbone=backbone),
        "stage 2": lambda out: train(data, variant, out, stage2, checkpoint),
    }
    profiles: dict[str, PhaseProfile] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, training in trainings.items():
            mine = [p for p in phases if p.training == name]
            if not mine:
                continue
            events = _profiled(training, Path(tmp, name.replace(" ", "")))
            for phase in mine:
                ran, first = runs, skip
                if phase.training == "stage 2":
                    ran = warmup + runs
                    first = skip if phase.adapter_only else warmup + skip
                last = first + updates
                events_of_phase = _window(events, phase.stage, ran, first, last)
                profiles[phase.name] = summarize_phase(phase, events_of_phase)
    return [profiles[p.name] for p in phases]


def render(report: dict) -> str:
    s = report["summary"]
    lines = [
        "# Where the training time goes",
        "",
        f"Command: `{s['command']}`  ",
        f"Machine: {s['machine']['cpu_model']}, {s['machine']['torch_threads']} torch threads, "
        f"torch {s['machine']['torch']}, {s['date']}; others' share of the machine during the "
        f"run {100 * (s['cpu_account']['others_share_of_machine'] or 0):.0f} %; "
        f"one {s['large_product_size']}-square matrix product: "
        f"**{s['large_product_gflops']:.0f} GFLOP/s**.  ",
        f"Recipe: the training config recorded in `{s['checkpoint']}`, batch {s['batch_size']}; "
        f"{s['profiled_updates']} profiled updates per phase after {s['skip']} unprofiled.",
        "",
        "| phase | recipe updates | ms per update | "
        + " | ".join(KINDS)
        + " | recipe time | floor |",
        "|---|---:|---:|" + "---:|" * len(KINDS) + "---:|---:|",
    ]
    for p in report["phases"]:
        shares = " | ".join(f"{100 * p['share_by_kind'][k]:.0f} %" for k in KINDS)
        lines.append(
            f"| {p['phase']} | {p['recipe_updates']:,} | {p['ms_per_update']:.0f} | {shares} | "
            f"{p['recipe_min']:.1f} min | "
            f"{p['floor_min']:.1f} min |"
        )
    lines += [
        "",
        f"Matrix products, convolutions and attention take **{100 * s['arithmetic_share']:.0f} %** "
        "of the recipe's update time (the phases weighted by their updates): at the speed these "
        "kernels run here, the recipe cannot take less than that share of its time on this "
        "machine, whatever else is made faster. The minutes are the profiled rate times the "
        f"recipe's updates ({s['recipe_min']:.1f} min, of which {s['floor_min']:.1f} arithmetic); "
        "they hold for this run only: the profiler adds to 'other', and this machine's speed "
        "varies from hour to hour.",
        "",
    ]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    if args.updates < 1 or args.skip < 1:
        raise SystemExit("--updates and --skip must be >= 1")
    if args.threads:
        torch.set_num_threads(args.threads)
    try:
        checkpoint = resolve_checkpoint(args.checkpoint)
    except CheckpointError as error:
        raise SystemExit(str(error)) from None
    data = args.data or [Path("data/demos")]
    account, started = CpuAccount.start(), now_utc()
    large_product = large_product_gflops(2048)  # before the profiled runs, on a quiet process
    profiles = profile_recipe(data, checkpoint, args.updates, args.skip, args.batch_size)
    record = read_config(checkpoint)["training"]["config"]
    phases = [p.to_dict() for p in profiles]
    summary = {
        "command": getattr(args, "command_line", "taskanchor-bench train-profile"),
        "checkpoint": str(args.checkpoint),
        "data": [str(d) for d in data],
        "date": started,
        "git": git_state(),
        "machine": machine("cpu", torch.get_num_threads()),
        "cpu_account": account.read(),  # others' CPU time during the run: how quiet it was
        "batch_size": args.batch_size or record["batch_size"],
        "profiled_updates": args.updates,
        "skip": args.skip,
        "large_product_size": 2048,
        "large_product_gflops": large_product,
        "recipe_min": sum(p["recipe_min"] for p in phases),
        "floor_min": sum(p["floor_min"] for p in phases),
    }
    summary["arithmetic_share"] = summary["floor_min"] / summary["recipe_min"]
    report = {"summary": summary, "phases": phases}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{args.name}.json").write_text(json.dumps(report, indent=2) + "\n")
    (args.out / f"{args.name}.md").write_text(render(report))
    print(render(report))
    return 0


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "train-profile", help="where a checkpoint's training recipe spends its time, per update"
    )
    parser.add_argument(
        "--data", type=Path, action="append", help="demonstrations (repeatable; data/demos)"
    )
    parser.add_argument(
        "--checkpoint",
        default="default",
        help="whose recorded recipe: a folder or a shipped one's name",
    )
    parser.add_argument("--updates", type=int, default=20, help="profiled updates per phase")
    parser.add_argument("--skip", type=int, default=5, help="unprofiled updates before them (>= 1)")
    parser.add_argument("--batch-size", type=int, default=None, help="default: the recipe's")
    parser.add_argument("--threads", type=int, default=None, help="torch threads")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    parser.add_argument("--name", default="train-profile", help="file names (no suffix)")
    parser.set_defaults(func=run)
