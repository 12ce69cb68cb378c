"""`taskanchor adapter-info`: the adapter's parameter count by component, as in the paper."""

from __future__ import annotations

import argparse
import json

from taskanchor.adapter import PRESETS, TaskAnchorAdapter, parameter_table, preset

_ROW_NAMES = {
    "input_projection": "Input projection",
    "output_projection": "Output projection",
    "coordinate_branch": "Coordinate branch",
}


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("adapter-info", help="print the adapter's parameter table")
    parser.add_argument(
        "--preset", choices=sorted(PRESETS), default="xvla", help="backbone interface"
    )
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    config = preset(args.preset)
    table = parameter_table(TaskAnchorAdapter(config))
    if args.json:
        print(json.dumps({"preset": args.preset, "d_b": config.d_b, **table}, indent=2))
        return 0
    print(f"TaskAnchor adapter, preset {args.preset} (d_b = {config.d_b})")
    for key, count in table["components"].items():
        label = f"{config.depth} x CA-TTT block" if key == "blocks" else _ROW_NAMES[key]
        print(f"  {label:<20} {count:>12,}  ({count / 1e6:.3f}M)")
    print(f"  {'Total':<20} {table['total']:>12,}  ({table['total'] / 1e6:.3f}M)")
    for part, count in table["coordinate_branch_detail"].items():
        print(f"    coordinate branch: {part:<18} {count:>7,}")
    return 0
