"""`taskanchor-sim list`: the tasks, their horizons, milestones and instructions."""

from __future__ import annotations

import argparse
import json

from taskanchor_sim.tasks import TASKS


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("list", help="list the tasks")
    parser.add_argument("--json", action="store_true", help="one JSON object per line")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    for spec in TASKS.values():
        if args.json:
            record = {
                "task": spec.name,
                "env_id": spec.env_id,
                "horizon": spec.horizon,
                "num_milestones": spec.num_milestones,
                "stage_names": list(spec.stage_names),
                "instruction": spec.instruction,
                "num_hidden": spec.num_hidden,
                "hidden": spec.hidden_doc,
            }
            print(json.dumps(record))
        else:
            print(f"{spec.env_id:34s} horizon {spec.horizon:4d}  M = {spec.num_milestones}")
            print(f"    {spec.instruction}")
    return 0
