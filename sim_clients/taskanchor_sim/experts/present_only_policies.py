"""The eight present-only policies: the scripted experts' skills, decided from the present alone.

Each policy is a function of a `PresentView` (what the cameras and the gripper state show now)
that returns the next action, or a `Decision` where the present fits several histories that
need different actions; there the expert running it draws a branch. Nothing is remembered
between calls. What each reads, and where it draws, with the probabilities that maximise
success (ANALYSIS.md); "per frame" choices are drawn on replanning frames only:

- PutBackBlock reads the block, the mats, the centre pad and the button cap. Home with the
  block on the centre pad (pressed yet?): press or pick it up, 1/2 each. Home holding the
  block (which mat did it start on?): one of the 4 mats.
- RearrangeBlocks reads the two identical blocks, the mats, the middle pad and the button cap.
  Home with both mats occupied (pressed yet? which block started on a mat?): press 1/2, else
  the block on mat 0 or on mat 1, 1/4 each.
- SwapBlocks reads which tray is empty. Home (every layout is some seed's start): press 1/4,
  else move the block on the next tray (cyclically) into the empty one, which always
  continues a valid swap.
- ObserveAndPick reads the screen colour and the candidates. Home with the screen grey, per
  frame: one of the 4 candidates (every grey replanning frame comes after the hold).
- SwapT reads both Ts and the parking pad; a T still in its own half of the table (red left,
  blue right) has not been moved. Once moved, where a T started is unknown: home holding the
  blue T, it goes to the centre of the red T's range at one of its 4 yaws; home holding the red
  T, to the centre of the blue T's range at one of 4.
- LiftThreeTimes reads the white pad and the block. Home, per frame: lift 1/2, else rest.
- CuedMatching reads whether the hand is in view, the front row and the tray. Home with the
  hand out of view, per frame: wait, or one of the 3 objects with probability `CUED_GO` / 3.
- Checkout reads the box and its barcode's yaw, the lamp colour, the scanner (hover and
  reader) and the bin. At the hover: to the reader `TO_READER`, else to the bin. At the reader
  with the lamp dark, per frame: stay `STAY_AT_READER`, else back off to the hover.

Two objects that look alike (RearrangeBlocks' blocks, SwapBlocks' blocks) are told apart only
by where they are; their names serve to address them, never to choose between them.
"""

from __future__ import annotations

import math

import numpy as np

from taskanchor_sim import props
from taskanchor_sim.experts.present_only_skills import (
    CLOSED,
    HOME,
    LOWER_YAW,
    ON_LANE,
    SAME_POSE,
    Branch,
    Decision,
    LostTrack,
    Plan,
    PresentPolicy,
    at,
    carry,
    column_top,
    empty_hand,
    hold,
    in_column,
    lane_fraction,
    lane_offset,
    lift,
    lower,
    nearest_lane,
    pick,
    picking,
    press,
    yaw_is,
)
from taskanchor_sim.experts.present_only_view import PresentView
from taskanchor_sim.experts.targets import CARRY_Z
from taskanchor_sim.poses import wrap_angle
from taskanchor_sim.tasks import checkout as checkout_task
from taskanchor_sim.tasks import cued_matching as cued_matching_task
from taskanchor_sim.tasks import lift_three_times as lift_three_times_task
from taskanchor_sim.tasks import observe_and_pick as observe_and_pick_task
from taskanchor_sim.tasks import put_back_block as put_back_block_task
from taskanchor_sim.tasks import rearrange_blocks as rearrange_blocks_task
from taskanchor_sim.tasks import swap_blocks as swap_blocks_task
from taskanchor_sim.tasks import swap_t as swap_t_task

PRESS_OR_PICK = 0.5  # q (1 - q), pressing exactly once over two look-alike visits, peaks at 1/2
SWAP_PRESS = 0.25  # (1 - r)^3 r, pressing at the fourth of four look-alike visits, peaks at 1/4
LIFT_PER_FRAME = 0.5  # two frames per visit: (1 - (1 - q)^2)^3 (1 - q)^2 peaks at q = 1/2
CUED_GO = 0.107  # frames 0 and 50 look like 60..270: (1 - g)^2 (1 - (1 - g)^22) peaks here
# Checkout: each retry takes one 10-step frame; within 400 steps these two maximise success
# (about 22 %; ANALYSIS.md), the infinite-horizon optimum being 1/4 as the stay tends to 0.
TO_READER = 0.91
STAY_AT_READER = 0.09
HIGH_CARRY_Z = 0.16  # RearrangeBlocks carries higher after the press: the two trips along the
# mat-middle line, one each way, then differ in height
LIFT_Z = 0.17  # the top of a lift (LiftThreeTimes, ObserveAndPick), as the scripted expert's


def put_back_block(view: PresentView) -> Plan:
    mats = [view.xy(f"mat{i}") for i in range(len(put_back_block_task.MATS))]
    centre = view.xy("centre")
    if view.held == "block":
        return _put_back_block_carrying(view, mats, centre)

    def at_home(view: PresentView) -> Plan:
        if any(view.resting_on("block", m, put_back_block_task.ON_TOLERANCE) for m in mats):
            return pick(view, "block")
        return Decision(
            "block on the centre pad",
            (
                Branch("press", PRESS_OR_PICK, press(view, "button")),
                Branch("pick up", 1 - PRESS_OR_PICK, pick(view, "block")),
            ),
        )

    return empty_hand(view, ("block",), "button", lambda view: "block", at_home)


def _put_back_block_carrying(view: PresentView, mats: list[np.ndarray], centre: np.ndarray) -> Plan:
    """Mat to centre at carry height; after the press, centre to home and home to a mat.

    Lifting and lowering share the centre's and the mats' columns; the yaw tells them apart.
    """
    if at(view, HOME):
        return Decision(
            "home holding the block",
            tuple(
                Branch(f"mat {i}", 1 / len(mats), carry(view, column_top(m, CARRY_Z, LOWER_YAW)))
                for i, m in enumerate(mats)
            ),
        )
    for xy in (centre, *mats):
        if in_column(view, xy):
            if yaw_is(view, LOWER_YAW):
                return lower(view, "block", xy, LOWER_YAW)
            if view.pose[2] < CARRY_Z - SAME_POSE:
                return lift(view, CARRY_Z)
            if xy is centre:
                return carry(view, HOME)
            return carry(view, column_top(centre, CARRY_Z, LOWER_YAW))
    if abs(view.pose[2] - CARRY_Z) <= SAME_POSE:
        return carry(view, column_top(centre, CARRY_Z, LOWER_YAW))
    if yaw_is(view, 0.0):
        return carry(view, HOME)
    tops = [column_top(m, CARRY_Z, LOWER_YAW) for m in mats]
    return carry(view, tops[nearest_lane(view, [(HOME, top) for top in tops])])


def rearrange_blocks(view: PresentView) -> Plan:
    mats = [view.xy("mat0"), view.xy("mat1")]
    middle = view.xy("middle")
    blocks = (rearrange_blocks_task.MIDDLE_BLOCK, rearrange_blocks_task.MAT_BLOCK)

    def block_on(xy: np.ndarray) -> str | None:
        tolerance = rearrange_blocks_task.ON_TOLERANCE
        return next((b for b in blocks if view.resting_on(b, xy, tolerance)), None)

    if view.held is not None:
        empty_mat = next(m for m in mats if block_on(m) is None)
        return _rearrange_carrying(view, view.held, mats, middle, empty_mat)

    def pick_target(view: PresentView) -> str:
        return block_on(middle) or picking(view, blocks)

    def at_home(view: PresentView) -> Plan:
        start = block_on(middle)
        if start is not None:
            return pick(view, start)
        picks = []
        for i, xy in enumerate(mats):
            block = block_on(xy)
            if block is None:
                raise LostTrack("home, but the blocks are neither in the middle nor on both mats")
            picks.append(Branch(f"block on mat {i}", (1 - PRESS_OR_PICK) / 2, pick(view, block)))
        return Decision(
            "both mats occupied", (Branch("press", PRESS_OR_PICK, press(view, "button")), *picks)
        )

    return empty_hand(view, blocks, "button", pick_target, at_home)


def _rearrange_carrying(
    view: PresentView, held: str, mats: list[np.ndarray], middle: np.ndarray, empty_mat: np.ndarray
) -> Plan:
    """Middle to the empty mat at carry height; after the press, a mat to the middle, higher."""
    if in_column(view, middle):
        if yaw_is(view, LOWER_YAW):
            return lower(view, held, middle, LOWER_YAW)
        if view.pose[2] < CARRY_Z - SAME_POSE:
            return lift(view, CARRY_Z)
        return carry(view, column_top(empty_mat, CARRY_Z, LOWER_YAW))
    for xy in mats:
        if in_column(view, xy):
            if yaw_is(view, LOWER_YAW):
                return lower(view, held, xy, LOWER_YAW)
            if view.pose[2] < HIGH_CARRY_Z - SAME_POSE:
                return lift(view, HIGH_CARRY_Z)
            return carry(view, column_top(middle, HIGH_CARRY_Z, LOWER_YAW))
    if abs(view.pose[2] - HIGH_CARRY_Z) <= SAME_POSE:
        return carry(view, column_top(middle, HIGH_CARRY_Z, LOWER_YAW))
    return carry(view, column_top(empty_mat, CARRY_Z, LOWER_YAW))


def swap_blocks(view: PresentView) -> Plan:
    trays = [view.xy(f"tray{i}") for i in range(len(swap_blocks_task.TRAYS))]

    def tray_of(block: str) -> int | None:
        tolerance = swap_blocks_task.ON_TRAY
        return next(
            (i for i, xy in enumerate(trays) if view.resting_on(block, xy, tolerance)), None
        )

    if view.held is not None:
        (other,) = (b for b in swap_blocks_task.BLOCKS if b != view.held)
        rest = tray_of(other)
        if rest is None:
            raise LostTrack(f"holding {view.held}, but {other} is on no tray")
        # Moving the block from the tray after the empty one into it leaves the empty tray
        # just before the other block's: the one being carried goes there, and came from after.
        destination, source = trays[(rest + 1) % 3], trays[(rest + 2) % 3]
        if in_column(view, destination) and yaw_is(view, LOWER_YAW):
            return lower(view, view.held, destination, LOWER_YAW)
        if in_column(view, source) and view.pose[2] < CARRY_Z - SAME_POSE:
            return lift(view, CARRY_Z)
        return carry(view, column_top(destination, CARRY_Z, LOWER_YAW))

    occupied = {tray_of(b): b for b in swap_blocks_task.BLOCKS}
    empty = [i for i in range(len(trays)) if i not in occupied]
    if len(empty) != 1:
        raise LostTrack(f"the blocks are not on two different trays: {occupied}")
    next_block = occupied[(empty[0] + 1) % 3]

    def at_home(view: PresentView) -> Plan:
        return Decision(
            "one tray empty",
            (
                Branch("press", SWAP_PRESS, press(view, "button")),
                Branch("move", 1 - SWAP_PRESS, pick(view, next_block)),
            ),
        )

    return empty_hand(view, swap_blocks_task.BLOCKS, "button", lambda view: next_block, at_home)


def observe_and_pick(view: PresentView) -> Plan:
    candidates = tuple(f"candidate{i}" for i in range(len(observe_and_pick_task.COLOURS)))
    if view.held is not None:
        return lift(view, LIFT_Z)

    def at_home(view: PresentView) -> Plan:
        if not np.allclose(view.colour("screen"), props.NEUTRAL):
            return hold(view)  # the cue is showing: the task says hold still
        return Decision(
            "screen grey",
            tuple(Branch(c, 1 / len(candidates), pick(view, c)) for c in candidates),
            wait=hold(view),
        )

    return empty_hand(view, candidates, None, lambda view: picking(view, candidates), at_home)


def swap_t(view: PresentView) -> Plan:
    red, blue = swap_t_task.FIRST, swap_t_task.SECOND
    # The best guesses of where the Ts started, once that is gone: the centres of their ranges.
    red_guess = np.asarray(swap_t_task.ZONES[red])
    blue_guess = np.asarray(swap_t_task.ZONES[blue])
    parking = view.xy("parking")
    red_parked = view.resting_on(red, parking, swap_t_task.PARKING_HALF)
    red_at_start = view.held != red and not red_parked and view.xy(red)[0] < 0.0
    blue_at_start = view.held != blue and view.xy(blue)[0] > 0.0
    if view.held == red and blue_at_start:
        return _park(view, red, parking)
    if view.held == red:
        return _via_home(view, red, parking, blue_guess, "home holding the red T")
    if view.held == blue:
        return _via_home(view, blue, None, red_guess, "home holding the blue T")
    target = red if red_at_start or not blue_at_start else blue
    swapped = not (red_at_start or red_parked or blue_at_start)

    def at_home(view: PresentView) -> Plan:
        # Nothing fails a wrong yaw, so after the second placement there is nothing left to do.
        return hold(view) if swapped else pick(view, target)

    return empty_hand(view, (red, blue), None, lambda view: target, at_home)


def _park(view: PresentView, body: str, parking: np.ndarray) -> Plan:
    """Up from wherever the T was picked, over to the parking pad, down."""
    if in_column(view, parking):
        return lower(view, body, parking, 0.0)
    if view.pose[2] < CARRY_Z - SAME_POSE:
        return lift(view, CARRY_Z)
    return carry(view, column_top(parking, CARRY_Z, 0.0))


def _via_home(
    view: PresentView, body: str, origin: np.ndarray | None, destination: np.ndarray, label: str
) -> Plan:
    """Up from where it was picked (`origin`, where visible), home, then to `destination` at one
    of the four yaws, drawn at home."""
    yaws = [wrap_angle(yaw - view.held_yaw) for yaw in swap_t_task.YAWS]
    if at(view, HOME):
        return Decision(
            label,
            tuple(
                Branch(f"{math.degrees(y):.0f} deg", 1 / len(yaws), carry(view, top))
                for y in yaws
                for top in [column_top(destination, CARRY_Z, y)]
            ),
        )
    if in_column(view, destination):
        return lower(view, body, destination, view.pose[3])
    if view.pose[2] < CARRY_Z - SAME_POSE:
        return lift(view, CARRY_Z)  # only ever below the carry height just after the pick
    way_out = (HOME, column_top(destination, CARRY_Z, 0.0))
    if origin is not None and in_column(view, origin):
        return carry(view, HOME)
    if lane_offset(view, way_out) > ON_LANE:
        return carry(view, HOME)
    # On the way out the yaw turns in proportion to the distance covered: it names the target.
    fraction = lane_fraction(view, way_out)
    yaw = min(yaws, key=lambda y: abs(view.pose[3] - fraction * y))
    return carry(view, column_top(destination, CARRY_Z, yaw))


def lift_three_times(view: PresentView) -> Plan:
    (pad,) = (
        view.xy(f"pad{i}")
        for i in range(len(lift_three_times_task.PADS))
        if np.allclose(view.colour(f"pad{i}"), props.PAD)
    )
    if view.held is not None:
        if not yaw_is(view, 0.0) or view.pose[2] >= LIFT_Z - SAME_POSE:
            return lower(view, "block", pad, LOWER_YAW)
        return lift(view, LIFT_Z)

    def at_home(view: PresentView) -> Plan:
        return Decision(
            "block on its pad",
            (
                Branch("rest", 1 - LIFT_PER_FRAME, hold(view)),
                Branch("lift", LIFT_PER_FRAME, pick(view, "block")),
            ),
            wait=hold(view),
        )

    return empty_hand(view, ("block",), None, lambda view: "block", at_home)


def cued_matching(view: PresentView) -> Plan:
    tray = view.xy("tray")
    if view.held is not None:
        if in_column(view, tray) and yaw_is(view, LOWER_YAW):
            return lower(view, view.held, tray, LOWER_YAW)
        if view.pose[2] < CARRY_Z - SAME_POSE:
            return lift(view, CARRY_Z)  # below the carry height only just after the pick
        return carry(view, column_top(tray, CARRY_Z, LOWER_YAW))
    objects = tuple(f"object{i}" for i in range(len(cued_matching_task.ROW_X)))

    def at_home(view: PresentView) -> Plan:
        if not np.allclose(view.position("hand"), cued_matching_task.HAND_REST):
            return hold(view)  # the hand is in view: the task says hold still
        return Decision(
            "hand out of view",
            (
                Branch("wait", 1 - CUED_GO, hold(view)),
                *(Branch(o, CUED_GO / len(objects), pick(view, o)) for o in objects),
            ),
            wait=hold(view),
        )

    return empty_hand(view, objects, None, lambda view: picking(view, objects), at_home)


def checkout(view: PresentView) -> Plan:
    if view.held != "box":
        return empty_hand(view, ("box",), None, lambda view: "box", lambda view: pick(view, "box"))
    scanner = view.xy("scanner")
    facing = float(np.clip(wrap_angle(-view.held_yaw), -math.pi, math.pi))  # barcode to scanner
    hover_offset, scan_offset = checkout_task.HOVER, checkout_task.SCAN_POINT
    hover = column_top(scanner + np.asarray(hover_offset[:2]), hover_offset[2], facing)
    reader = column_top(scanner + np.asarray(scan_offset[:2]), scan_offset[2], facing)
    above_reader = column_top(reader[:2], hover[2], facing)
    bin_xy = view.xy("bin")
    bin_top = column_top(bin_xy, CARRY_Z, facing)
    if at(view, hover):
        return Decision(
            "hovering with the box",
            (
                Branch("to the reader", TO_READER, carry(view, reader)),
                Branch("to the bin", 1 - TO_READER, carry(view, bin_top)),
            ),
        )
    if at(view, reader):
        if np.allclose(view.colour("lamp"), checkout_task.LAMP_ON):
            return hold(view, CLOSED)  # the scanner is reading: the task says hold still
        return Decision(
            "at the reader, lamp dark",
            (
                Branch("stay", STAY_AT_READER, hold(view, CLOSED)),
                Branch("back off", 1 - STAY_AT_READER, carry(view, above_reader)),
            ),
            wait=hold(view, CLOSED),
        )
    if at(view, above_reader):
        return carry(view, hover)
    if in_column(view, bin_xy):
        return lower(view, "box", bin_xy, view.pose[3])
    on_way_in = lane_offset(view, (hover, reader)) <= ON_LANE
    on_way_up = lane_offset(view, (reader, above_reader)) <= ON_LANE
    if view.pose[2] < CARRY_Z - SAME_POSE and not (on_way_in or on_way_up):
        return lift(view, CARRY_Z)  # just picked up, where the box started (no longer visible)
    # The way back from the reader goes up first, so it never retraces the way in. Every other
    # way at carry height leads to the hover: from the pick, or from above the reader.
    lanes = (
        (hover, reader),
        (reader, above_reader),
        (hover, bin_top),
    )
    offsets = [lane_offset(view, lane) for lane in lanes]
    if min(offsets) > ON_LANE:
        return carry(view, hover)
    return carry(view, lanes[int(np.argmin(offsets))][1])


POLICIES: dict[str, PresentPolicy] = {
    "PutBackBlock": put_back_block,
    "RearrangeBlocks": rearrange_blocks,
    "SwapBlocks": swap_blocks,
    "ObserveAndPick": observe_and_pick,
    "SwapT": swap_t,
    "LiftThreeTimes": lift_three_times,
    "CuedMatching": cued_matching,
    "Checkout": checkout,
}
