"""`taskanchor-bench open-loop`: the policy's chunks against the expert's, call by call."""

from __future__ import annotations

import json

import pytest

from taskanchor.policy.checkpoint import random_default_policy
from taskanchor_bench.cli import main
from taskanchor_bench.decision_points import expert_driven
from taskanchor_bench.open_loop import Call, compare, pair_calls, summarize


def test_an_expert_episode_gives_a_comparison_per_replanning_call():
    policy = random_default_policy()
    (points,) = expert_driven(policy, ["LiftThreeTimes"], episodes=1, seed_start=10000)
    assert all(p.expert_chunk.shape == (20, 5) for p in points)
    calls = [compare(policy, p) for p in points]
    assert len(calls) == len(points)
    assert any(c.grasp_error_m is not None for c in calls)  # the expert grasps the block
    assert all(c.end_error_m >= 0 and 0 <= c.grip_agreement <= 1 for c in calls)


def test_another_episodes_images_change_the_chunk_only_if_the_policy_reads_them():
    policy = random_default_policy()
    episodes = expert_driven(policy, ["LiftThreeTimes"], episodes=2, seed_start=10000)
    pairs = pair_calls(episodes)
    assert len(pairs) == sum(map(len, episodes))
    first, partner = pairs[3]
    assert partner is episodes[1][3] and first is episodes[0][3]
    own, swapped = compare(policy, first), compare(policy, first, partner)
    assert own.other_images_end_error_m is None
    assert swapped.end_error_m == own.end_error_m
    assert swapped.other_images_end_error_m != swapped.end_error_m  # a random net reads pixels
    blind = compare(policy, first, first)  # the same images: the same chunk
    assert blind.other_images_end_error_m == pytest.approx(blind.end_error_m)


def _call(end: float, motion: float, grasp: float | None = None, yaw: float | None = None):
    return Call("T", 0, 0, end, motion, grasp, yaw, 1.0, end + 0.01)


def test_the_summary_bins_by_expert_motion_and_counts_grasps_within_reach():
    calls = [
        _call(0.001, 0.0),
        _call(0.03, 0.10, grasp=0.010, yaw=0.1),  # within 1.2 cm and 0.26 rad
        _call(0.05, 0.20, grasp=0.020, yaw=0.1),  # too far
        _call(0.01, 0.10, grasp=0.010, yaw=0.5),  # turned too far
    ]
    summary = summarize(calls)
    assert summary["calls"] == 4 and summary["grasp_calls"] == 3
    assert summary["would_grasp_fraction"] == pytest.approx(1 / 3)
    (still, far) = summary["by_expert_motion"]
    assert still["calls"] == 1 and far["calls"] == 3
    assert far["hold_still_error_median_m"] == pytest.approx(0.10)
    assert summary["other_images_calls"] == 4
    assert summary["end_error_other_images_median_m"] == pytest.approx(
        summary["end_error_own_images_median_m"] + 0.01
    )


def test_the_command_writes_its_json(tmp_path):
    argv = ["open-loop", "--task", "LiftThreeTimes", "--episodes-per-task", "1"]
    assert main([*argv, "--out", str(tmp_path)]) == 0
    summary = json.loads((tmp_path / "open-loop.json").read_text())["summary"]
    assert summary["calls"] > 3 and summary["seeds"] == [10000, 10000]
    assert summary["command"].startswith("taskanchor-bench open-loop")
