"""`taskanchor-bench first-reach`: the probe, and one task end to end."""

from __future__ import annotations

import json

import numpy as np

from taskanchor_bench.cli import main
from taskanchor_bench.first_reach import ridge_probe


def test_the_probe_recovers_a_target_the_features_carry_and_not_noise():
    """Features: 500 noisy mixtures of a 2-d position (like image tokens of an object's place)."""
    rng = np.random.default_rng(0)
    position = rng.normal(size=(80, 2))
    features = position @ rng.normal(size=(2, 500)) + 0.3 * rng.normal(size=(80, 500))

    def errors(target: np.ndarray) -> tuple[float, float]:
        predicted = ridge_probe(features[:60], target[:60], features[60:])
        mean = target[:60].mean(0)
        return np.abs(predicted - target[60:]).mean(), np.abs(mean - target[60:]).mean()

    probe, mean = errors(position)
    assert probe < 0.1 * mean
    probe, mean = errors(rng.normal(size=(80, 2)))  # nothing in the features predicts it
    assert probe > 0.8 * mean


def test_the_command_reports_probe_policy_and_mean_errors(tmp_path):
    argv = ["first-reach", "--task", "LiftThreeTimes", "--train-episodes", "60"]
    assert main([*argv, "--eval-episodes", "8", "--out", str(tmp_path)]) == 0
    (row,) = json.loads((tmp_path / "first-reach.json").read_text())["tasks"]
    assert row["task"] == "LiftThreeTimes" and row["eval_episodes"] == 8
    assert row["steps_to_close_median"] < 20  # the expert grasps within the first chunk
    assert row["policy_error_median_m"] is not None
    # the trained default's encoder places the block; the mean target misses the pad
    assert row["probe_error_median_m"] < 0.5 * row["mean_error_median_m"]
