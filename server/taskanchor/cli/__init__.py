"""`taskanchor`: the policy server's command line. Each subcommand lives in its own module with
an `add_parser(subparsers)` that registers it and sets `func`."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from taskanchor import __version__
from taskanchor.cli import adapter_info, policy_set, serve

COMMANDS = (adapter_info, policy_set, serve)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="taskanchor", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"taskanchor {__version__}")
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for command in COMMANDS:
        command.add_parser(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
