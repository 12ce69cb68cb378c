"""`taskanchor-sim`: the command line. Each command module contributes `add_parser(subparsers)`;
to add a command, add its module to `COMMANDS`."""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from taskanchor_sim.commands import evaluate, expert, list_tasks, record, render

COMMANDS = (list_tasks, expert, record, render, evaluate)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="taskanchor-sim", description="MuJoCo memory tasks and their scripted experts."
    )
    subparsers = parser.add_subparsers(dest="command", required=True)
    for command in COMMANDS:
        command.add_parser(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
