"""`taskanchor-bench precision`: fp32, bf16 and int8 inference, for speed and for the policy.

1. The paper-size adapter alone at pi05 and xvla shapes, `frames` past frames: one step's p50
   per precision, timed in turn (fp32, bf16, int8, fp32, ...), its speed-up over fp32, and the
   largest difference of X~ and p from fp32's on the same input and memory.
2. The default policy end to end: `act_batch` p50 at batch 1 and 8; on every replanning call of
   expert-driven episodes (evaluation seeds), the difference of its chunk (mm, x/y/z) and of its
   coordinate from fp32's on the same request.
3. The suite on fixed seeds, in-process: SR and CSR per precision on the same episodes, and how
   many episodes end as fp32's do. The verdict: the fastest precision on the default policy
   (batch 1) whose SR is within `SR_TOLERANCE` of fp32's, the server's default.

    taskanchor-bench precision --out benchmarks/results --threads 1
"""

from __future__ import annotations

import argparse
import copy
import functools
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch

from taskanchor.policy import PolicyInput, load_policy
from taskanchor.policy.precision import (
    PRECISIONS,
    autocast,
    bf16_supported,
    prepare,
    with_precision,
)
from taskanchor_bench.decision_points import expert_driven
from taskanchor_bench.latency.machine import git_state, machine, now_utc
from taskanchor_bench.latency.memories import random_frames, serving_memory
from taskanchor_bench.latency.paper_shapes import paper_adapter
from taskanchor_bench.latency.timing import WALL_CLOCK, Repeats, measure_interleaved
from taskanchor_sim.evaluation import build_results, collect, plan_jobs, run_jobs
from taskanchor_sim.evaluation.inprocess import execution_protocol, in_process_opener
from taskanchor_sim.tasks import TASKS

SR_TOLERANCE = 0.02  # the most SR a faster precision may lose and still be the default
CPU = torch.device("cpu")


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("precision", help="fp32 vs bf16 vs int8: speed and behaviour")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    parser.add_argument("--presets", default="pi05,xvla", help="paper shapes, comma-separated")
    parser.add_argument("--frames", type=int, default=10, help="past frames in the memory")
    parser.add_argument("--repeats", type=int, default=20, help="timed calls per precision")
    parser.add_argument("--seeds", type=int, default=10, help="suite episodes per task")
    parser.add_argument("--task", default="all", choices=["all", *TASKS])
    parser.add_argument("--name", default="precision", help="OUT/NAME.md and OUT/NAME.json")
    parser.set_defaults(func=run)


def available() -> tuple[str, ...]:
    """The precisions this CPU runs (bf16 needs bfloat16 units)."""
    return tuple(p for p in PRECISIONS if p != "bf16" or bf16_supported(CPU))


def _speedups(timings: dict[str, Any]) -> dict[str, float]:
    return {p: timings["fp32"].p50_ms / t.p50_ms for p, t in timings.items()}


def adapter_row(name: str, frames: int, repeats: Repeats) -> dict[str, Any]:
    fp32 = paper_adapter(name, CPU)
    models = {p: prepare(copy.deepcopy(fp32), p, CPU) for p in available()}
    X = torch.randn((1, fp32.config.layout.num_tokens, fp32.config.d_b))
    memory = serving_memory(fp32, random_frames(fp32, frames, torch.Generator().manual_seed(1)))

    def step(p: str) -> Any:
        with autocast(p, CPU):
            return models[p].step(X, [memory])[0]

    with torch.inference_mode():
        calls = {p: functools.partial(step, p) for p in models}
        timings = measure_interleaved(calls, repeats, WALL_CLOCK)
        outputs = {p: step(p) for p in models}
    ref = outputs["fp32"]
    return {
        "preset": name,
        "frames": frames,
        "p50_ms": {p: t.p50_ms for p, t in timings.items()},
        "speedup": _speedups(timings),
        "max_dX": {p: float((o.X_tilde - ref.X_tilde).abs().max()) for p, o in outputs.items()},
        "max_dp": {p: float((o.p - ref.p).abs().max()) for p, o in outputs.items()},
    }


def _policies(checkpoint: str) -> dict[str, Any]:
    return {p: with_precision(load_policy(checkpoint), p) for p in available()}


def policy_speed(policies: dict[str, Any], batch: int, repeats: Repeats) -> dict[str, Any]:
    meta = policies["fp32"].metadata
    cameras = meta.cameras
    inputs = [
        PolicyInput(
            images={c.name: np.full((c.height, c.width, 3), 90, np.uint8) for c in cameras},
            state=np.zeros(meta.state_dim, np.float32),
            instruction=meta.instructions[0],
            memory=policies["fp32"].new_memory(),
            noise_seed=i,
        )
        for i in range(batch)
    ]
    calls = {p: functools.partial(policy.act_batch, inputs) for p, policy in policies.items()}
    timings = measure_interleaved(calls, repeats, WALL_CLOCK)
    return {"p50_ms": {p: t.p50_ms for p, t in timings.items()}, "speedup": _speedups(timings)}


def deviations(policies: dict[str, Any], tasks: list[str]) -> dict[str, Any]:
    """Each precision's chunk and coordinate against fp32's on the requests of expert-driven
    episodes (one evaluation seed per task), each request with the memory fp32 built."""
    points = [p for episode in expert_driven(policies["fp32"], tasks, 1, 10_000) for p in episode]
    requests = [point.request for point in points]
    answers = {p: [policy.act_batch([r])[0] for r in requests] for p, policy in policies.items()}
    result = {"calls": len(requests)}
    for p, outs in answers.items():
        mm = [
            1000 * float(np.linalg.norm(o.actions[:, :3] - f.actions[:, :3], axis=1).max())
            for o, f in zip(outs, answers["fp32"], strict=True)
        ]
        dp = [abs(o.coordinate - f.coordinate) for o, f in zip(outs, answers["fp32"], strict=True)]
        result[p] = {
            "chunk_mm_median": float(np.median(mm)),
            "chunk_mm_max": float(np.max(mm)),
            "coordinate_max": float(np.max(dp)),
        }
    return result


def suite(policies: dict[str, Any], tasks: list[str], seeds: int) -> dict[str, Any]:
    rows, ends = {}, {}
    for p, policy in policies.items():
        jobs = plan_jobs(tasks, seeds, 10_000, 0)
        opener, protocol = in_process_opener(policy), execution_protocol(policy)
        outcomes, wall_s = collect(run_jobs(jobs, opener, protocol), len(jobs), progress=True)
        mean = build_results(outcomes)["mean"]
        rows[p] = {"sr": mean["success_rate"], "csr": mean["csr"], "wall_s": wall_s}
        ends[p] = [_end(o.result) for task in tasks for o in outcomes[task]]
    for p, row in rows.items():
        row["same_end_as_fp32"] = sum(a == b for a, b in zip(ends[p], ends["fp32"], strict=True))
    return {"episodes": len(tasks) * seeds, "rows": rows}


def _end(result: Any) -> tuple[bool, int, int]:
    """How an episode ended: success, stages completed, steps."""
    return result.success, result.stages_completed, result.steps


def verdict(speed: dict[str, Any], suite_rows: dict[str, Any]) -> str:
    """The fastest precision at batch 1 whose SR is within SR_TOLERANCE of fp32's."""
    fp32 = suite_rows["fp32"]["sr"]
    eligible = [p for p, row in suite_rows.items() if row["sr"] >= fp32 - SR_TOLERANCE]
    return max(eligible, key=lambda p: speed["batch_1"]["speedup"][p])


def run(args: argparse.Namespace) -> int:
    torch.set_num_threads(args.threads)
    tasks = list(TASKS) if args.task == "all" else [args.task]
    repeats = Repeats(burn_in=2, measured=args.repeats, budget_s=120.0)
    print("adapter at paper shapes ...", file=sys.stderr)
    adapters = [adapter_row(name, args.frames, repeats) for name in args.presets.split(",")]
    policies = _policies("default")
    print("default policy ...", file=sys.stderr)
    speed = {f"batch_{b}": policy_speed(policies, b, repeats) for b in (1, 8)}
    deviation = deviations(policies, tasks)
    episodes = suite(policies, tasks, args.seeds)
    report = {
        "command": args.command_line,
        "date": now_utc(),
        "machine": machine("cpu", args.threads),
        "git": git_state(),
        "precisions": list(policies),
        "adapter": adapters,
        "policy_speed": speed,
        "deviation": deviation,
        "suite": episodes,
        "default": verdict(speed, episodes["rows"]),
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{args.name}.json").write_text(json.dumps(report, indent=2) + "\n")
    (args.out / f"{args.name}.md").write_text(markdown(report))
    print(markdown(report))
    return 0


def markdown(r: dict[str, Any]) -> str:
    m, precisions = r["machine"], r["precisions"]
    lines = [
        "# Inference precision: fp32, bf16, int8",
        "",
        f"Command: `{r['command']}`",
        "",
        f"Machine: {m['cpu_model']}, {m['cores']} cores, torch {m['torch']} at {m['torch_threads']}"
        f" thread(s), load {m['load_average_1m_at_start']:.2f} at start; {r['date']}; commit"
        f" {r['git']['commit']}{' (with local changes)' if r['git']['dirty'] else ''}.",
        "",
        "bf16 runs under autocast (matrix products in bfloat16, this CPU's AMX/AVX-512 units);"
        " int8 is dynamic quantisation of every linear layer (weights int8, activations per call).",
        "",
        "## The adapter alone, paper shapes",
        "",
        _header(["preset", "past frames"], precisions, ["p50 ms", "speed-up", "max abs dX~"]),
    ]
    for row in r["adapter"]:
        cells = [f"{row['p50_ms'][p]:.1f}" for p in precisions]
        cells += [f"{row['speedup'][p]:.2f}x" for p in precisions]
        cells += [f"{row['max_dX'][p]:.2g}" for p in precisions]
        lines.append(f"| {row['preset']} | {row['frames']} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "## The default policy",
        "",
        _header(["batch"], precisions, ["p50 ms", "speed-up"]),
    ]
    for batch, row in r["policy_speed"].items():
        cells = [f"{row['p50_ms'][p]:.1f}" for p in precisions]
        cells += [f"{row['speedup'][p]:.2f}x" for p in precisions]
        lines.append(f"| {batch.split('_')[1]} | " + " | ".join(cells) + " |")
    d, s = r["deviation"], r["suite"]
    lines += [
        "",
        f"Against fp32 on the same {d['calls']} requests (expert-driven episodes, seed 10000 of"
        " each task): the largest x/y/z distance over each chunk, and the coordinate.",
        "",
        "| precision | chunk median mm | chunk max mm | coordinate max |",
        "|---|---:|---:|---:|",
        *[
            f"| {p} | {d[p]['chunk_mm_median']:.2f} | {d[p]['chunk_mm_max']:.2f} |"
            f" {d[p]['coordinate_max']:.4f} |"
            for p in precisions
        ],
        "",
        f"The suite in-process on the same {s['episodes']} episodes (seeds 10000.. of each task):",
        "",
        "| precision | SR | CSR | episodes ending as fp32's | wall s |",
        "|---|---:|---:|---:|---:|",
        *[
            f"| {p} | {row['sr']:.3f} | {row['csr']:.3f} | {row['same_end_as_fp32']} of"
            f" {s['episodes']} | {row['wall_s']:.0f} |"
            for p, row in s["rows"].items()
        ],
        "",
        f"Default: **{r['default']}**, the fastest at batch 1 whose SR is within"
        f" {SR_TOLERANCE} of fp32's.",
        "",
    ]
    return "\n".join(lines)


def _header(first: list[str], precisions: list[str], groups: list[str]) -> str:
    """A table's header and rule: the `first` columns, then one column per group x precision."""
    names = first + [f"{group} {p}" for group in groups for p in precisions]
    rule = ["---"] + ["---:"] * (len(names) - 1)
    return "| " + " | ".join(names) + " |\n|" + "|".join(rule) + "|"
