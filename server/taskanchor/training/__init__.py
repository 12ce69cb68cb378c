"""Training: stage 1 (the reactive VLA) and stage 2 (TaskAnchor post-training and its ablations)."""

from taskanchor.training.config import QUICK, TrainConfig
from taskanchor.training.pipeline import TrainResult, train

__all__ = ["QUICK", "TrainConfig", "TrainResult", "train"]
