"""The memory study: the served chunk against the chunk with an empty or a donor's memory."""

from __future__ import annotations

import json

import pytest
import torch

from taskanchor.backbone import BackboneConfig
from taskanchor.policy import Variant, build_policy, small_adapter_config, write_policy_set
from taskanchor.policy.checkpoint import resolve_checkpoint
from taskanchor_bench.cli import main
from taskanchor_bench.decision_points import expert_driven
from taskanchor_bench.memory_study import Row, _study_episode, sign_test, summarize


def _policy(variant: Variant):
    backbone = BackboneConfig()
    policy = build_policy(
        variant, backbone, small_adapter_config(backbone), trained=False, description="test"
    )
    torch.nn.init.normal_(policy.adapter.P_out.weight, std=0.1)  # it starts at zero: no residual
    return policy.eval()


def _two_episodes(policy):
    return expert_driven(policy, ["LiftThreeTimes"], episodes=2, seed_start=10000)


def test_the_memory_changes_the_chunk_only_once_it_holds_frames():
    policy = _policy(Variant.TASKANCHOR)
    points, donor = _two_episodes(policy)
    rows = _study_episode(policy, points, donor)
    assert len(rows) == len(points)
    first, later = rows[0], rows[1:]
    assert first.d_empty == 0 and first.d_swap == 0  # an episode's first call has no memory
    assert all(r.d_empty > 0 for r in later)
    assert any(r.d_swap is not None and r.d_swap > 0 for r in later)
    assert all(r.d_noise > 0 for r in rows)


def test_with_the_coordinate_held_a_policy_without_residual_ignores_its_memory():
    policy = _policy(Variant.COORD_ONLY)
    points, donor = _two_episodes(policy)
    rows = _study_episode(policy, points, donor)
    assert all(r.d_empty == 0 for r in rows)
    assert all(r.d_swap in (0, None) for r in rows)
    assert all(r.e_own == r.e_empty for r in rows)


class _Recording:
    """The policy, with every call's prompt coordinate and predicted coordinate kept."""

    def __init__(self, policy):
        self.policy, self.calls = policy, []

    def __getattr__(self, name):
        return getattr(self.policy, name)

    def act_batch(self, inputs, prompt_coordinates=None):
        outputs = self.policy.act_batch(inputs, prompt_coordinates)
        self.calls.append((prompt_coordinates, outputs[0].coordinate))
        return outputs


def test_every_changed_memory_is_prompted_with_the_served_coordinate():
    policy = _policy(Variant.TASKANCHOR)
    points, donor = _two_episodes(policy)
    recording = _Recording(policy)
    rows = _study_episode(recording, points[:6], donor)
    served = None
    for prompt, coordinate in recording.calls:
        if prompt is None:  # the served call (or its second noise draw)
            served = coordinate
        else:
            assert prompt == [served]
    changed = len(rows) + sum(r.d_swap is not None for r in rows)  # emptied, swapped
    assert sum(prompt is not None for prompt, _ in recording.calls) == changed


def test_the_sign_test_is_one_sided():
    assert sign_test(3, 3) == 1 / 8
    assert sign_test(0, 5) == 1
    assert sign_test(2, 3) == 4 / 8


def test_the_summary_counts_where_the_own_memory_is_nearer_the_expert():
    site = dict(task="T", seed=0, step=1, milestone=1, num_milestones=3, predicted=0.3)
    rows = [
        Row(**site, d_noise=0.01, d_empty=0.02, e_own=0.01, e_empty=0.03, d_swap=0.02, e_swap=0.03),
        Row(**site, d_noise=0.01, d_empty=0.0, e_own=0.02, e_empty=0.02, d_swap=0.0, e_swap=0.02),
        Row(**site, d_noise=0.01, d_empty=0.0, e_own=0.02, e_empty=0.02),
    ]
    summary = summarize(rows)
    assert summary["swapped_points"] == 2
    assert summary["own_closer_than_swap"] == 1 and summary["own_closer_than_swap_of"] == 1
    assert summary["swap_above_noise_fraction"] == 0.5


def test_the_command_writes_every_task_and_refuses_a_lone_episode(tmp_path):
    out = tmp_path / "out"
    argv = ["memory", "--task", "LiftThreeTimes", "--out", str(out)]
    assert main([*argv, "--episodes-per-task", "2"]) == 0
    result = json.loads((out / "memory.json").read_text())
    assert set(result["tasks"]) == {"LiftThreeTimes"}
    assert result["summary"]["decision_points"] == len(result["rows"])
    with pytest.raises(SystemExit, match="at least 2"):
        main([*argv, "--episodes-per-task", "1"])


def test_a_policy_set_is_studied_by_its_members_variant(tmp_path):
    shipped = resolve_checkpoint("lift-three-times")
    write_policy_set(tmp_path / "set", {"lift": shipped})
    argv = ["memory", "--checkpoint", str(tmp_path / "set"), "--task", "LiftThreeTimes"]
    assert main([*argv, "--episodes-per-task", "2", "--out", str(tmp_path / "out")]) == 0
