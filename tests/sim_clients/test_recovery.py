"""Recovery demonstrations: a policy drives, the expert takes over, a dataset stage 1 can read."""

from __future__ import annotations

import pytest

from taskanchor.policy import load_policy
from taskanchor_client.runtime import ExecutionProtocol
from taskanchor_data import LeRobotDataset
from taskanchor_sim.recovery import RecoveryConfig, handover_step, record_recovery
from taskanchor_train.data import load_demos


def test_handover_steps_are_whole_chunks_drawn_from_the_seed():
    protocol, config = ExecutionProtocol(20, 10, 10), RecoveryConfig(max_handover_calls=4)
    steps = [handover_step(seed, protocol, config) for seed in range(200)]
    assert set(steps) == {10, 20, 30, 40}
    assert steps == [handover_step(seed, protocol, config) for seed in range(200)]


def test_recovery_episodes_are_written_as_a_dataset_stage_one_reads(tmp_path):
    policy = load_policy("default")
    out = tmp_path / "recovery"
    summary = record_recovery(
        policy, ["LiftThreeTimes"], 3, 20_000, out, RecoveryConfig(3), progress=False
    )
    assert summary.written["LiftThreeTimes"] + summary.failed["LiftThreeTimes"] == 3
    assert summary.written["LiftThreeTimes"] >= 1  # the expert recovers from most detours
    data = load_demos(out, ("main", "wrist"), 20, 2, progress=False)
    assert data.num_episodes == summary.written["LiftThreeTimes"]
    assert data.instructions == (policy.metadata.instructions[5],)
    # the frames after the handover: the expert executed every label
    assert all(ep.on_plan.all() for ep in LeRobotDataset(out).episodes(progress=False))
    with pytest.raises(FileExistsError):
        record_recovery(policy, ["LiftThreeTimes"], 1, 0, out, progress=False)


def test_an_unknown_task_or_a_bad_config_is_refused(tmp_path):
    with pytest.raises(ValueError, match="max_handover_calls"):
        RecoveryConfig(max_handover_calls=0)
    with pytest.raises(ValueError, match="unknown task"):
        record_recovery(load_policy("default"), ["Juggle"], 1, 0, tmp_path / "x", progress=False)
