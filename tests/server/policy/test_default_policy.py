"""The shipped default policy: a trained multi-task TaskAnchor model, small, loadable."""

import json

from taskanchor.policy import load_policy
from taskanchor.policy.checkpoint import CONFIG_FILE, DEFAULT_DIR, WEIGHTS_FILE
from taskanchor_sim.tasks import TASKS


def test_the_default_policy_is_a_trained_taskanchor_model_of_every_task():
    policy = load_policy("default")
    meta = policy.metadata
    assert meta.trained and meta.variant == "taskanchor"
    assert set(meta.instructions) == {spec.instruction for spec in TASKS.values()}
    for instruction in meta.instructions:
        policy.check_instruction(instruction)


def test_the_default_policy_is_small_and_says_how_it_was_made():
    assert (DEFAULT_DIR / WEIGHTS_FILE).stat().st_size <= 25 * 1024 * 1024
    training = json.loads((DEFAULT_DIR / CONFIG_FILE).read_text())["training"]
    assert training["stages"] == "stage 1 + stage 2"
    assert training["episodes"] >= 8 and training["wall_s"]["total"] > 0
