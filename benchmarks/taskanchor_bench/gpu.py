"""`taskanchor-bench gpu`: the measurements a CUDA machine is for, in one run of a few minutes.

1. The paper-size adapter alone at pi05 and xvla shapes: one serving-path step at fp32 and
   bf16, batch 1 / 8 / 32, with 10 and 1000 past frames in the memory (CUDA events, the device
   synchronised before each call).
2. The default policy end to end (`act_batch`) at fp32 and bf16, batch 1 / 8 / 32.
3. The capacity run (`taskanchor-bench capacity`) against a server on the GPU.

    bash benchmarks/gpu.sh                              # on the CUDA machine
    taskanchor-bench gpu --dry-run --out /tmp/gpu       # the same tables on this CPU, tiny shapes

`--dry-run` runs every section on the CPU at tiny shapes, so the script is proven where no GPU is
at hand; its numbers say nothing about any accelerator.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from taskanchor.adapter import AdapterConfig, TaskAnchorAdapter, VisualLayout, preset
from taskanchor.policy import PolicyInput, load_policy
from taskanchor.policy.precision import autocast, bf16_supported, with_precision
from taskanchor_bench import capacity
from taskanchor_bench.latency.machine import git_state, machine, now_utc
from taskanchor_bench.latency.memories import random_frames, serving_memory
from taskanchor_bench.latency.timing import DeviceClock, Repeats, measure

FULL = {"frames": (10, 1000), "batches": (1, 8, 32), "repeats": Repeats(3, 20, 20.0)}
DRY = {"frames": (2, 5), "batches": (1, 2), "repeats": Repeats(1, 3, 5.0)}


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("gpu", help="adapter, policy and capacity on a CUDA device")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    parser.add_argument("--device", default="cuda", help="a CUDA device (default cuda)")
    parser.add_argument("--dry-run", action="store_true", help="CPU, tiny shapes: proves the run")
    parser.set_defaults(func=run)


def _adapter(name: str, dry_run: bool, device: torch.device) -> TaskAnchorAdapter:
    config = preset(name)
    if dry_run:  # the preset's views at a toy width
        layout = VisualLayout(config.layout.num_views, 4, config.layout.global_token)
        config = dataclasses.replace(config, d_b=32, layout=layout, width=32, depth=1, heads=2)
    torch.manual_seed(0)
    return TaskAnchorAdapter(config).to(device).eval()


def _precisions(device: torch.device) -> list[str]:
    return ["fp32", "bf16"] if bf16_supported(device) else ["fp32"]


def _time_step(
    model: TaskAnchorAdapter,
    X: torch.Tensor,
    memory: Any,
    precision: str,
    repeats: Repeats,
    clock: DeviceClock,
) -> Any:
    """One serving-path step of a batch of sessions that share `memory`."""

    def step() -> None:
        with autocast(precision, clock.device):
            model.step(X, [memory] * X.shape[0])

    with torch.inference_mode():
        return measure(step, repeats, clock)


def adapter_rows(device: torch.device, sizes: dict[str, Any], dry_run: bool) -> list[dict]:
    clock, rows = DeviceClock(device), []
    for name in ("pi05", "xvla"):
        model = _adapter(name, dry_run, device)
        config: AdapterConfig = model.config
        for frames in sizes["frames"]:
            past = random_frames(model, frames, torch.Generator().manual_seed(frames))
            memory = serving_memory(model, past)
            for batch in sizes["batches"]:
                X = torch.randn((batch, config.layout.num_tokens, config.d_b), device=device)
                for precision in _precisions(device):
                    stats = _time_step(model, X, memory, precision, sizes["repeats"], clock)
                    rows.append(
                        {"preset": name, "frames": frames, "batch": batch,
                         "precision": precision, "p50_ms": stats.p50_ms, "p99_ms": stats.p99_ms}
                    )  # fmt: skip
    return rows


def policy_rows(device: torch.device, sizes: dict[str, Any]) -> list[dict]:
    clock, rows = DeviceClock(device), []
    for precision in _precisions(device):
        policy = with_precision(load_policy("default", device=str(device)), precision)
        meta = policy.metadata
        for batch in sizes["batches"]:
            inputs = [
                PolicyInput(
                    images={
                        c.name: np.zeros((c.height, c.width, 3), np.uint8) for c in meta.cameras
                    },
                    state=np.zeros(meta.state_dim, np.float32),
                    instruction=meta.instructions[0],
                    memory=policy.new_memory(),
                    noise_seed=i,
                )
                for i in range(batch)
            ]
            call = functools.partial(policy.act_batch, inputs)
            stats = measure(call, sizes["repeats"], clock)
            per_call = stats.p50_ms / batch
            rows.append(
                {"precision": precision, "batch": batch, "p50_ms": stats.p50_ms,
                 "p99_ms": stats.p99_ms, "p50_ms_per_session": per_call}
            )  # fmt: skip
    return rows


def capacity_report(args: argparse.Namespace, device: str, out: Path) -> dict[str, Any]:
    dry = args.dry_run
    options = argparse.Namespace(
        out=out,
        transports="http" if dry else "http,grpc",
        rate_hz=10.0,
        budget_ms=None,
        levels="1" if dry else "1,4,16,64,128,256",
        duration_s=1.0 if dry else 6.0,
        burn_in_s=0.5 if dry else 2.0,
        workers=1 if dry else 8,
        threads=1,
        max_batch_size=32,
        device=device,
        name="gpu-capacity",
        command_line=f"{args.command_line} (capacity section)",
    )
    capacity.run(options)
    return json.loads((out / "gpu-capacity.json").read_text())


def run(args: argparse.Namespace) -> int:
    device = torch.device("cpu" if args.dry_run else args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise SystemExit("taskanchor-bench gpu: no CUDA device here; --dry-run runs it on the CPU")
    sizes = DRY if args.dry_run else FULL
    report = {
        "command": args.command_line,
        "date": now_utc(),
        "dry_run": args.dry_run,
        "machine": machine(str(device), torch.get_num_threads()),
        "git": git_state(),
        "adapter": adapter_rows(device, sizes, args.dry_run),
        "policy": policy_rows(device, sizes),
        "capacity": capacity_report(args, str(device), args.out),
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "gpu.json").write_text(json.dumps(report, indent=2) + "\n")
    (args.out / "gpu.md").write_text(markdown(report))
    print(markdown(report))
    return 0


def markdown(r: dict[str, Any]) -> str:
    m = r["machine"]
    lines = [
        "# On a GPU: the adapter, the default policy and capacity",
        "",
        f"Command: `{r['command']}`",
        "",
        f"Machine: {m.get('gpu', m['cpu_model'])}, torch {m['torch']}; {r['date']}; commit"
        f" {r['git']['commit']}.",
        "",
    ]
    if r["dry_run"]:
        lines += [
            "**Dry run**: the CPU at tiny shapes, to prove the script. These numbers say nothing"
            " about any accelerator.",
            "",
        ]
    lines += [
        "## The adapter alone (serving path, one step)",
        "",
        "| preset | past frames | batch | precision | p50 ms | p99 ms |",
        "|---|---:|---:|---|---:|---:|",
        *[
            f"| {x['preset']} | {x['frames']} | {x['batch']} | {x['precision']} |"
            f" {x['p50_ms']:.3f} | {x['p99_ms']:.3f} |"
            for x in r["adapter"]
        ],
        "",
        "## The default policy end to end (`act_batch`)",
        "",
        "| precision | batch | p50 ms | p99 ms | p50 ms per session |",
        "|---|---:|---:|---:|---:|",
        *[
            f"| {x['precision']} | {x['batch']} | {x['p50_ms']:.2f} | {x['p99_ms']:.2f} |"
            f" {x['p50_ms_per_session']:.2f} |"
            for x in r["policy"]
        ],
        "",
        "## Capacity",
        "",
        "| transport | robots served |",
        "|---|---:|",
        *[f"| {t} | {x['robots_served']} |" for t, x in r["capacity"]["transports"].items()],
        "",
        "Every level: `gpu-capacity.md`.",
        "",
    ]
    return "\n".join(lines)
