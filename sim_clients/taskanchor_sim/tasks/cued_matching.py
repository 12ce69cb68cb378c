"""CuedMatching (real robot: human-cued matching).

Three cue objects stand at the back of the table: a red cube, a green cylinder and a blue tall
box. At the start a scripted hand comes in, lifts one of them (the hidden variable), holds it
up for two seconds, puts it back exactly where it was and leaves; the gripper must hold still
until `HOLD_STEPS`. Then fetch the matching object from the front row (same three, same order)
and put it on the tray. Once the hand has gone the scene is the same whatever it lifted.

The hold lasts until at least one executed chunk (10 steps at 20/10/10, 30 at 30/30/30) after
the last replanning frame on which the hand is still over the lifted object, so no policy can
plan, from a frame that shows the cue, an open-loop chunk that moves once the hold ends.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from taskanchor_sim import gripper, props
from taskanchor_sim.env import TaskEnv
from taskanchor_sim.layout import OBJECT_KEEP_OUT, QUARTER_TURN, RANGE, Layout, Spot
from taskanchor_sim.scene import Body, Geom
from taskanchor_sim.tasks.spec import TaskSpec

SPEC = TaskSpec(
    name="CuedMatching",
    horizon=300,
    stage_names=("cue over", "correct grasp", "on tray", "released"),
    instruction=(
        "hold still while the hand shows an object, then put the matching object on the tray"
    ),
    num_hidden=3,
    hidden_doc="index of the object the hand lifts (0 red cube, 1 green cylinder, 2 blue box)",
)

ROW_X = (-0.13, 0.0, 0.13)  # centres of the ranges; the x ranges keep the order in each row
CUE_Y = 0.22
PICK_Y = 0.06
TRAY = (0.18, -0.05)
TRAY_HALF = 0.06
SHELF_HALF = (0.2, 0.045)
SKIN = (0.93, 0.74, 0.60, 1.0)
HAND_REST = (0.0, 0.62, 0.62)  # behind and above the table, outside the main camera's view
HAND_HOVER_Z = 0.24
CUE_LIFT = 0.14
# The hand's script, in control steps: (steps, waypoint, carries the cue object).
HAND_SCRIPT = (
    (7, "hover", False),
    (3, "grasp", False),
    (4, "lifted", True),
    (20, "lifted", True),
    (4, "grasp", True),
    (3, "hover", False),
    (7, "rest", False),
)
# The script takes 48 steps; the last replanning frame that still shows the hand is 40 when
# replanning every 10 steps and 30 when every 30, one executed chunk or more before the end.
HOLD_STEPS = 60
HOLD_STILL = 0.03  # metres of drift allowed in the hold, as in ObserveAndPick
ON_TRAY = 0.045


def _shapes(prefix: str, kind: Literal["free", "mocap"]) -> tuple[Body, ...]:
    """The three objects, free (to be fetched) or mocap (the cue row the hand lifts)."""
    bodies = (
        props.block(f"{prefix}0", props.RED),
        props.cylinder(f"{prefix}1", props.GREEN),
        props.tall_box(f"{prefix}2", props.BLUE),
    )
    if kind == "free":
        return bodies
    return tuple(
        Body(
            name=b.name,
            pos=b.pos,
            kind="mocap",
            geoms=tuple(
                Geom(g.kind, g.size, g.rgba, g.pos, g.yaw, contact="none") for g in b.geoms
            ),
        )
        for b in bodies
    )


def _hand() -> Body:
    return Body(
        name="hand",
        pos=HAND_REST,
        kind="mocap",
        geoms=(
            Geom("box", (0.05, 0.045, 0.014), SKIN, contact="none"),
            Geom("capsule", (0.028, 0.11), SKIN, pos=(0.0, 0.1, 0.09), contact="none"),
            Geom("box", (0.012, 0.03, 0.01), SKIN, pos=(-0.06, -0.02, -0.01), contact="none"),
        ),
    )


class CuedMatchingEnv(TaskEnv):
    task = SPEC
    spots = (
        *(
            Spot(f"cue{i}", (x, CUE_Y), RANGE, OBJECT_KEEP_OUT, QUARTER_TURN)
            for i, x in enumerate(ROW_X)
        ),
        *(
            Spot(f"object{i}", (x, PICK_Y), RANGE, OBJECT_KEEP_OUT, QUARTER_TURN)
            for i, x in enumerate(ROW_X)
        ),
        Spot("tray", TRAY, RANGE, (TRAY_HALF + 0.005, TRAY_HALF + 0.005)),
    )

    def draw_layout(self, rng: np.random.Generator) -> Layout:
        layout = super().draw_layout(rng)
        # The shelf is only a dark strip under the cue row: it follows the row.
        cues = np.array([layout[f"cue{i}"][:2] for i in range(len(ROW_X))])
        layout["shelf"] = np.array([*cues.mean(axis=0), 0.0])
        return layout

    def build_bodies(self) -> tuple[Body, ...]:
        shelf = Body(
            name="shelf",
            pos=(0.0, CUE_Y, props.PAD_THICKNESS),
            geoms=(Geom("box", (*SHELF_HALF, props.PAD_THICKNESS), props.MAT, contact="none"),),
        )
        return (
            shelf,
            props.tray("tray", TRAY, TRAY_HALF, props.PAD),
            *_shapes("cue", "mocap"),
            *_shapes("object", "free"),
            _hand(),
        )

    def setup_episode(self, hidden: int) -> None:
        self._cue_rest = []
        for i in range(len(ROW_X)):
            self.place_drawn(f"object{i}")
            cue = self.layout[f"cue{i}"]
            rest = np.array([cue[0], cue[1], self.model.body(f"cue{i}").pos[2]])
            self._cue_rest.append(rest)
            self.place_mocap(f"cue{i}", rest, float(cue[2]))
        self._hand_path, self._cue_path = self._script(hidden)
        self.place_mocap("hand", self._hand_path[0])

    def _script(self, hidden: int) -> tuple[np.ndarray, np.ndarray]:
        """Positions of the hand and of the lifted cue object for every observation index."""
        cue = self._cue_rest[hidden]
        grasp = np.array([cue[0], cue[1], 2 * cue[2] + 0.014])  # palm resting on its top
        points = {
            "rest": np.asarray(HAND_REST),
            "hover": np.array([cue[0], cue[1], HAND_HOVER_Z]),
            "grasp": grasp,
            "lifted": grasp + np.array([0.0, 0.0, CUE_LIFT]),
        }
        hand, carried = [points["rest"]], [cue]
        for steps, name, carrying in HAND_SCRIPT:
            start = hand[-1]
            for k in range(1, steps + 1):
                # The last step lands exactly on the waypoint, so the object returns exactly.
                hand.append(
                    points[name] if k == steps else start + (points[name] - start) * k / steps
                )
                carried.append(cue + (hand[-1] - grasp) if carrying else cue)
        return np.array(hand), np.array(carried)

    @property
    def target(self) -> str:
        return f"object{self.hidden}"

    @property
    def cue_over(self) -> bool:
        """The hold is over: the gripper may move."""
        return self.t >= HOLD_STEPS

    def before_physics(self) -> None:
        t = self.t + 1  # the observation after this step
        if t < len(self._hand_path):
            self.place_mocap("hand", self._hand_path[t])
            cue = f"cue{self.hidden}"
            self.place_mocap(cue, self._cue_path[t], float(self.layout[cue][2]))

    def update_progress(self) -> str | None:
        drift = float(np.linalg.norm(self.gripper.pose[:3] - gripper.HOME[:3]))
        if self.t <= HOLD_STEPS and drift > HOLD_STILL:
            return "moved while the hand was showing the cue"
        held = self.gripper.held
        if held is not None and held != self.target:
            return "grasped an object that does not match the cue"
        return None

    def stage_done(self, index: int) -> bool:
        tray = self.body_pos("tray")[:2]
        if index == 0:
            return self.cue_over
        if index == 1:
            return self.gripper.held == self.target
        if index == 2:
            xy = self.body_pos(self.target)[:2]
            return self.gripper.held == self.target and np.abs(xy - tray).max() < ON_TRAY
        return self.resting_on(self.target, tray, ON_TRAY)

    def goal_reached(self) -> bool:
        return self.resting_on(self.target, self.body_pos("tray")[:2], ON_TRAY)
