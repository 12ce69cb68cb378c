"""Motions several experts share: pick up, put down, press a button."""

from __future__ import annotations

from taskanchor_sim import props
from taskanchor_sim.env import TaskEnv
from taskanchor_sim.experts import targets as tg
from taskanchor_sim.experts.program import CLOSED, OPEN, SPEED, Condition, ProgramBuilder


def pick_up(
    b: ProgramBuilder, body: str, carry_z: float = tg.CARRY_Z, lift_speed: float = SPEED
) -> ProgramBuilder:
    """Approach `body` from above, close on it, lift it straight up to `carry_z`."""
    return b.pick(
        body,
        approach=tg.at_object(body, z=tg.APPROACH_Z),
        at=tg.at_object(body),
        lift=tg.lift_to(carry_z),
        lift_speed=lift_speed,
    )


def put_down(
    b: ProgramBuilder, body: str, xy: tg.PointFn, object_yaw: float = 0.0, exact: bool = False
) -> ProgramBuilder:
    """Carry `body` over `xy`, lower it, let go and rise clear of it."""
    b.carry(body, tg.carry_over(xy, object_yaw, exact=exact))
    b.carry(body, tg.set_down(body, xy, object_yaw, exact=exact))
    b.release()
    return b.move(tg.lift_to(tg.APPROACH_Z), OPEN)


def press_button(b: ProgramBuilder, button: str) -> ProgramBuilder:
    """Close the fingers on the way, push the cap down until it registers, come back up."""
    above = tg.over(tg.marker(button), tg.APPROACH_Z)
    b.move(above, CLOSED)
    b.move(tg.over(tg.marker(button), tg.BUTTON_PRESS_Z), CLOSED, until=_pressed(button))
    return b.move(above, CLOSED)


def _pressed(button: str) -> Condition:
    def pressed(env: TaskEnv) -> bool:
        return env.button_depth(button) > props.PRESS_ON

    return pressed
