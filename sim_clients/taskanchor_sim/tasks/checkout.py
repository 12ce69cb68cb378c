"""Checkout (real robot: chip-bag checkout).

Pick up the yellow box, turn it so its barcode faces the scanner, hover in front of the
scanner, move in and hold the barcode at the reader until it reads it (the lamp on top flashes
green for two seconds; moving during the flash aborts the read and fails), back out to the
hover pose, then drop the box in the bin. The lamp is dark before and after the flash, so
hovering with the box before and after the scan looks the same; so does holding the box at the
reader just before the read and just after the flash. Scanning twice fails (after the flash the
reader reads again if the barcode stays in front of it for another `DWELL` steps), and so does
putting the box in the bin unscanned. The hidden variable is only the face the barcode starts
on (visible at the start); what must be remembered is whether the scan happened.
"""

from __future__ import annotations

import math

import numpy as np

from taskanchor_sim import props
from taskanchor_sim.env import TaskEnv
from taskanchor_sim.events import Streak
from taskanchor_sim.layout import OBJECT_KEEP_OUT, RANGE, Spot
from taskanchor_sim.poses import yaw_distance
from taskanchor_sim.scene import Body, Geom
from taskanchor_sim.tasks.spec import TaskSpec

SPEC = TaskSpec(
    name="Checkout",
    horizon=400,
    stage_names=("grasp", "reorient barcode", "scanned", "over bin", "released"),
    instruction=(
        "pick up the box, hold its barcode to the scanner until the lamp flashes, "
        "then drop the box in the bin"
    ),
    num_hidden=3,
    hidden_doc="face the barcode starts on: 0 back, 1 left, 2 front (visible at the start)",
)

START_YAWS = (math.pi / 2, math.pi, -math.pi / 2)  # box yaw; the barcode is on local +x
START_YAW_JITTER = 0.3  # radians either way: the face the barcode is on stays unambiguous
BOX_START = (-0.07, 0.15)  # centre of the box's range
SCANNER = (0.20, 0.05)  # centre of the scanner's range
SCANNER_KEEP_OUT = (0.10, 0.08)  # the scanner and the reader in front of it
# Relative to the scanner: the box centre when its barcode is 3 cm from the window, and the
# hover pose in front of it.
SCAN_POINT = (-0.085, 0.0, 0.08)
HOVER = (-0.21, 0.0, 0.13)
BIN = (-0.18, 0.0)  # centre of the bin's range
BIN_HALF = 0.07
SCAN_REACH = 0.03  # how close to the scan point the box must be
BARCODE_TOLERANCE = math.radians(20.0)
# Control steps held steadily at the reader before it reads the barcode, the first time and
# again after the flash (which fails). Not shorter than the 10 steps a 20/10/10 policy executes
# open-loop: a chunk planned on the last lit frame can then always hold until the lamp is dark.
DWELL = 10
# Stillness, from the expert's own motion at the reader (docs/benchmark-rules.md): held still
# the box moves at most 1.7e-6 m per step, moving it at least 14.6 mm.
STEADY = 0.002  # metres per control step under which the box counts as held steadily
FLASH = 20  # control steps the lamp stays green
FLASH_STILL = 0.01  # metres the box may move during the flash
LAMP_OFF = props.NEUTRAL
LAMP_ON = (0.1, 1.0, 0.2, 1.0)
LIFT_HEIGHT = 0.03
IN_BIN = 0.045


def _box() -> Body:
    """A 5 cm yellow box with a black-on-white barcode on its local +x face."""
    half = 0.025
    stripes = tuple(
        Geom(
            "box", (0.0008, 0.0025, 0.013), props.DARK, pos=(half + 0.0016, y, 0.0), contact="none"
        )
        for y in (-0.012, -0.004, 0.004, 0.012)
    )
    return Body(
        name="box",
        pos=(0.0, 0.0, half),
        kind="free",
        geoms=(
            Geom("box", (half, half, half), props.YELLOW, name="box"),
            Geom(
                "box",
                (0.0008, 0.019, 0.016),
                props.PAD,
                pos=(half + 0.0008, 0.0, 0.0),
                contact="none",
            ),
            *stripes,
        ),
        grasp=props.Grasp(width=2 * half, depth=2 * half, height=2 * half, symmetry=4),
    )


def _scanner() -> Body:
    return Body(
        name="scanner",
        pos=(SCANNER[0], SCANNER[1], 0.0),
        geoms=(
            Geom("box", (0.03, 0.07, 0.075), props.MAT, pos=(0.0, 0.0, 0.075), contact="static"),
            Geom(
                "box",
                (0.002, 0.05, 0.035),
                (0.05, 0.08, 0.2, 1.0),
                pos=(-0.031, 0.0, 0.08),
                contact="none",
            ),
            Geom(
                "box",
                (0.06, 0.085, 0.012),
                LAMP_OFF,
                pos=(0.01, 0.0, 0.162),
                contact="none",
                name="lamp",
            ),
        ),
    )


class CheckoutEnv(TaskEnv):
    task = SPEC
    spots = (
        Spot("scanner", SCANNER, RANGE, SCANNER_KEEP_OUT),
        Spot("box", BOX_START, RANGE, OBJECT_KEEP_OUT, (-START_YAW_JITTER, START_YAW_JITTER)),
        Spot("bin", BIN, RANGE, (BIN_HALF + 0.01, BIN_HALF + 0.01)),
    )

    def build_bodies(self) -> tuple[Body, ...]:
        return (_scanner(), props.bin_box("bin", BIN, BIN_HALF), _box())

    def setup_episode(self, hidden: int) -> None:
        box = self.layout["box"]
        self.place_free("box", box[:2], START_YAWS[hidden] + float(box[2]))
        self.scans = 0
        self._dwell = Streak()
        self._flash_left = 0
        self._flash_anchor = np.zeros(3)
        self._last_box = self.body_pos("box")

    @property
    def flashing(self) -> bool:
        return self._flash_left > 0

    def scan_point(self) -> np.ndarray:
        return self._near_scanner(SCAN_POINT)

    def hover_point(self) -> np.ndarray:
        return self._near_scanner(HOVER)

    def _near_scanner(self, offset: tuple[float, float, float]) -> np.ndarray:
        return np.append(self.body_pos("scanner")[:2], 0.0) + np.asarray(offset)

    def barcode_facing_scanner(self) -> bool:
        return yaw_distance(self.body_yaw("box"), 0.0) < BARCODE_TOLERANCE

    def _at_reader(self, moved: float) -> bool:
        near = float(np.linalg.norm(self.body_pos("box") - self.scan_point())) < SCAN_REACH
        steady = moved < STEADY
        return self.gripper.held == "box" and near and steady and self.barcode_facing_scanner()

    def in_bin(self) -> bool:
        return self.resting_on("box", self.body_pos("bin")[:2], IN_BIN)

    def update_progress(self) -> str | None:
        box = self.body_pos("box")
        moved = float(np.linalg.norm(box - self._last_box))
        self._last_box = box
        if self.flashing:
            if float(np.linalg.norm(self.body_pos("box") - self._flash_anchor)) > FLASH_STILL:
                return "moved the box while the scanner was reading"
            self._flash_left -= 1
            if not self.flashing:
                self.set_rgba("lamp", LAMP_OFF)
        elif self._dwell.update(self._at_reader(moved)) >= DWELL:
            if self.scans >= 1:
                return "scanned the box twice"
            self.scans += 1
            self._dwell.reset()
            self._flash_left = FLASH
            self._flash_anchor = self.body_pos("box")
            self.set_rgba("lamp", LAMP_ON)
        if self.scans == 0 and self.in_bin():
            return "put the box in the bin before scanning it"
        return None

    def stage_done(self, index: int) -> bool:
        held = self.gripper.held == "box"
        if index == 0:
            return held and self.lifted("box", LIFT_HEIGHT)
        if index == 1:
            return held and self.barcode_facing_scanner()
        if index == 2:
            return self.scans == 1
        if index == 3:
            xy = self.body_pos("box")[:2] - self.body_pos("bin")[:2]
            return held and np.abs(xy).max() < IN_BIN
        return self.in_bin()

    def goal_reached(self) -> bool:
        return self.scans == 1 and self.in_bin()
