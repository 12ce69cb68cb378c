"""`taskanchor policy-set`: one checkpoint per task behind one server (taskanchor.policy.routed).

    taskanchor policy-set --out runs/suite LiftThreeTimes=runs/lift PutBackBlock=runs/put-back
    taskanchor serve --checkpoint runs/suite

It loads every member once, so a set that cannot route (an instruction two members list, members
that differ in cameras, state or horizons) is refused here, not when the server starts.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "policy-set",
        help="write a policy set: checkpoints served as one, a session routed by its instruction",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--out", type=Path, required=True, help="the set's folder")
    parser.add_argument(
        "members", nargs="+", metavar="NAME=CHECKPOINT", help="a member's name and folder"
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from taskanchor.policy import CheckpointError, load_policy, write_policy_set

    members: dict[str, Path] = {}
    for item in args.members:
        name, sep, folder = item.partition("=")
        if not (sep and name and folder):
            raise SystemExit(f"taskanchor policy-set: {item!r} is not NAME=CHECKPOINT")
        if name in members:
            raise SystemExit(f"taskanchor policy-set: two members named {name!r}")
        members[name] = Path(folder).resolve()
    path = write_policy_set(args.out, members)
    try:
        policy = load_policy(args.out)
    except CheckpointError as error:
        path.unlink()
        raise SystemExit(f"taskanchor policy-set: {error}") from None
    for entry in policy.metadata.policies:
        print(f"{entry.name}: {', '.join(entry.instructions)}", file=sys.stderr)
    print(f"wrote {path}", file=sys.stderr)
    return 0
