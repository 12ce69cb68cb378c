"""The present-only expert: no memory, no peeking, and the chance levels of ANALYSIS.md.

Three properties are checked. It acts on the present alone: a fresh expert, with no history,
takes over at any step and acts the same (bar the draws at aliased moments). It never reads
what the present does not show: driven into the same aliased moment by two histories that
need different actions (the witness pairs of `test_sim_witness.py`: another hidden variable,
or another count of presses, lifts, moves or scans), it acts identically from there on, so
whatever it chooses is right in at most one of them. And it succeeds about as often as the
chance level says (a slow, statistical check).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from taskanchor_sim.cli import main
from taskanchor_sim.experts import make_expert, make_present_only_expert
from taskanchor_sim.metrics import Aggregate
from taskanchor_sim.references import present_only_reference
from taskanchor_sim.rollout import make_env, run_present_only_episode
from taskanchor_sim.tasks import EVAL_SEED_START, TASKS

IMAGE_SIZE = 16  # nothing here looks at the images; small ones render fastest
# Two presents that look identical can differ in the simulator by float noise (a block's yaw
# off by 1e-16 rad), which moves the actions by far less than this; choosing by the hidden
# variable or a count would move them by centimetres.
SAME_ACTION = 1e-5
TAKE_OVER_STEPS = 60  # long enough to pass the aliased moment and the next one

# (task, (hidden, decision of the scripted expert) of history A, the same for history B)
ALIASED_MOMENTS = [
    ("PutBackBlock", (0, "carrying back"), (3, "carrying back")),
    ("PutBackBlock", (1, "before press"), (1, "after press")),
    ("RearrangeBlocks", (0, "after press"), (1, "after press")),
    ("RearrangeBlocks", (0, "before press"), (0, "after press")),
    ("SwapBlocks", (1, "start"), (0, "after move 1")),
    ("SwapBlocks", (2, "start"), (2, "after move 3")),
    ("ObserveAndPick", (0, "cue hidden"), (3, "cue hidden")),
    ("SwapT", (1, "holding blue T"), (13, "holding blue T")),
    ("SwapT", (4, "holding red T"), (7, "holding red T")),
    ("LiftThreeTimes", (1, "after lift 2"), (1, "done lifting")),
    ("CuedMatching", (0, "cue over"), (2, "cue over")),
    ("Checkout", (0, "before scan"), (0, "after scan")),
]

# Success of the best policy without memory, from ANALYSIS.md (20/10/10, within the horizon).
CHANCE = {
    "PutBackBlock": 1 / 16,
    "RearrangeBlocks": 1 / 8,
    "SwapBlocks": 27 / 256,
    "ObserveAndPick": 1 / 4,
    "SwapT": 0.0021,  # 1/16 x P(both Ts start within 2.5 cm of their ranges' centres)
    "LiftThreeTimes": 27 / 256,
    "CuedMatching": 0.244,
    "Checkout": 0.22,
}


def _expert_to(task: str, seed: int, hidden: int, label: str):
    """An environment the scripted expert has driven to its decision point `label`."""
    env = make_env(task, IMAGE_SIZE)
    env.reset(seed=seed, options={"hidden": hidden})
    expert = make_expert(env)
    expert.reset()
    for _ in range(TASKS[task].horizon):
        if expert.decision_label == label:
            return env
        _, _, terminated, truncated, info = env.step(expert.act())
        assert not (terminated or truncated), info
    raise AssertionError(f"{task}: the expert never reached {label!r}")


def _take_over(env, seed: int) -> tuple[list[np.ndarray], bool]:
    """Actions of a fresh present-only expert from here on, and whether it saw an aliased moment."""
    present_only = make_present_only_expert(env, seed)
    at_decision = present_only.at_decision_point
    actions = []
    for _ in range(TAKE_OVER_STEPS):
        actions.append(present_only.act())
        _, _, terminated, truncated, _ = env.step(actions[-1])
        if terminated or truncated:
            break
    return actions, at_decision


@pytest.mark.parametrize(
    ("task", "history_a", "history_b"),
    ALIASED_MOMENTS,
    ids=[f"{m[0]}-{m[1][1]}-vs-{m[2][1]}" for m in ALIASED_MOMENTS],
)
@pytest.mark.parametrize("seed", [3, EVAL_SEED_START])
def test_two_histories_into_one_aliased_moment_get_the_same_actions(
    task, history_a, history_b, seed
):
    runs = [
        _take_over(_expert_to(task, seed, *history), seed) for history in (history_a, history_b)
    ]
    (actions_a, drew_a), (actions_b, drew_b) = runs
    assert drew_a and drew_b, "the present-only expert does not see the moment as aliased"
    steps = min(len(actions_a), len(actions_b))
    np.testing.assert_allclose(actions_a[:steps], actions_b[:steps], rtol=0, atol=SAME_ACTION)


@pytest.mark.parametrize("task", list(TASKS))
def test_a_fresh_expert_takes_over_at_any_step(task):
    """Between draws, the action follows from the present alone: there is nothing to remember."""
    env = make_env(task, IMAGE_SIZE)
    compared = 0
    for seed in range(5, 10):  # until enough steps away from aliased moments were compared
        env.reset(seed=seed)
        running = make_present_only_expert(env, seed)
        for _ in range(150):
            fresh = make_present_only_expert(env, seed)
            at_decision = running.at_decision_point
            action = running.act()
            if not at_decision:
                np.testing.assert_array_equal(fresh.act(), action)
                compared += 1
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                break
        if compared >= 50:
            return
    raise AssertionError(f"only {compared} steps away from aliased moments")


@pytest.mark.parametrize(
    ("task", "seed"), [("ObserveAndPick", 0), ("ObserveAndPick", 1), ("CuedMatching", 2)]
)
def test_the_cue_changes_nothing_and_is_guessed_at_most_once(task, seed):
    """The cue is visible only while the gripper must hold still, so the whole episode is the
    same whatever it showed; the one guess is right for at most one of the cues."""
    env = make_env(task, IMAGE_SIZE)
    episodes = [
        run_present_only_episode(task, seed, env=env, hidden=h)
        for h in range(TASKS[task].num_hidden)
    ]
    steps = min(len(e.frames) for e in episodes)
    first = [f["action"] for f in episodes[0].frames[:steps]]
    for episode in episodes[1:]:
        actions = [f["action"] for f in episode.frames[:steps]]
        np.testing.assert_allclose(actions, first, rtol=0, atol=SAME_ACTION)
    successes = sum(e.result.success for e in episodes)
    # ObserveAndPick's first grey replanning frame comes after the hold: it always guesses.
    assert successes == 1 if task == "ObserveAndPick" else successes <= 1


def test_reference_rows_are_present_only_episodes():
    rows = present_only_reference(["ObserveAndPick"], episodes=2, seed_start=7)
    assert [r.seed for r in rows["ObserveAndPick"]] == [7, 8]
    assert rows["ObserveAndPick"][1] == run_present_only_episode("ObserveAndPick", 8).result


def test_cli_present_only_json(capsys):
    argv = ["expert", "--task", "ObserveAndPick", "--episodes", "4", "--present-only", "--json"]
    assert main(argv) == 0
    (line,) = capsys.readouterr().out.splitlines()
    record = json.loads(line)
    assert record["task"] == "ObserveAndPick" and record["episodes"] == 4
    assert record["success_rate"] < 1.0  # the scripted expert's is 1.0


def test_cli_rejects_action_noise_with_present_only():
    with pytest.raises(SystemExit, match="present-only"):
        main(["expert", "--task", "SwapT", "--present-only", "--action-noise", "0.01"])


@pytest.mark.slow
@pytest.mark.parametrize("task", list(TASKS))
def test_success_rate_is_near_the_chance_level(task):
    episodes = 80
    env = make_env(task, IMAGE_SIZE)
    results = [run_present_only_episode(task, s, env=env).result for s in range(episodes)]
    summary = Aggregate.from_results(task, results)
    successes = round(summary.success_rate * episodes)
    assert successes < episodes, summary
    low, high = _binomial_band(episodes, CHANCE[task], tail=1e-3)
    assert low <= successes <= high, (summary, (low, high))


def _binomial_band(n: int, p: float, tail: float) -> tuple[int, int]:
    """The smallest and largest counts whose one-sided binomial tail is at least `tail`."""
    pmf = [math.comb(n, k) * p**k * (1 - p) ** (n - k) for k in range(n + 1)]
    low = next(k for k in range(n + 1) if sum(pmf[: k + 1]) >= tail)
    high = next(k for k in range(n, -1, -1) if sum(pmf[k:]) >= tail)
    return low, high
