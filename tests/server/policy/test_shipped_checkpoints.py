"""Shipped checkpoints load by name; a name that is neither a folder nor shipped is refused."""

import json

import pytest

from taskanchor.policy import CheckpointError, load_policy
from taskanchor.policy.checkpoint import CONFIG_FILE, SHIPPED_DIR, WEIGHTS_FILE, shipped_checkpoints
from taskanchor_sim.tasks import TASKS


def test_the_package_ships_the_default_and_the_gates_policy():
    assert shipped_checkpoints() == ["default", "lift-three-times"]


def test_the_gates_policy_loads_by_name_and_counts_lift_three_times_milestones():
    policy = load_policy("lift-three-times")
    meta = policy.metadata
    assert meta.trained and meta.variant == "taskanchor"
    assert meta.instructions == (TASKS["LiftThreeTimes"].instruction,)
    assert policy.adapter.config.counter is not None
    assert policy.adapter.config.counter.milestones == TASKS["LiftThreeTimes"].num_milestones


def test_the_gates_policy_is_small_and_says_how_it_was_made():
    folder = SHIPPED_DIR / "lift-three-times"
    assert (folder / WEIGHTS_FILE).stat().st_size <= 25 * 1024 * 1024
    training = json.loads((folder / CONFIG_FILE).read_text())["training"]
    assert training["recipe"] == "one-task" and training["stages"] == "stage 1 + stage 2"


def test_a_folder_given_by_path_wins_over_a_shipped_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "lift-three-times").mkdir()
    with pytest.raises(CheckpointError, match=r"no config\.json in lift-three-times"):
        load_policy("lift-three-times")


def test_an_unknown_name_is_refused_with_the_shipped_names():
    with pytest.raises(CheckpointError, match=r"no such folder.*\(default, lift-three-times\)"):
        load_policy("lift-four-times")


def test_a_package_without_its_checkpoints_says_none_is_installed(tmp_path, monkeypatch):
    monkeypatch.setattr("taskanchor.policy.checkpoint.SHIPPED_DIR", tmp_path / "absent")
    with pytest.raises(CheckpointError, match=r"shipped checkpoint \(none installed\)"):
        load_policy("lift-three-times")


def test_a_name_resolves_to_its_shipped_folder_wherever_a_tool_reads_the_config():
    from taskanchor.policy.checkpoint import DEFAULT_DIR, resolve_checkpoint

    assert resolve_checkpoint("lift-three-times") == SHIPPED_DIR / "lift-three-times"
    assert resolve_checkpoint("default") == DEFAULT_DIR
