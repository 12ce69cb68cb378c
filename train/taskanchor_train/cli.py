"""`taskanchor-train`: demonstrations (LeRobot v3 with milestones) -> a policy checkpoint.

    taskanchor-train --recipe default --data data/demos --stage2-steps 0 --out runs/base
    taskanchor-train --recipe default --data data/demos --pretrained runs/base/stage1 --out runs/ta
    taskanchor-train --recipe default --dry-run        # the recipe's values, nothing trained
    taskanchor-train --recipe default --data data/demos --out runs/ta --resume runs/ta
    taskanchor-train --recipe one-task --counter-from runs/ta --data runs/rollouts --out runs/c

The fourth continues the interrupted run in runs/ta (resume.py): the same command plus --resume.
The last fits a milestone counter onto the trained runs/ta (counter.py; a minute or two, not
resumable: run it again).

Exit status: 0 done, or the run to resume had finished (it says so); 2 bad arguments, data it
cannot train on (widths that differ, say) or a run that cannot be resumed (one line on stderr
says which and why); 130 or 143: SIGINT or SIGTERM stopped the run after an update, its state
saved (the message says how to resume).
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path

from taskanchor.policy import Variant
from taskanchor.policy.checkpoint import CheckpointError
from taskanchor_train.recipes import RECIPES, Recipe, recipe
from taskanchor_train.resume import SAVE_EVERY, Interrupted, ResumeError, RunFinished

PROG = "taskanchor-train"

# TrainConfig fields the command line can override: (field, type, what it is)
OVERRIDES = (
    ("stage1_steps", int, "the number of stage-1 updates"),
    ("stage2_steps", int, "the number of stage-2 updates (0: stage 1 alone, in OUT/stage1)"),
    ("seed", int, "the training seed"),
    ("lr", float, "the peak learning rate"),
    ("flow_samples", int, "the (noise, tau) draws per chunk in the flow loss"),
    ("twin_weight", float, "the weight of the stage-2 twin frames' loss"),
    ("object_weight", float, "the weight of the objects' regression, a training-only target"),
    ("state_dropout", float, "the share of stage-1 samples with no proprioception, until..."),
    ("pose_steps", int, "...the last stage-1 updates, which always see the pose"),
    ("replan_stride", int, "control steps between two calls: the policy's executed actions"),
    ("counter_steps", int, "the milestone counter's updates (with --counter-from)"),
    ("ema_decay", float, "the decay of the weights' average each stage ends on (0: none)"),
    ("precision", str, "the updates' arithmetic: fp32, or bf16 (matrix products in bfloat16)"),
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Stage 1 (reactive VLA) then stage 2 (the variant) on frozen visual features, "
        "by a named recipe. Recipes: "
        + "; ".join(f"{r.name}: {r.description}" for r in RECIPES.values()),
    )
    parser.add_argument("--recipe", choices=list(RECIPES), default="default")
    parser.add_argument(
        "--data",
        type=Path,
        action="append",
        default=[],
        help="a LeRobot v3 dataset folder; repeatable, the datasets are trained on as one",
    )
    parser.add_argument("--out", type=Path, help="checkpoint folder to write")
    parser.add_argument(
        "--pretrained",
        type=Path,
        help="a stage-1 checkpoint (OUT/stage1 of an earlier run) to start stage 2 from",
    )
    parser.add_argument(
        "--counter-from",
        type=Path,
        metavar="RUN",
        help="fit a milestone counter onto the trained TaskAnchor checkpoint RUN with --data's "
        "true milestones, and write the counted policy to --out (docs/method.md section 2)",
    )
    parser.add_argument(
        "--variant", choices=[v.value for v in Variant], help="override the recipe's variant"
    )
    parser.add_argument(
        "--policy",
        metavar="MODULE:FACTORY",
        help="your own VLA (docs/bring-your-own-vla.md): train its adapter alone, stage 2 with the "
        "backbone frozen; the recipe gives the stage-2 values",
    )
    for field, kind, help_text in OVERRIDES:
        flag = "--" + field.replace("_", "-")
        parser.add_argument(flag, type=kind, dest=field, help=f"override {help_text}")
    parser.add_argument(
        "--dry-run", action="store_true", help="print the recipe's values as JSON and exit"
    )
    parser.add_argument(
        "--resume",
        type=Path,
        metavar="RUN",
        help="continue the interrupted run in the folder RUN (its --out), given the command "
        "that started it",
    )
    parser.add_argument(
        "--save-every",
        type=int,
        default=SAVE_EVERY,
        metavar="N",
        help="updates between two saves of the resumable training state, which is also saved "
        "at each stage's end and on SIGINT or SIGTERM (default: %(default)s)",
    )
    parser.add_argument("--threads", type=int, help="torch threads (default: torch's choice)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    overrides = {f: getattr(args, f) for f, _, _ in OVERRIDES if getattr(args, f) is not None}
    try:
        chosen = recipe(args.recipe).replace(
            Variant(args.variant) if args.variant else None, **overrides
        )
    except ValueError as error:
        parser.error(str(error))
    if args.dry_run:
        print(json.dumps({**chosen.to_dict(), "overrides": overrides}, indent=2))
        return 0
    # The checkpoint records the full values itself (its config, variant and backbone).
    record = {"recipe": chosen.name, "recipe_version": chosen.version, "overrides": overrides}
    if args.resume and args.out and args.out.resolve() != args.resume.resolve():
        parser.error(
            f"--resume {args.resume} continues that run: --out must be the same or left out"
        )
    args.out = args.out or args.resume
    if args.save_every < 1:
        parser.error("--save-every must be >= 1")
    if not args.data or args.out is None:
        parser.error("--data and --out are required unless --dry-run")
    if args.counter_from:
        if args.pretrained or args.resume or args.policy:
            parser.error("--counter-from fits a counter alone: no --pretrained, --resume, --policy")
        try:
            return _fit_counter(args, chosen, record)
        except (CheckpointError, ValueError) as error:
            parser.error(str(error))
    if args.pretrained and chosen.config.stage2_steps == 0:
        parser.error("--pretrained skips stage 1 and --stage2-steps is 0: nothing to train")
    if args.policy and (args.pretrained or chosen.variant is not Variant.TASKANCHOR):
        parser.error("--policy trains a TaskAnchor adapter on your backbone: no --pretrained")
    try:
        return _train(args, chosen, record)
    except (ResumeError, CheckpointError, ValueError) as error:  # the data or values refused
        parser.error(str(error))
    except RunFinished as finished:
        print(f"{PROG}: {finished}", file=sys.stderr)
        return 0
    except Interrupted as stop:
        again = argv if args.resume else [*argv, "--resume", str(args.out)]
        print(f"{PROG}: {stop}. Resume with: {shlex.join([PROG, *again])}", file=sys.stderr)
        return 128 + stop.signum


def _fit_counter(args: argparse.Namespace, chosen: Recipe, record: dict) -> int:
    import torch

    from taskanchor_train.counter import fit_counter

    if args.threads:
        torch.set_num_threads(args.threads)
    result = fit_counter(
        args.counter_from,
        args.data,
        args.out,
        chosen.config,
        progress=not args.no_progress,
        record=record,
    )
    print(json.dumps({"out": str(result.out), **result.summary}, indent=2))
    return 0


def _train(args: argparse.Namespace, chosen: Recipe, record: dict) -> int:
    import torch

    from taskanchor_train.pipeline import train, train_adapter

    if args.threads:
        torch.set_num_threads(args.threads)
    if args.policy:
        result = train_adapter(
            args.data,
            args.policy,
            args.out,
            config=chosen.config,
            progress=not args.no_progress,
            record=record,
            resume=args.resume is not None,
            save_every=args.save_every,
        )
        print(json.dumps({"out": str(result.out), "final": result.log[-1]}, indent=2))
        return 0
    result = train(
        args.data,
        chosen.variant,
        args.out,
        config=chosen.config,
        pretrained=args.pretrained,
        progress=not args.no_progress,
        backbone=None if args.pretrained else chosen.backbone,
        record=record,
        resume=args.resume is not None,
        save_every=args.save_every,
    )
    summary = {"out": str(result.out), "wall_s": result.wall_s, "final": result.log[-1]}
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
