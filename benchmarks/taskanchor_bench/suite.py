"""`taskanchor-bench suite`: the suite table from `taskanchor-sim eval --checkpoint` results.

Reads RESULTS/<variant>/results.json (what `taskanchor-sim eval --out RESULTS/<variant>` writes)
for the variants reactive, taskanchor, coord-only, visual-only (and
the training logs beside them when present) and writes a markdown report with SR, TSR and CSR
per task and on average, the targets and whether they are met, the coordinate's error, and one
figure of predicted p_t against p*_t per task.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from taskanchor_bench.coordinate_plot import Trace, plot_traces

VARIANTS = ("reactive", "taskanchor", "coord-only", "visual-only")


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("suite", help="write the suite report from evaluation results")
    parser.add_argument(
        "--results", type=Path, required=True, help="folder with <variant>/results.json"
    )
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    parser.add_argument("--notes", type=Path, help="a markdown file appended to the report")
    parser.set_defaults(func=run)


def load(results: Path) -> dict[str, dict[str, Any]]:
    paths = {v: results / v / "results.json" for v in VARIANTS}
    found = {v: p for v, p in paths.items() if p.is_file()}
    if "taskanchor" not in found:
        raise SystemExit(f"no taskanchor/results.json in {results}")
    return {v: json.loads(p.read_text()) for v, p in found.items()}


def targets(runs: dict[str, dict[str, Any]]) -> list[tuple[str, str, bool]]:
    sr = {v: r["mean"]["success_rate"] for v, r in runs.items()}
    rows = [("taskanchor mean SR >= 0.85", f"{sr['taskanchor']:.3f}", sr["taskanchor"] >= 0.85)]
    if "reactive" in sr:
        ratio = sr["taskanchor"] / sr["reactive"] if sr["reactive"] > 0 else float("inf")
        rows.append(("taskanchor >= 5x reactive", f"{ratio:.1f}x", ratio >= 5))
    for ablation in ("coord-only", "visual-only"):
        if ablation in sr:
            ok = sr["taskanchor"] > sr[ablation]
            rows.append(
                (
                    f"taskanchor above {ablation}",
                    f"{sr['taskanchor']:.3f} vs {sr[ablation]:.3f}",
                    ok,
                )
            )
    return rows


def table(runs: dict[str, dict[str, Any]]) -> list[str]:
    variants = [v for v in VARIANTS if v in runs]
    head = "| task | " + " | ".join(f"{v} SR / TSR / CSR" for v in variants) + " |"
    lines = [head, "|---|" + "---|" * len(variants)]
    tasks = list(runs["taskanchor"]["tasks"])
    for task in [*tasks, "mean"]:
        cells = []
        for v in variants:
            row = runs[v]["mean"] if task == "mean" else runs[v]["tasks"][task]
            cells.append(f"{row['success_rate']:.2f} / {row['tsr']:.2f} / {row['csr']:.2f}")
        name = "**mean**" if task == "mean" else task
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return lines


def plot_coordinates(run: dict[str, Any], path: Path) -> None:
    """The first evaluation episode of each task."""
    traces = []
    for task, row in run["tasks"].items():
        episode = row["per_episode"][0]
        steps = list(range(len(episode["targets"])))
        traces.append(
            Trace(task, episode["seed"], steps, episode["targets"], episode["coordinates"])
        )
    plot_traces(traces, path)


def measured(variant: str, info: dict[str, Any]) -> list[str]:
    """One line per variant; a run merged from per-task evaluations lists every command."""
    first = info.get("seed_start", 0)
    seeds = f"seeds {first}..{first + info.get('episodes_per_task', 0) - 1} per task"
    when = f"finished {info.get('finished', '?')}"
    commands = info.get("commands")
    if not commands:
        command = info.get("command", "?")
        return [f"- `{variant}`: `{command}` — {seeds}, {info.get('wall_s', 0):.0f} s, {when}"]
    lanes = f" ({info['lanes']})" if info.get("lanes") else ""
    head = (
        f"- `{variant}`: {len(commands)} evaluations{lanes} — {seeds}, "
        f"{info.get('wall_s', 0):.0f} s summed over them, {when}:"
    )
    return [head, *(f"  - `{c}`" for c in commands)]


def report(runs: dict[str, dict[str, Any]], notes: str) -> str:
    ta = runs["taskanchor"]
    lines = ["# The suite: reactive baseline vs TaskAnchor and its ablations", ""]
    lines += ["SR = success (all stages in order, no guard broken), TSR = final goal reached, "]
    lines += ["CSR = completed stages / M; per task, then the mean over tasks.", ""]
    lines += table(runs)
    lines += ["", "## Targets", "", "| target | measured | met |", "|---|---|---|"]
    lines += [f"| {t} | {m} | {'yes' if ok else '**no**'} |" for t, m, ok in targets(runs)]
    lines += ["", "## The coordinate", ""]
    lines += ["Mean absolute error of the predicted p_t against p*_t at the replanning calls:", ""]
    lines += ["| task | " + " | ".join(v for v in runs if v != "reactive") + " |"]
    lines += ["|---|" + "---|" * (len(runs) - ("reactive" in runs))]
    for task in [*ta["tasks"], "mean"]:
        cells = []
        for v, run in runs.items():
            if v == "reactive":
                continue
            row = run["mean"] if task == "mean" else run["tasks"][task]
            cells.append(
                f"{row['coordinate_mae']:.3f}" if row.get("coordinate_mae") is not None else "-"
            )
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    lines += ["", "![p_t against p*_t, first evaluation episode of each task](coordinates.png)", ""]
    lines += ["## How these were measured", ""]
    for v, run in runs.items():
        lines += measured(v, run.get("run", {}))
    if notes:
        lines += ["", notes.strip()]
    return "\n".join(lines) + "\n"


def run(args: argparse.Namespace) -> int:
    runs = load(args.results)
    args.out.mkdir(parents=True, exist_ok=True)
    plot_coordinates(runs["taskanchor"], args.out / "coordinates.png")
    notes = args.notes.read_text() if args.notes else ""
    (args.out / "suite.md").write_text(report(runs, notes))
    print((args.out / "suite.md").read_text())
    return 0
