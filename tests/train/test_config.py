"""Training hyper-parameters refuse values that cannot train."""

from __future__ import annotations

import json

import pytest

from taskanchor_train import TrainConfig


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("stage2_steps", -1, "step counts"),
        ("adapter_warmup_steps", 5000, "warm-up"),
        ("batch_size", 60, "multiple of queries"),
        ("state_dropout", 1.0, "state_dropout"),
        ("pose_steps", -1, "pose_steps"),
        ("replan_stride", 9, "multiple of frame_stride"),
        ("twin_weight", -1.0, "loss weights"),
        ("precision", "fp16", "precision must be one of fp32, bf16"),
    ],
)
def test_a_bad_value_is_refused_with_its_name(field, value, message):
    with pytest.raises(ValueError, match=message):
        TrainConfig(**{field: value})


def test_the_defaults_are_valid_and_round_trip_through_json():
    config = TrainConfig(twin_weight=0.1, stage2_steps=300)
    assert TrainConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config


def test_a_record_of_a_retired_experiment_loads_only_switched_off():
    record = {**TrainConfig().to_dict(), "contrast_weight": 0.0, "focus_on": "milestones"}
    assert TrainConfig.from_dict(record) == TrainConfig()
    with pytest.raises(ValueError, match="retired experiments \\['contrast_weight'\\]"):
        TrainConfig.from_dict({**record, "contrast_weight": 0.5})
