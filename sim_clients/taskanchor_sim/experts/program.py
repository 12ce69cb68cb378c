"""Scripted experts as programs of segments, executed closed-loop on the true simulator state.

A program is a list of segments (move, grasp, release, wait, decision point). Every call to
`act()` first skips the segments that are already done, judged from the simulator's state, and
then steps towards the current segment's target at constant speed. Targets are recomputed from
the true state each call, so if the executed action was perturbed (DART-style noise) the next
action corrects it. A carrying move whose object is no longer held sends the program back to
the start of that pick, and a grasp that does not close within a few steps re-approaches.

Motion is piecewise linear in `[x, y, z, yaw]`: each step covers `SPEED` metres (or `TURN_RATE`
radians when turning dominates), and the final step lands exactly on the waypoint, so every
visit to `HOME` ends on the identical pose.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from taskanchor_sim import gripper
from taskanchor_sim.env import TaskEnv

SPEED = 0.04  # metres per control step (the env's clamp is 0.05)
TURN_RATE = 0.25  # radians per control step (the env's clamp is 0.3)
ARRIVE_POS = 0.01  # a waypoint is reached within this (only matters under action noise)
ARRIVE_YAW = 0.1
GRASP_PATIENCE = 6  # steps of closing before a grasp counts as missed
OPEN = 0.0
CLOSED = 1.0

PoseFn = Callable[[TaskEnv], np.ndarray]
Condition = Callable[[TaskEnv], bool]


@dataclass
class Move:
    """Go to `to(env)` with the fingers at `grip`; `carrying` names the object that must stay held.

    With `until`, the move is finished when `until(env)` holds instead of on arrival (pushing a
    button until it registers, whatever the noise did to the last step).
    """

    to: PoseFn
    grip: float
    carrying: str | None = None
    restart: int = 0
    until: Condition | None = None
    speed: float = SPEED  # metres per control step
    commanded_arrival: bool = field(default=False, repr=False)


@dataclass
class Grasp:
    """Close on `body` at the current pose; re-approach from `restart` if it does not catch."""

    body: str
    restart: int = 0
    steps: int = field(default=0, repr=False)


@dataclass
class Release:
    """Open the fingers in place until the object is free and the fingers are clear."""


@dataclass
class Wait:
    """Hold the current pose and grip until `until(env)`."""

    until: Condition
    grip: float = OPEN


@dataclass
class Decision:
    """A marker: the gripper is at its decision pose and what comes next depends on the past.

    The decision pose is `HOME` except where the task's aliasing lives elsewhere (Checkout
    hovers in front of the scanner with the box).
    """

    label: str
    at: PoseFn


Segment = Move | Grasp | Release | Wait | Decision


class ProgramBuilder:
    """Composes the common motions (pick, place, press, go home) into a segment list."""

    def __init__(self) -> None:
        self.segments: list[Segment] = []
        self._pick_start = 0

    def move(
        self,
        to: PoseFn,
        grip: float,
        carrying: str | None = None,
        until: Condition | None = None,
        speed: float = SPEED,
    ) -> ProgramBuilder:
        self.segments.append(
            Move(to, grip, carrying, restart=self._pick_start, until=until, speed=speed)
        )
        return self

    def pick(
        self, body: str, approach: PoseFn, at: PoseFn, lift: PoseFn, lift_speed: float = SPEED
    ) -> ProgramBuilder:
        """Move above `body`, descend, close on it and lift it to `lift(env)`."""
        self._pick_start = len(self.segments)
        self.move(approach, OPEN)
        self.move(at, OPEN)
        self.segments.append(Grasp(body, restart=self._pick_start))
        self.move(lift, CLOSED, carrying=body, speed=lift_speed)
        return self

    def carry(self, body: str, to: PoseFn) -> ProgramBuilder:
        return self.move(to, CLOSED, carrying=body)

    def release(self) -> ProgramBuilder:
        self.segments.append(Release())
        return self

    def wait(self, until: Condition, grip: float = OPEN) -> ProgramBuilder:
        self.segments.append(Wait(until, grip))
        return self

    def home(self, grip: float = OPEN, carrying: str | None = None) -> ProgramBuilder:
        return self.move(lambda env: gripper.HOME, grip, carrying)

    def decision(self, label: str, at: PoseFn | None = None) -> ProgramBuilder:
        self.segments.append(Decision(label, at or (lambda env: gripper.HOME)))
        return self


class ScriptedExpert:
    """Runs a task's program closed-loop. Subclasses implement `program()`."""

    def __init__(self, env: TaskEnv) -> None:
        self.env: TaskEnv = env
        self._segments: list[Segment] = []
        self._index = 0
        self._hold = gripper.HOME.copy()
        self._grip = OPEN

    def program(self) -> list[Segment]:
        raise NotImplementedError

    def reset(self) -> None:
        """Plan for the episode the environment was just reset to."""
        self._segments = self.program()
        self._index = 0
        self._hold = self.env.gripper.pose
        self._grip = OPEN
        self._enter()

    @property
    def done(self) -> bool:
        return self._index >= len(self._segments)

    @property
    def holding_still(self) -> bool:
        """Whether the last action held still on purpose (a cue, a scan, the final rest).

        Rollouts do not perturb these actions: stillness is what the task checks there.
        """
        return isinstance(self._current(), Wait) or self.done

    @property
    def at_decision_point(self) -> bool:
        """True when the gripper is at home and the next motion depends on the episode's past."""
        return self.decision_label is not None

    @property
    def decision_label(self) -> str | None:
        """Which decision point the expert is at (e.g. "after press"), or None."""
        self._advance()
        segment = self._current()
        if not isinstance(segment, Decision):
            return None
        if not _reached(self.env.gripper.pose, np.asarray(segment.at(self.env), dtype=float)):
            return None
        return segment.label

    def act(self) -> np.ndarray:
        """The next action `[x, y, z, yaw, grip]` (float32)."""
        self._advance()
        if isinstance(self._current(), Decision):
            self._index += 1
            self._enter()
            self._advance()
        segment = self._current()
        if isinstance(segment, Move):
            target = np.asarray(segment.to(self.env), dtype=float)
            pose, arrived = step_towards(self.env.gripper.pose, target, segment.speed)
            segment.commanded_arrival = segment.commanded_arrival or arrived
            self._grip = segment.grip
            if arrived:
                self._hold = target
            return _action(pose, segment.grip)
        if isinstance(segment, Grasp):
            segment.steps += 1
            self._grip = CLOSED
        elif isinstance(segment, Release):
            self._grip = OPEN
        elif isinstance(segment, Wait):
            self._grip = segment.grip
        pose, _ = step_towards(self.env.gripper.pose, self._hold)
        return _action(pose, self._grip)

    def _current(self) -> Segment | None:
        return self._segments[self._index] if not self.done else None

    def _advance(self) -> None:
        """Skip finished segments; jump back to a pick's start if its object was lost."""
        while not self.done:
            segment = self._segments[self._index]
            restart = self._restart_index(segment)
            if restart is not None:
                self._index = restart
                self._enter()
                continue
            if isinstance(segment, Decision) or not self._finished(segment):
                return
            self._index += 1
            self._enter()

    def _restart_index(self, segment: Segment) -> int | None:
        held = self.env.gripper.held
        if isinstance(segment, Move) and segment.carrying not in (None, held):
            return segment.restart
        missed = isinstance(segment, Grasp) and segment.steps > GRASP_PATIENCE
        if missed and held != segment.body:
            return segment.restart
        return None

    def _finished(self, segment: Segment) -> bool:
        env = self.env
        if isinstance(segment, Move):
            if segment.until is not None:
                return segment.until(env)
            target = np.asarray(segment.to(env), dtype=float)
            return segment.commanded_arrival and _reached(env.gripper.pose, target)
        if isinstance(segment, Grasp):
            return env.gripper.held == segment.body
        if isinstance(segment, Release):
            return env.gripper.held is None and env.gripper.opening > gripper.OPEN_GAP - 0.02
        if isinstance(segment, Wait):
            return segment.until(env)
        return False

    def _enter(self) -> None:
        """Reset the per-visit state of the segment the program just moved to."""
        segment = self._current()
        if isinstance(segment, Move):
            segment.commanded_arrival = False
        elif isinstance(segment, Grasp):
            segment.steps = 0


def _reached(pose: np.ndarray, target: np.ndarray) -> bool:
    return (
        float(np.linalg.norm(pose[:3] - target[:3])) <= ARRIVE_POS
        and abs(pose[3] - target[3]) <= ARRIVE_YAW
    )


def step_towards(
    pose: np.ndarray, target: np.ndarray, speed: float = SPEED
) -> tuple[np.ndarray, bool]:
    """One constant-speed step along the straight line to `target`; True if it lands on it."""
    delta = target - pose
    distance = float(np.linalg.norm(delta[:3]))
    turn = abs(float(delta[3]))
    fraction = min(
        speed / distance if distance > 0 else np.inf,
        TURN_RATE / turn if turn > 0 else np.inf,
    )
    if fraction >= 1.0:
        return target.copy(), True
    return pose + fraction * delta, False


def _action(pose: np.ndarray, grip: float) -> np.ndarray:
    return np.append(pose, grip).astype(np.float32)
