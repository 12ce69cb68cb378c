"""Memoryless motions: every call works out from the present alone where a motion has got to.

The scripted expert remembers which segment of its program it is in. A policy without memory
cannot, so the present-only expert moves so that the present tells its motions apart:

- the finger gap says what an empty hand is doing: nearly closed on the way to press a button,
  part open (6.9 cm) on the way to pick something up, wide open (9 cm) on the way back home;
- a four-fold symmetric object is lifted at gripper yaw 0 and lowered a quarter turn later
  (`LOWER_YAW`), so lifting and lowering it in the same column look different, while the
  object, which looks the same at either yaw, leaves no trace of it in the scene;
- every trip runs in straight lines between home, column tops and resting poses, so the line
  the gripper is on says where it is heading.

Without noise the gripper lands exactly on its waypoints; the tolerances only absorb the
float32 rounding of actions. A present that fits none of these motions raises `LostTrack`.

Where the present fits several histories that need different actions, a policy returns a
`Decision` instead of an action, and the expert running it draws one of its branches.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from taskanchor_sim import gripper, props
from taskanchor_sim.experts.present_only_view import PresentView
from taskanchor_sim.experts.program import step_towards
from taskanchor_sim.experts.targets import APPROACH_Z, BUTTON_PRESS_Z, PLACE_CLEARANCE
from taskanchor_sim.poses import wrap_angle

HOME = gripper.HOME
PICK_GRIP = 0.3  # fingers 6.9 cm apart: on the way to pick up
WIDE = 0.0  # fingers 9 cm apart: travelling back home
CLOSED = 1.0
PRESSING_GAP = 0.055  # an empty hand narrower than this closes for a press (5 cm, then 2 cm)
WIDE_GAP = 0.075  # wider is wide open (8.2 cm one step after letting go of a T); the pick gap
# lies between, and so does the first step of opening after a press, in the button's column
LOWER_YAW = math.pi / 2
YAW_TOLERANCE = 0.05  # radians: a gripper yaw "is" 0 or LOWER_YAW
COLUMN = 0.003  # metres: the gripper is in the vertical column above a point
ON_LANE = 0.001  # metres: the gripper is on a straight line between two waypoints
SAME_POSE = 1e-5  # metres and radians: the gripper is at a waypoint
AT_GRASP = 0.0015  # metres: at a resting object's grasp pose (its release pose is 3 mm higher)


class LostTrack(RuntimeError):
    """The present fits none of the present-only expert's motions (was the gripper pushed?)."""


@dataclass(frozen=True)
class Branch:
    """One way on from an aliased moment, with the probability of taking it."""

    name: str
    weight: float
    action: np.ndarray


@dataclass(frozen=True)
class Decision:
    """An aliased moment: the present fits histories that need different actions.

    `wait` marks a choice of when rather than which: between replanning frames the expert
    keeps doing `wait`; on a replanning frame it draws among `branches` (one may be waiting).
    """

    label: str
    branches: tuple[Branch, ...]
    wait: np.ndarray | None = None


Plan = np.ndarray | Decision
PresentPolicy = Callable[[PresentView], Plan]


# --- where the gripper is ---------------------------------------------------------------------


def at(view: PresentView, target: Sequence[float]) -> bool:
    return bool(np.abs(view.pose - np.asarray(target, dtype=float)).max() <= SAME_POSE)


def in_column(view: PresentView, xy: np.ndarray) -> bool:
    return float(np.linalg.norm(view.pose[:2] - xy)) <= COLUMN


def yaw_is(view: PresentView, yaw: float) -> bool:
    return abs(wrap_angle(view.pose[3] - yaw)) <= YAW_TOLERANCE


def column_top(xy: np.ndarray, z: float, yaw: float) -> np.ndarray:
    return np.array([xy[0], xy[1], z, yaw])


Lane = tuple[Sequence[float], Sequence[float]]  # a straight line from a waypoint to another


def lane_fraction(view: PresentView, lane: Lane) -> float:
    """How far along `lane` the gripper's position is: 0 at its start, 1 at its end."""
    a, b, p = (np.asarray(v, dtype=float)[:3] for v in (*lane, view.pose))
    length2 = float(np.dot(b - a, b - a))
    return float(np.dot(p - a, b - a)) / length2 if length2 > 0 else 0.0


def lane_offset(view: PresentView, lane: Lane) -> float:
    """Distance from the gripper to `lane` (infinite beyond its ends)."""
    fraction = lane_fraction(view, lane)
    if not 0.0 <= fraction <= 1.0:
        return math.inf
    a, b = (np.asarray(v, dtype=float)[:3] for v in lane)
    return float(np.linalg.norm(a + fraction * (b - a) - view.pose[:3]))


def nearest_lane(view: PresentView, lanes: Sequence[Lane]) -> int:
    """Index of the lane the gripper is on; lanes may pass within millimetres of each other
    near a shared waypoint, so the nearest one counts."""
    offsets = [lane_offset(view, lane) for lane in lanes]
    best = int(np.argmin(offsets))
    if offsets[best] > ON_LANE:
        raise LostTrack(f"gripper at {view.pose} is on none of the lanes {lanes}")
    return best


# --- actions ------------------------------------------------------------------------------------


def move(view: PresentView, target: Sequence[float], grip: float) -> np.ndarray:
    """One constant-speed step towards `target` `[x, y, z, yaw]`, fingers at `grip`."""
    pose, _ = step_towards(view.pose, np.asarray(target, dtype=float))
    return np.append(pose, grip).astype(np.float32)


def hold(view: PresentView, grip: float = WIDE) -> np.ndarray:
    return move(view, view.pose, grip)


def lift(view: PresentView, z: float) -> np.ndarray:
    """Straight up (holding) to height `z`."""
    x, y, _, yaw = view.pose
    return move(view, (x, y, z, yaw), CLOSED)


def carry(view: PresentView, target: Sequence[float]) -> np.ndarray:
    return move(view, target, CLOSED)


def lower(view: PresentView, body: str, xy: np.ndarray, yaw: float) -> np.ndarray:
    """Set the held `body` down at `xy` with the gripper at `yaw`; let go once there."""
    release = column_top(xy, view.rest_height(body) + PLACE_CLEARANCE, yaw)
    return move(view, release, WIDE if at(view, release) else CLOSED)


def grasp_pose(view: PresentView, body: str) -> np.ndarray:
    """`body`'s grasp pose: at its origin, among its symmetric grasp yaws the one nearest 0."""
    step = 2 * math.pi / view.symmetry(body)
    yaw = view.yaw(body)
    grasp_yaw = wrap_angle(yaw - step * round(yaw / step)) if view.symmetry(body) > 1 else yaw
    return np.array([*view.position(body), grasp_yaw])


def pick(view: PresentView, body: str) -> np.ndarray:
    """Above `body`, down to it, fingers at the pick gap (closing is `empty_hand`'s first rule)."""
    grasp = grasp_pose(view, body)
    if in_column(view, grasp[:2]) and view.pose[2] <= APPROACH_Z + SAME_POSE:
        return move(view, grasp, PICK_GRIP)
    return move(view, column_top(grasp[:2], APPROACH_Z, grasp[3]), PICK_GRIP)


def picking(view: PresentView, bodies: Sequence[str]) -> str:
    """Which of `bodies` the pick under way is for: the one whose column the gripper is in, or
    whose line from home it is on (every pick starts at home)."""
    tops = []
    for body in bodies:
        grasp = grasp_pose(view, body)
        if in_column(view, grasp[:2]) and view.pose[2] <= APPROACH_Z + SAME_POSE:
            return body
        tops.append(column_top(grasp[:2], APPROACH_Z, grasp[3]))
    return bodies[nearest_lane(view, [(HOME, top) for top in tops])]


def press(view: PresentView, button: str) -> np.ndarray:
    """Over the button with closed fingers, push until the cap registers, rise opening wide.

    The way up is told from the way down by the fingers: they start opening with the press.
    """
    xy = view.xy(button)
    above = column_top(xy, APPROACH_Z, 0.0)
    if in_column(view, xy) and view.pose[2] <= APPROACH_Z + SAME_POSE:
        if view.button_depth(button) > props.PRESS_ON or view.opening >= PRESSING_GAP:
            return move(view, above, WIDE)
        return move(view, column_top(xy, BUTTON_PRESS_Z, 0.0), CLOSED)
    return move(view, above, CLOSED)


def empty_hand(
    view: PresentView,
    bodies: Sequence[str],
    button: str | None,
    pick_target: Callable[[PresentView], str],
    at_home: PresentPolicy,
) -> Plan:
    """The empty-handed motions every task shares, told apart by the finger gap.

    At a resting object's grasp pose: close. Fingers (nearly) closed: pressing `button`.
    Part open: picking up `pick_target(view)`. Wide open: rise out of a column, go home, and
    at home do what `at_home(view)` says.
    """
    for body in bodies:
        grasp = grasp_pose(view, body)
        offset = np.abs(view.pose - grasp)
        if offset[:3].max() <= AT_GRASP and offset[3] <= YAW_TOLERANCE:
            return move(view, grasp, CLOSED)
    if button is not None and (
        view.opening < PRESSING_GAP
        or (
            view.opening < WIDE_GAP
            and in_column(view, view.xy(button))
            and view.pose[2] <= APPROACH_Z + SAME_POSE
        )
    ):
        return press(view, button)
    if view.opening < WIDE_GAP:
        return pick(view, pick_target(view))
    if view.pose[2] < APPROACH_Z - SAME_POSE:
        x, y, _, yaw = view.pose
        return move(view, (x, y, APPROACH_Z, yaw), WIDE)
    if at(view, HOME):
        return at_home(view)
    return move(view, HOME, WIDE)
