"""`taskanchor-bench`: the benchmarks. Each command module registers itself with an
`add_parser(subparsers)` that sets `func`; `render-cost`, `dataset-load` and `jitter` hand their
arguments on to their modules' own `main(argv)`, which parse them."""

from __future__ import annotations

import argparse
import importlib
import shlex
import sys
from collections.abc import Sequence

from taskanchor_bench import (
    capacity,
    first_reach,
    gpu,
    intervention,
    memory_study,
    open_loop,
    precision,
    suite,
    train_profile,
)
from taskanchor_bench.latency import command as latency

COMMANDS = (
    latency,
    capacity,
    suite,
    intervention,
    memory_study,
    open_loop,
    first_reach,
    train_profile,
    precision,
    gpu,
)
# name -> (module with `main(argv)`, help); their modules parse their own arguments.
DELEGATED = {
    "render-cost": ("taskanchor_bench.render_cost", "rendering cost of the simulation suite"),
    "dataset-load": ("taskanchor_bench.dataset_load", "loading cost of a LeRobot-v3 dataset"),
    "jitter": ("taskanchor_bench.runtime_jitter", "pacing jitter of the robot-loop runtime"),
    "scale": ("taskanchor_bench.scale", "cost of the Redis session store, HAProxy, failover"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="taskanchor-bench", description="TaskAnchor benchmarks (results: benchmarks/results/)"
    )
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in COMMANDS:
        module.add_parser(subparsers)
    for name, (module_name, help_text) in DELEGATED.items():
        # add_help=False: --help goes on to the module's own parser.
        sub = subparsers.add_parser(name, help=help_text, add_help=False)
        sub.set_defaults(module=module_name)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    words = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args, rest = parser.parse_known_args(words)
    if args.command in DELEGATED:
        return int(importlib.import_module(args.module).main(rest) or 0)
    if rest:
        parser.error(f"unrecognized arguments: {' '.join(rest)}")
    args.command_line = shlex.join(["taskanchor-bench", *words])
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
