"""`results.json`: per task SR, TSR, CSR, coordinate error and latency, and every episode.

{"tasks": {TASK: {"episodes", "success_rate", "tsr", "csr", "coordinate_mae",
                  "mean_latency_ms", "failures", "per_episode": [...]}},
 "mean": {"episodes", "success_rate", "tsr", "csr", "coordinate_mae"},   # over tasks
 "reference": {"expert": {TASK: {...}, "mean": {...}}, ...}, "run": {...}}
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from taskanchor_sim.evaluation.episode import EpisodeOutcome
from taskanchor_sim.metrics import Aggregate, EpisodeResult

RATES = ("success_rate", "tsr", "csr")


def task_summary(task: str, outcomes: Sequence[EpisodeOutcome]) -> dict[str, Any]:
    aggregate = Aggregate.from_results(task, [o.result for o in outcomes])
    maes = [o.coordinate_mae for o in outcomes if o.coordinate_mae is not None]
    return {
        "episodes": aggregate.episodes,
        "success_rate": aggregate.success_rate,
        "tsr": aggregate.tsr,
        "csr": aggregate.csr,
        "coordinate_mae": float(np.mean(maes)) if maes else None,
        "mean_latency_ms": float(np.mean([o.mean_latency_ms for o in outcomes])),
        "mean_steps": aggregate.mean_steps,
        "failures": aggregate.failures,
        "per_episode": [o.to_dict() for o in sorted(outcomes, key=lambda o: o.result.seed)],
    }


def reference_summary(task: str, results: Sequence[EpisodeResult]) -> dict[str, Any]:
    """A reference row (no policy calls): the rates only."""
    aggregate = Aggregate.from_results(task, results)
    return {k: getattr(aggregate, k) for k in ("episodes", *RATES)} | {
        "failures": aggregate.failures
    }


def mean_over_tasks(tasks: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    mean: dict[str, Any] = {"episodes": sum(t["episodes"] for t in tasks.values())}
    for key in (*RATES, "coordinate_mae"):
        values = [t[key] for t in tasks.values() if t.get(key) is not None]
        mean[key] = float(np.mean(values)) if values else None
    return mean


def build_results(
    outcomes: Mapping[str, Sequence[EpisodeOutcome]],
    reference: Mapping[str, Mapping[str, Sequence[EpisodeResult]]] | None = None,
    run: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    tasks = {task: task_summary(task, items) for task, items in outcomes.items()}
    results: dict[str, Any] = {"tasks": tasks, "mean": mean_over_tasks(tasks)}
    if reference:
        results["reference"] = {}
        for name, per_task in reference.items():
            rows = {task: reference_summary(task, items) for task, items in per_task.items()}
            results["reference"][name] = {"tasks": rows, "mean": mean_over_tasks(rows)}
    if run:
        results["run"] = dict(run)
    return results


def write_results(results: Mapping[str, Any], path: Path) -> None:
    path.write_text(json.dumps(results, indent=2) + "\n")


def results_table(results: Mapping[str, Any]) -> str:
    """A plain-text table of the rates per task, with the reference rows beside them."""
    lines = [f"{'task':16s} {'episodes':>8s} {'SR':>6s} {'TSR':>6s} {'CSR':>6s} {'p MAE':>6s}"]
    for task, row in {**results["tasks"], "mean": results["mean"]}.items():
        mae = row.get("coordinate_mae")
        lines.append(
            f"{task:16s} {row['episodes']:8d} {row['success_rate']:6.2f} {row['tsr']:6.2f}"
            f" {row['csr']:6.2f} {'' if mae is None else f'{mae:6.3f}':>6s}"
        )
    for name, ref in results.get("reference", {}).items():
        m = ref["mean"]
        rates = " ".join(f"{m[k]:6.2f}" for k in RATES)
        lines.append(f"{'ref: ' + name:16s} {m['episodes']:8d} {rates}")
    return "\n".join(lines)
