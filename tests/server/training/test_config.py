"""Training hyper-parameters refuse values that cannot train."""

from __future__ import annotations

import json

import pytest

from taskanchor.training import TrainConfig


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("stage2_steps", -1, "step counts"),
        ("adapter_warmup_steps", 2000, "warm-up"),
        ("batch_size", 60, "multiple of queries"),
        ("recovery_rounds", -1, "recovery rounds"),
        ("recovery_steps", 0, "recovery rounds"),
        ("max_handover_calls", 0, "max_handover_calls"),
        ("focus_fraction", 1.5, "focus_fraction"),
        ("focus_neighbours", 0, "focus_neighbours"),
        ("focus_on", "novelty", "focus_on"),
        ("state_dropout", 1.0, "state_dropout"),
        ("pose_steps", -1, "pose_steps"),
        ("replan_stride", 9, "multiple of frame_stride"),
        ("contrast_margin", -0.1, "contrast_margin"),
        ("contrast_weight", -1.0, "loss weights"),
        ("twin_weight", -1.0, "loss weights"),
    ],
)
def test_a_bad_value_is_refused_with_its_name(field, value, message):
    with pytest.raises(ValueError, match=message):
        TrainConfig(**{field: value})


def test_the_defaults_are_valid_and_round_trip_through_json():
    config = TrainConfig(twin_weight=0.3, stage2_steps=3000)
    assert TrainConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config


def test_the_contrast_pairs_one_flow_draw_per_chunk():
    with pytest.raises(ValueError, match="flow_samples must be 1"):
        TrainConfig(contrast_weight=1.0, flow_samples=2)
