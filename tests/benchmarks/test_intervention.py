"""The coordinate intervention study: decision points of real episodes, distances, summary."""

from __future__ import annotations

import json
import math

import pytest

from taskanchor.backbone import BackboneConfig
from taskanchor.policy import Variant, build_policy, small_adapter_config
from taskanchor.policy.checkpoint import random_default_policy
from taskanchor_bench.cli import main
from taskanchor_bench.decision_points import expert_driven, policy_driven
from taskanchor_bench.intervention import (
    Row,
    _study_episode,
    plot,
    plot_coordinates,
    summarize,
)


def test_each_decision_point_gets_noise_and_intervention_distances(tmp_path):
    policy = random_default_policy()
    (points,) = policy_driven(policy, ["LiftThreeTimes"], episodes=1, seed_start=10000)
    assert len(points) > 3 and all(p.request is not None for p in points)
    rows = _study_episode(policy, points)
    assert len(rows) == len(points)
    for row in rows:
        assert row.d_noise > 0  # two noise seeds give two different chunks
        assert (row.d_prev is None) == (row.milestone == 0)
        assert (row.d_next is None) == (row.milestone == row.num_milestones - 1)
    summary = summarize(rows)
    assert summary["decision_points"] == len(rows)
    assert math.isfinite(summary["median_ratio"])
    plot(rows, tmp_path / "intervention.png")
    assert (tmp_path / "intervention.png").stat().st_size > 0
    plot_coordinates(rows, tmp_path / "coordinates.png")
    assert (tmp_path / "coordinates.png").stat().st_size > 0


def test_summary_counts_interventions_above_the_noise():
    site = dict(task="T", seed=0, step=0, milestone=1, num_milestones=3, predicted=0.3)
    rows = [
        Row(**site, d_noise=0.01, d_prev=0.05, d_next=0.001, toward=True),
        Row(**site, d_noise=0.01, d_prev=0.02, d_next=0.03, toward=False),
    ]
    summary = summarize(rows)
    assert summary["interventions"] == 4
    assert summary["fraction_above_noise"] == 0.75
    assert summary["toward_next_stage_fraction"] == 0.5


def test_expert_driven_episodes_reach_every_milestone():
    policy = random_default_policy()
    (points,) = expert_driven(policy, ["LiftThreeTimes"], episodes=1, seed_start=10000)
    milestones = {p.milestone for p in points}
    assert min(milestones) == 0 and max(milestones) >= points[0].num_milestones - 1
    rows = _study_episode(policy, points)
    assert any(r.d_prev is not None for r in rows) and any(r.toward is not None for r in rows)
    assert 0 <= summarize(rows)["coordinate_mae"] <= 1


def test_the_command_studies_only_the_tasks_asked_for(tmp_path):
    out = tmp_path / "out"
    argv = ["intervention", "--task", "LiftThreeTimes", "--episodes-per-task", "1", "--out"]
    assert main([*argv, str(out), "--driver", "expert"]) == 0
    result = json.loads((out / "intervention-expert.json").read_text())
    assert {row["task"] for row in result["rows"]} == {"LiftThreeTimes"}
    assert (out / "coordinates-expert.png").stat().st_size > 0


def test_an_unknown_task_is_refused_by_name(tmp_path):
    with pytest.raises(SystemExit, match=r"unknown task 'Juggle'.*PutBackBlock"):
        main(["intervention", "--task", "Juggle", "--out", str(tmp_path)])


def test_both_drivers_give_the_policy_the_state_it_was_trained_on():
    backbone = BackboneConfig(state_dim=10)  # pose+motion proprioception
    adapter = small_adapter_config(backbone)
    policy = build_policy(
        Variant.TASKANCHOR, backbone, adapter, trained=False, description="pose+motion"
    ).eval()
    for driver in (policy_driven, expert_driven):
        (points,) = driver(policy, ["LiftThreeTimes"], episodes=1, seed_start=10000)
        assert {p.request.state.shape for p in points} == {(10,)}
