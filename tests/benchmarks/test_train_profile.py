"""`taskanchor-bench train-profile`: a recipe's update time, split by kind of operation."""

from __future__ import annotations

import json

import pytest

from taskanchor.policy import Variant
from taskanchor.policy.checkpoint import random_default_policy, save_checkpoint
from taskanchor_bench.cli import main
from taskanchor_bench.train_profile import KINDS, kind_of, recipe_phases
from taskanchor_sim.cli import main as sim
from taskanchor_train.config import TrainConfig


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("train-profile") / "demos"
    assert sim(["record", "--task", "LiftThreeTimes", "--episodes", "1", "--out", str(out)]) == 0
    return out


@pytest.mark.parametrize(
    ("op", "kind"),
    [
        ("aten::addmm", "matrix products"),
        ("aten::bmm", "matrix products"),
        ("aten::convolution_backward", "convolutions"),
        ("aten::mkldnn_convolution", "convolutions"),
        ("aten::_scaled_dot_product_flash_attention_for_cpu", "attention"),
        ("aten::bernoulli_", "random numbers"),
        ("aten::gelu", "other"),
        ("autograd::engine::evaluate_function: AddmmBackward0", "other"),
    ],
)
def test_an_operation_is_sorted_by_its_name(op, kind):
    assert kind_of(op) == kind


def test_the_default_recipe_has_four_phases_that_add_up_to_its_updates():
    config = TrainConfig(stage2_steps=3000, twin_weight=0.3)
    phases = recipe_phases(config, Variant.TASKANCHOR)
    assert [p.updates for p in phases] == [4000, 1500, 200, 2800]
    assert sum(p.updates for p in phases) == config.stage1_steps + config.stage2_steps
    reactive = recipe_phases(TrainConfig(state_dropout=0.0), Variant.REACTIVE)
    assert [p.name for p in reactive] == ["stage1", "stage2-reactive"]  # no blanking, no adapter


def test_the_profile_splits_each_phase_and_finds_no_convolution_on_cached_features(demo, tmp_path):
    argv = ["train-profile", "--data", str(demo), "--updates", "1", "--skip", "1"]
    assert main([*argv, "--batch-size", "8", "--out", str(tmp_path), "--name", "p"]) == 0
    report = json.loads((tmp_path / "p.json").read_text())
    phases = {p["phase"]: p for p in report["phases"]}
    assert list(phases) == [
        "stage1-pose-blanked",
        "stage1",
        "stage2-taskanchor (adapter only)",
        "stage2-taskanchor",
    ]
    for p in phases.values():
        assert p["profiled_updates"] == 1 and p["ms_per_update"] > 0
        assert sum(p["share_by_kind"][k] for k in KINDS) == pytest.approx(1.0)
        assert p["share_by_kind"]["matrix products"] > 0
        assert 0 < p["floor_min"] < p["recipe_min"]
    assert phases["stage1"]["ms_by_kind"]["convolutions"] > 0  # the encoder trains in stage 1
    assert phases["stage2-taskanchor"]["ms_by_kind"]["convolutions"] == 0  # frozen and cached
    summary = report["summary"]
    assert summary["batch_size"] == 8 and 0 < summary["arithmetic_share"] < 1
    assert "| stage2-taskanchor |" in (tmp_path / "p.md").read_text()


def test_a_checkpoint_without_a_recorded_recipe_is_refused(demo, tmp_path):
    save_checkpoint(random_default_policy(), tmp_path / "untrained")
    with pytest.raises(ValueError, match="records no training config"):
        main(["train-profile", "--data", str(demo), "--checkpoint", str(tmp_path / "untrained")])
