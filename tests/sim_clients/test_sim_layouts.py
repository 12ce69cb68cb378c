"""Continuous layouts: evaluation layouts never repeat training ones, and layouts vary smoothly.

These read `TaskEnv.layout_of`, which replays the draws `reset` makes without running physics
or rendering, so they cover hundreds of seeds per task in seconds; one reset per task checks
that the scene is built where the layout says.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

from taskanchor_sim.layout import Layout
from taskanchor_sim.tasks import EVAL_SEED_START, TASKS

TRAINING_SEEDS = range(150)  # what `make demos` records: --episodes 150 --seed-start 0
EVAL_SEEDS = range(EVAL_SEED_START, EVAL_SEED_START + 50)  # what `make suite` evaluates
MIN_DISTANCE = 0.005  # metres
MIN_RANGE = 0.05  # every drawn centre ranges at least +-5 cm in x and in y
# 200 uniform draws over 10 cm leave gaps of a few mm (up to about 1 cm where keep-outs make
# a corner of a range rare); a grid leaves gaps of its pitch (the old layouts: 2 cm)
MAX_GAP = 0.015


@pytest.fixture(scope="module", params=list(TASKS))
def env(request):
    env = gym.make(TASKS[request.param].env_id).unwrapped
    yield env
    env.close()


def layout_distance(a: Layout, b: Layout) -> float:
    """The largest xy displacement of any body between two layouts of one task.

    Two layouts are within d of each other only if every fixture and every object drawn is;
    objects that start on a fixture chosen by the hidden variable (a block on its mat) follow
    their fixture, so for one hidden value this is the distance between the full scenes, and
    comparing across hidden values too only makes the test stricter.
    """
    return max(float(np.linalg.norm(a[name][:2] - b[name][:2])) for name in a)


def test_no_evaluation_layout_is_within_5_mm_of_a_training_layout(env):
    training = [env.layout_of(seed)[1] for seed in TRAINING_SEEDS]
    for seed in EVAL_SEEDS:
        _, layout = env.layout_of(seed)
        nearest = min(layout_distance(layout, other) for other in training)
        assert nearest > MIN_DISTANCE, f"seed {seed}: {nearest * 1000:.1f} mm from a training one"


def test_layouts_are_continuous_and_span_their_ranges(env):
    layouts = [env.layout_of(seed)[1] for seed in range(200)]
    for spot in env.spots:
        assert min(spot.half_range) >= MIN_RANGE, spot.name
        xy = np.array([layout[spot.name][:2] for layout in layouts])
        for axis in range(2):
            values = np.sort(xy[:, axis])
            assert np.ptp(values) > spot.half_range[axis], f"{spot.name}: covers little"
            assert np.diff(values).max() < MAX_GAP, f"{spot.name}: values on a grid"
        yaws = np.sort([layout[spot.name][2] for layout in layouts])
        if spot.yaw[1] > spot.yaw[0]:
            assert np.diff(yaws).max() < (spot.yaw[1] - spot.yaw[0]) / 10, f"{spot.name}: yaw"


def test_drawn_bodies_keep_clear_of_each_other(env):
    for seed in range(200):
        _, layout = env.layout_of(seed)
        for i, a in enumerate(env.spots):
            for b in env.spots[i + 1 :]:
                gap = np.abs(layout[a.name][:2] - layout[b.name][:2])
                apart = gap >= np.asarray(a.keep_out) + np.asarray(b.keep_out)
                assert apart.any(), f"seed {seed}: {a.name} and {b.name} overlap"


def test_drawn_bodies_lie_inside_the_main_camera_view(env):
    env.reset(seed=0)
    camera = env.model.camera("main").id
    position, rotation = env.data.cam_xpos[camera], env.data.cam_xmat[camera].reshape(3, 3)
    half_view = math.tan(math.radians(env.model.cam_fovy[camera]) / 2)
    for seed in range(200):
        _, layout = env.layout_of(seed)
        for name, pose in layout.items():
            local = rotation.T @ (np.array([pose[0], pose[1], 0.0]) - position)
            x, y = local[0] / -local[2], local[1] / -local[2]  # the camera looks along -z
            assert max(abs(x), abs(y)) < 0.95 * half_view, f"seed {seed}: {name} out of view"


def test_reset_builds_the_scene_the_layout_draws(env):
    for seed in (0, EVAL_SEED_START):
        hidden, layout = env.layout_of(seed)
        env.reset(seed=seed)
        assert env.hidden == hidden
        for name, pose in layout.items():
            np.testing.assert_allclose(env.body_pos(name)[:2], pose[:2], atol=2e-3, err_msg=name)
