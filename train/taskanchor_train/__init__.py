"""Training: stage 1 (the reactive VLA) and stage 2 (TaskAnchor post-training and its ablations),
by named recipes (`recipes.py`)."""

from taskanchor_train.config import QUICK, TrainConfig
from taskanchor_train.pipeline import TrainResult, train
from taskanchor_train.recipes import RECIPES, Recipe, recipe

__all__ = ["QUICK", "RECIPES", "Recipe", "TrainConfig", "TrainResult", "recipe", "train"]
