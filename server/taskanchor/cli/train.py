"""`taskanchor train`: demonstrations (LeRobot v3 with milestones) -> a policy checkpoint."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from taskanchor.policy import Variant

# TrainConfig fields the command line can override: (field, type, what it is)
OVERRIDES = (
    ("stage1_steps", int, "the number of stage-1 updates"),
    ("stage2_steps", int, "the number of stage-2 updates (0: stage 1 alone, in OUT/stage1)"),
    ("seed", int, "the training seed"),
    ("lr", float, "the peak learning rate"),
    ("flow_samples", int, "the (noise, tau) draws per chunk in the flow loss"),
    ("recovery_rounds", int, "the rounds of recorded recovery data in stage 1"),
    ("focus_fraction", float, "the share of each batch drawn by --focus-on (default: none)"),
    ("focus_on", str, "what that share follows: ambiguity (of proprioception) or milestones"),
    ("contrast_weight", float, "the weight of the stage-2 coordinate contrast (default: off)"),
    ("contrast_margin", float, "its margin, in flow-matching error"),
    ("twin_weight", float, "the weight of the stage-2 twin frames' loss (default: off)"),
    ("state_dropout", float, "the share of stage-1 samples with no proprioception, until..."),
    ("pose_steps", int, "...the last stage-1 updates, which always see the pose"),
    ("keypose_weight", float, "the weight of the stage-1 next-keypose loss"),
)


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "train",
        help="train a policy variant on demonstrations",
        description="Stage 1 (reactive VLA) then stage 2 (the variant) on frozen visual features.",
    )
    parser.add_argument(
        "--data",
        type=Path,
        action="append",
        required=True,
        help="a LeRobot v3 dataset folder; repeatable, the datasets are trained on as one",
    )
    parser.add_argument("--variant", choices=[v.value for v in Variant], required=True)
    parser.add_argument("--out", type=Path, required=True, help="checkpoint folder to write")
    parser.add_argument(
        "--pretrained",
        type=Path,
        help="a stage-1 checkpoint (e.g. OUT/stage1 of an earlier run) to start stage 2 from",
    )
    parser.add_argument(
        "--recovery",
        type=Path,
        action="append",
        default=[],
        help="a recovery dataset (`taskanchor record-recovery`) for stage 1; repeatable",
    )
    parser.add_argument(
        "--init",
        type=Path,
        help="a stage-1 checkpoint to continue stage 1 from (a recovery round)",
    )
    parser.add_argument("--quick", action="store_true", help="a smoke run of a few dozen steps")
    parser.add_argument(
        "--visual-skip",
        action="store_true",
        help="a new model whose action head also reads each view's global token directly",
    )
    for field, kind, help_text in OVERRIDES:
        flag = "--" + field.replace("_", "-")
        parser.add_argument(flag, type=kind, dest=field, help=f"override {help_text}")
    parser.add_argument("--threads", type=int, help="torch threads (default: torch's choice)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import torch

    from taskanchor.backbone import BackboneConfig
    from taskanchor.training import QUICK, TrainConfig, train

    if args.threads:
        torch.set_num_threads(args.threads)
    config = QUICK if args.quick else TrainConfig()
    overrides = {f: getattr(args, f) for f, _, _ in OVERRIDES if getattr(args, f) is not None}
    if "stage2_steps" in overrides:
        overrides["adapter_warmup_steps"] = min(
            config.adapter_warmup_steps, overrides["stage2_steps"]
        )
    try:
        config = dataclasses.replace(config, **overrides)
    except ValueError as error:
        raise SystemExit(f"taskanchor train: {error}") from None
    if (
        max(config.contrast_weight, config.twin_weight) > 0
        and not Variant(args.variant).uses_coordinate
    ):
        raise SystemExit(f"taskanchor train: {args.variant} has no coordinate to contrast or swap")
    if args.pretrained and config.stage2_steps == 0:
        raise SystemExit(
            "taskanchor train: --pretrained skips stage 1 and --stage2-steps is 0: nothing to train"
        )
    if args.pretrained and (args.init or args.recovery):
        raise SystemExit(
            "taskanchor train: --pretrained skips stage 1; --init and --recovery apply to stage 1"
        )
    if args.visual_skip and (args.pretrained or args.init):
        raise SystemExit(
            "taskanchor train: --visual-skip configures a new model; --pretrained and --init "
            "bring their own"
        )
    result = train(
        args.data,
        Variant(args.variant),
        args.out,
        config=config,
        pretrained=args.pretrained,
        progress=not args.no_progress,
        recovery=args.recovery,
        init=args.init,
        backbone=BackboneConfig(visual_skip=True) if args.visual_skip else None,
    )
    summary = {"out": str(result.out), "wall_s": result.wall_s, "final": result.log[-1]}
    print(json.dumps(summary, indent=2))
    return 0
