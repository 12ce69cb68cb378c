"""The shipped default policy: a trained multi-task TaskAnchor model, small, loadable."""

import json

import numpy as np
import pytest

from taskanchor.policy import PolicyInput, load_policy
from taskanchor.policy.checkpoint import CONFIG_FILE, DEFAULT_DIR, WEIGHTS_FILE
from taskanchor_sim.tasks import TASKS


def test_the_default_policy_is_a_trained_taskanchor_model_of_every_task():
    policy = load_policy("default")
    meta = policy.metadata
    assert meta.trained and meta.variant == "taskanchor"
    assert set(meta.instructions) == {spec.instruction for spec in TASKS.values()}
    for instruction in meta.instructions:
        policy.check_instruction(instruction)


def test_the_default_policy_reads_the_views_keypoints_in_its_action_head():
    training = json.loads((DEFAULT_DIR / CONFIG_FILE).read_text())["training"]
    assert load_policy("default").backbone.config.visual_skip
    # a stage 2 started from a pretrained stage 1 inherits the skip from it
    pretrained = f"--pretrained {training['pretrained']}"
    assert "--visual-skip" in training["command"] or pretrained in training["command"]


def test_the_default_policy_is_small_and_says_how_it_was_made():
    assert (DEFAULT_DIR / WEIGHTS_FILE).stat().st_size <= 25 * 1024 * 1024
    training = json.loads((DEFAULT_DIR / CONFIG_FILE).read_text())["training"]
    assert training["stages"] == "stage 1 + stage 2"
    assert training["episodes"] >= 8 and training["wall_s"]["total"] > 0


def test_the_flow_ensemble_can_be_chosen_at_load_time_and_is_reproducible():
    one, four = load_policy("default"), load_policy("default", flow_ensemble=4)
    assert (one.backbone.config.flow_ensemble, four.backbone.config.flow_ensemble) == (1, 4)

    def act(policy, seed):
        cams = policy.metadata.cameras
        inputs = PolicyInput(
            images={c.name: np.full((c.height, c.width, 3), 90, np.uint8) for c in cams},
            state=np.array([0.0, -0.2, 0.18, 0.0, 0.04], np.float32),
            instruction=TASKS["LiftThreeTimes"].instruction,
            memory=policy.new_memory(),
            noise_seed=seed,
        )
        return policy.act_batch([inputs])[0].actions

    np.testing.assert_array_equal(act(four, 3), act(four, 3))
    assert np.abs(act(four, 3) - act(one, 3)).max() > 1e-4  # three more draws change the mean
    with pytest.raises(ValueError, match="flow_ensemble"):
        load_policy("default", flow_ensemble=0)
