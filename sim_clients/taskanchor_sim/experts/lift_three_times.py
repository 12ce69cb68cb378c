"""Expert for LiftThreeTimes: three lift-and-return cycles from home, then rest at home.

With `misses > 0` the expert also makes misses on purpose: before each lift, with probability
`misses` (drawn from `seed`), it first makes a blind lift, which descends beside the block
across the jaw, closes on nothing, rises to the lift's height, opens and goes home; then it
lifts for real. The block never leaves its pad in a blind lift, so the lift count is unchanged.
"""

from __future__ import annotations

import numpy as np

from taskanchor_sim.env import TaskEnv
from taskanchor_sim.experts import targets as tg
from taskanchor_sim.experts.motions import pick_up
from taskanchor_sim.experts.program import (
    CLOSED,
    OPEN,
    SPEED,
    PoseFn,
    ProgramBuilder,
    ScriptedExpert,
    Segment,
)
from taskanchor_sim.tasks.lift_three_times import LIFTS

LIFT_Z = 0.17  # TCP height at the top of a lift: the block rises 14.5 cm
# Lifts rise at half the expert's speed, so that the block is up for about 8 control steps
# instead of 5 and a policy's memory, a frame every 4 steps, sees each of its own lifts
LIFT_SPEED = SPEED / 2
# How far beside the block's centre a blind lift descends, across the jaw (metres): the 2.4 cm
# deep finger pads pass 0.8-2.3 cm clear of the 5 cm block, close enough to look like a grasp
# that missed
BLIND_OFFSET = (0.045, 0.06)
_MISS_STREAM = 11  # separates the misses' draws from the episode's own seed streams


class LiftThreeTimesExpert(ScriptedExpert):
    """misses: the probability that a lift is led by a blind lift; seed: seeds those draws."""

    def __init__(self, env: TaskEnv, misses: float = 0.0, seed: int = 0) -> None:
        if not 0.0 <= misses <= 1.0:
            raise ValueError(f"misses must lie in [0, 1], got {misses}")
        super().__init__(env)
        self.misses = misses
        self.seed = seed

    def program(self) -> list[Segment]:
        pad = tg.marker(f"pad{self.env.hidden}")
        draws = np.random.default_rng([self.seed, _MISS_STREAM])  # the same misses every reset
        b = ProgramBuilder()
        b.decision("before lift 1")
        for lift in range(1, LIFTS + 1):
            if self.misses > 0 and draws.random() < self.misses:
                side = draws.choice([-1.0, 1.0])
                blind_lift(b, side * draws.uniform(*BLIND_OFFSET))
            pick_up(b, "block", carry_z=LIFT_Z, lift_speed=LIFT_SPEED)
            b.carry("block", tg.set_down("block", pad))
            b.release()
            b.move(tg.lift_to(tg.APPROACH_Z), OPEN)
            b.home()
            b.decision(f"after lift {lift}" if lift < LIFTS else "done lifting")
        b.wait(lambda env: False)  # rest at home until the episode ends in success
        return b.segments


def blind_lift(b: ProgramBuilder, across: float) -> ProgramBuilder:
    """A lift that misses: descend `across` metres beside the block, close on nothing while
    rising to the lift's height, open, go home."""
    b.move(_beside(tg.at_object("block", z=tg.APPROACH_Z), across), OPEN)
    b.move(_beside(tg.at_object("block"), across), OPEN)
    b.move(tg.lift_to(LIFT_Z), CLOSED, speed=LIFT_SPEED)
    b.release()
    return b.home()


def _beside(at: PoseFn, across: float) -> PoseFn:
    """`at` moved `across` metres along its own local y axis (across the jaw)."""

    def pose(env: TaskEnv) -> np.ndarray:
        target = at(env).copy()
        yaw = target[3]
        target[:2] += across * np.array([-np.sin(yaw), np.cos(yaw)])
        return target

    return pose
