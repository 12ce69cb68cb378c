"""The aliasing witness, one per task (TASKS.md).

For each task, two histories that must end in different actions are driven by the expert to
the same decision point. There the main images must match, the state must match, the
instruction must match, and yet the expert's next actions must differ clearly. Where the two
histories differ in the hidden variable it is forced with `options={"hidden": k}`; the seed
(and so the layout) is shared.

Tolerance: the images are compared pixel for pixel. Over seeds 4-29 every pair matched exactly
except Checkout's, where on 4 of 26 seeds one pixel at the barcode's edge differs: the box sits
about 2 micrometres differently in the weld after arriving from another direction.
`MAX_DIFFERING_PIXELS` allows a handful of such pixels (at most 0.05 % of a 96 x 96 image).
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import pytest

from taskanchor_sim.experts import make_expert
from taskanchor_sim.tasks import TASKS

MAX_DIFFERING_PIXELS = 5
STATE_TOLERANCE = 1e-6
MIN_POSITION_GAP = 0.015  # metres between the two next actions' targets, or
MIN_YAW_GAP = 0.1  # radians, or a grip command on the other side of 0.5


@dataclass(frozen=True)
class DecisionSnapshot:
    observation: dict
    instruction: str
    milestone: int
    action: np.ndarray


def run_to_decision(task: str, seed: int, hidden: int, label: str) -> DecisionSnapshot:
    env = gym.make(TASKS[task].env_id, image_size=96)
    obs, info = env.reset(seed=seed, options={"hidden": hidden})
    expert = make_expert(env)
    expert.reset()
    for _ in range(TASKS[task].horizon):
        if expert.decision_label == label:
            assert expert.at_decision_point
            snapshot = DecisionSnapshot(obs, info["instruction"], info["milestone"], expert.act())
            env.close()
            return snapshot
        obs, _, terminated, truncated, info = env.step(expert.act())
        assert not (terminated or truncated), f"{task}: episode ended before {label!r}"
    raise AssertionError(f"{task}: never reached decision point {label!r}")


# (task, (hidden, decision) of history A, (hidden, decision) of history B, what differs)
WITNESSES = [
    ("PutBackBlock", (0, "carrying back"), (3, "carrying back"), "which mat it came from"),
    ("PutBackBlock", (1, "before press"), (1, "after press"), "whether the button was pressed"),
    ("RearrangeBlocks", (0, "after press"), (1, "after press"), "which block started on a mat"),
    ("RearrangeBlocks", (0, "before press"), (0, "after press"), "whether it was pressed"),
    ("SwapBlocks", (1, "start"), (0, "after move 1"), "start layout = another seed's middle"),
    ("SwapBlocks", (2, "start"), (2, "after move 3"), "the end looks like the start"),
    ("ObserveAndPick", (0, "cue hidden"), (3, "cue hidden"), "the colour the screen showed"),
    ("SwapT", (1, "holding blue T"), (13, "holding blue T"), "the red T's original yaw"),
    ("SwapT", (4, "holding red T"), (7, "holding red T"), "the blue T's original yaw"),
    ("LiftThreeTimes", (1, "after lift 2"), (1, "done lifting"), "how many lifts were done"),
    ("CuedMatching", (0, "cue over"), (2, "cue over"), "which object the hand lifted"),
    ("Checkout", (0, "before scan"), (0, "after scan"), "whether the scan happened"),
]


@pytest.mark.parametrize(
    ("task", "history_a", "history_b", "aliased"),
    WITNESSES,
    ids=[f"{w[0]}: {w[3]}" for w in WITNESSES],
)
def test_aliasing_witness(task, history_a, history_b, aliased):
    seed = 3
    a = run_to_decision(task, seed, *history_a)
    b = run_to_decision(task, seed, *history_b)

    main_a = a.observation["images"]["main"].astype(int)
    main_b = b.observation["images"]["main"].astype(int)
    differing = int((np.abs(main_a - main_b).max(axis=-1) > 0).sum())
    assert differing <= MAX_DIFFERING_PIXELS, f"{differing} main-camera pixels differ"
    np.testing.assert_allclose(a.observation["state"], b.observation["state"], atol=STATE_TOLERANCE)
    assert a.instruction == b.instruction

    position_gap = float(np.linalg.norm(a.action[:3] - b.action[:3]))
    yaw_gap = abs(float(a.action[3] - b.action[3]))
    grip_flips = (a.action[4] > 0.5) != (b.action[4] > 0.5)
    assert position_gap > MIN_POSITION_GAP or yaw_gap > MIN_YAW_GAP or grip_flips, (
        f"next actions do not differ: {a.action} vs {b.action}"
    )


def test_every_task_has_a_witness():
    assert {w[0] for w in WITNESSES} == set(TASKS)
