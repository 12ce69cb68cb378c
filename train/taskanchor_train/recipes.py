"""Named training recipes: the variant, the new model's architecture and the hyper-parameters.

`default` trained the shipped default policy; `reactive`, `coord-only` and `visual-only` are
the suite's baseline and ablations, each a stage 2 from the default's stage 1 with the same
budget; `one-task` is the one-task gate's pilot (`make gate`); `quick` is a smoke run of the
whole pipeline. `make default-policy` and `make suite`
call them by name, and a checkpoint's training record keeps the recipe's name and values.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from taskanchor.backbone import BackboneConfig
from taskanchor.policy import Variant
from taskanchor_train.config import QUICK, TrainConfig


@dataclass(frozen=True)
class Recipe:
    name: str
    description: str
    variant: Variant
    config: TrainConfig
    visual_skip: bool  # the action head also reads each view's global token (BackboneConfig)
    version: int = 1  # bumped when this recipe's values change

    def __post_init__(self) -> None:
        if self.config.twin_weight > 0 and not self.variant.uses_coordinate:
            raise ValueError(f"recipe {self.name}: the twins' loss needs a coordinate")

    @property
    def backbone(self) -> BackboneConfig:
        """The architecture of a model this recipe builds from scratch (stage 1)."""
        return BackboneConfig(visual_skip=self.visual_skip)

    def replace(self, variant: Variant | None = None, **config: Any) -> Recipe:
        """The recipe with some values overridden (the command line's flags)."""
        if "stage2_steps" in config:  # the warm-up is part of stage 2 and must fit in it
            config.setdefault(
                "adapter_warmup_steps",
                min(self.config.adapter_warmup_steps, config["stage2_steps"]),
            )
        return dataclasses.replace(
            self,
            variant=variant or self.variant,
            config=dataclasses.replace(self.config, **config),
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "version": self.version,
            "variant": self.variant.value,
            "visual_skip": self.visual_skip,
            "config": self.config.to_dict(),
        }


_SUITE = "a stage 2 from the default recipe's stage 1 (--pretrained), at the default's budget"

RECIPES: dict[str, Recipe] = {
    recipe.name: recipe
    for recipe in (
        Recipe(
            "default",
            "the shipped default policy: stage 1 with the visual skip, then TaskAnchor's stage 2"
            " with the twins' loss",
            Variant.TASKANCHOR,
            TrainConfig(),
            visual_skip=True,
        ),
        Recipe(
            "reactive",
            f"the reactive baseline: {_SUITE}",
            Variant.REACTIVE,
            TrainConfig(twin_weight=0.0),
            visual_skip=True,
        ),
        Recipe(
            "coord-only",
            f"the coordinate-only ablation: {_SUITE}",
            Variant.COORD_ONLY,
            TrainConfig(),
            visual_skip=True,
        ),
        Recipe(
            "visual-only",
            f"the visual-residual-only ablation: {_SUITE}",
            Variant.VISUAL_ONLY,
            TrainConfig(twin_weight=0.0),
            visual_skip=True,
        ),
        Recipe(
            "one-task",
            "the one-task gate's pilot (make gate, docs/experiments.md): the default's "
            "architecture and stages in 30 minutes on a 2-core CPU, a call every 4 control "
            "steps, bfloat16 updates, each stage ending on its weights' average, then a "
            "milestone counter (--counter-from)",
            Variant.TASKANCHOR,
            TrainConfig(
                stage1_steps=1800,
                pose_steps=500,
                stage2_steps=700,
                replan_stride=4,
                counter_steps=2000,
                precision="bf16",
                ema_decay=0.99,
                seed=1,  # of seeds 0 and 1, the better on the selection seeds (experiments.md)
            ),
            visual_skip=True,
            version=2,  # 1: float32, no average, seed 0
        ),
        Recipe(
            "quick",
            "a smoke run of both stages in a few dozen updates (tests, CI), the default's "
            "architecture",
            Variant.TASKANCHOR,
            QUICK,
            visual_skip=True,
        ),
    )
}


def recipe(name: str) -> Recipe:
    try:
        return RECIPES[name]
    except KeyError:
        raise ValueError(f"no recipe {name!r}; known recipes: {', '.join(RECIPES)}") from None
