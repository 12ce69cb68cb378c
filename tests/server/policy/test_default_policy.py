"""The shipped default policy: a trained multi-task TaskAnchor model, small, loadable."""

import json

import numpy as np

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


# Three chained calls of the shipped policy on fixed random images, as the code of commit 9007cb2
# answered them (Intel Xeon, one thread): the first and last action of each chunk, and p_t. The
# tolerance admits another CPU's float rounding, not a change of behaviour.
PINNED = [
    (
        [0.00031, -0.19745, 0.20118, -0.00129, 0.88156],
        [-0.01134, -0.13583, 0.21227, -0.01289, 1.00998],
        0.00172,
    ),
    (
        [0.00301, -0.18474, 0.16364, -0.00134, 0.01673],
        [-0.01558, -0.12949, 0.20128, -0.00622, 1.02501],
        0.00162,
    ),
    (
        [0.0009, -0.21279, 0.1835, -0.00188, 0.74491],
        [0.00393, -0.0637, 0.18239, -0.00646, 1.00293],
        0.23689,
    ),
]


def test_the_default_policy_answers_as_it_did_when_it_shipped():
    policy = load_policy("default")
    rng = np.random.default_rng(7)
    memory = policy.new_memory()
    for step, (first, last, coordinate) in enumerate(PINNED):
        cameras = policy.metadata.cameras
        images = {c.name: rng.integers(0, 256, (c.height, c.width, 3), np.uint8) for c in cameras}
        request = PolicyInput(
            images=images,
            state=np.array([0.0, -0.2, 0.18, 0.0, 0.04], np.float32),
            instruction=policy.metadata.instructions[3],
            memory=memory,
            noise_seed=100 + step,
        )
        (out,) = policy.act_batch([request])
        memory = out.memory
        np.testing.assert_allclose(out.actions[0], first, atol=1e-3)
        np.testing.assert_allclose(out.actions[-1], last, atol=1e-3)
        assert abs(out.coordinate - coordinate) < 1e-3
