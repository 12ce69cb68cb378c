"""The milestone counter's fit: a stage after stage 2 that leaves the trained policy as it was."""

import dataclasses

import numpy as np
import pytest

from taskanchor.policy import PolicyInput, load_checkpoint, step_noise_seed
from taskanchor_data import LeRobotDataset
from taskanchor_sim.cli import main as sim
from taskanchor_train import train
from taskanchor_train.cli import main as train_cli
from taskanchor_train.config import QUICK
from taskanchor_train.counter import fit_counter

STRIDE = 4
_BASE = dataclasses.replace(
    QUICK, stage1_steps=8, pose_steps=4, stage2_steps=6, adapter_warmup_steps=2, replan_stride=4
)
_FIT = dataclasses.replace(_BASE, counter_steps=150, counter_hidden=32)


@pytest.fixture(scope="module")
def lifts(tmp_path_factory):
    """Five LiftThreeTimes demonstrations (episode 0 is held out) and a policy trained on them."""
    root = tmp_path_factory.mktemp("counter")
    command = ["record", "--task", "LiftThreeTimes", "--episodes", "5", "--out", str(root / "d")]
    assert sim(command) == 0
    from taskanchor.policy import Variant

    run = train(root / "d", Variant.TASKANCHOR, root / "run", _BASE, progress=False)
    return root / "d", run.out


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_the_fitted_counter_counts_a_held_in_episodes_milestones_as_served(
    lifts, tmp_path, precision
):
    demos, run = lifts
    config = dataclasses.replace(_FIT, precision=precision)
    result = fit_counter(run, [demos], tmp_path / "counted", config, progress=False)
    policy = load_checkpoint(result.out)
    assert policy.adapter.config.counter.milestones == 4
    episode = list(LeRobotDataset(demos).episodes(progress=False))[1]
    calls = range(0, episode.num_frames, STRIDE)
    memory, agree = policy.new_memory(), 0
    for step, t in enumerate(calls):
        request = PolicyInput(
            images={c: episode.images[c][t] for c in episode.images},
            state=episode.state[t].astype(np.float32),
            instruction=episode.task,
            memory=memory,
            noise_seed=step_noise_seed(1, step),
        )
        (out,) = policy.act_batch([request])
        memory = out.memory
        agree += out.coordinate == min(int(episode.milestone[t]), 3) / 4
    assert memory.counter.count >= 3
    assert agree >= 0.9 * len(calls)


def test_the_fit_leaves_every_trained_weight_as_it_was(lifts, tmp_path):
    demos, run = lifts
    base = load_checkpoint(run).state_dict()
    counted = fit_counter(run, [demos], tmp_path / "counted", _FIT, progress=False).policy
    weights = counted.state_dict()
    assert all(k.startswith("adapter.counter.") for k in weights.keys() - base.keys())
    assert all(np.array_equal(base[k].numpy(), weights[k].numpy()) for k in base)


def test_the_command_line_refuses_what_it_cannot_count(lifts, tmp_path, capsys):
    demos, run = lifts
    quick = ["--recipe", "quick", "--counter-from", str(run), "--data", str(demos)]
    with pytest.raises(SystemExit) as exit_info:
        train_cli([*quick, "--out", str(tmp_path / "x")])
    assert exit_info.value.code == 2
    assert "fits no counter" in capsys.readouterr().err
    one_task = ["--recipe", "one-task", "--counter-from", str(run), "--data", str(demos)]
    with pytest.raises(SystemExit):
        train_cli([*one_task, "--out", str(tmp_path / "y"), "--pretrained", str(run)])
    assert "no --pretrained" in capsys.readouterr().err


def test_a_counter_counts_one_task(demos, lifts, tmp_path):
    _, run = lifts
    with pytest.raises(ValueError, match="one task's milestones"):
        fit_counter(run, [demos], tmp_path / "x", _FIT, progress=False)


def test_a_counted_multi_task_policy_takes_the_counted_task_alone(demos, lifts, tmp_path):
    lift_demos, _ = lifts
    from taskanchor.policy import Variant

    every_task = train(demos, Variant.TASKANCHOR, tmp_path / "run", _BASE, progress=False).out
    assert len(load_checkpoint(every_task).metadata.instructions) == 8
    result = fit_counter(every_task, [lift_demos], tmp_path / "counted", _FIT, progress=False)
    (lift,) = LeRobotDataset(lift_demos).tasks
    assert result.policy.metadata.instructions == (lift,)
    assert load_checkpoint(tmp_path / "counted").metadata.instructions == (lift,)


def test_a_counter_counts_a_task_its_policy_was_trained_on(lifts, tmp_path):
    _, run = lifts
    other = tmp_path / "observe"
    assert sim(["record", "--task", "ObserveAndPick", "--episodes", "2", "--out", str(other)]) == 0
    with pytest.raises(ValueError, match="was not trained on the data's task"):
        fit_counter(run, [other], tmp_path / "x", _FIT, progress=False)
