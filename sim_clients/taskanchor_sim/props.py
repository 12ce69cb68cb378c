"""Things on the table: factories for the bodies the tasks are built from.

Sizes follow one rule: everything the policy must tell apart is at least 4 cm and saturated in
colour, so that it survives a 96 px image and a 4x4 feature grid.
"""

from __future__ import annotations

import math

from taskanchor_sim.gripper import Grasp
from taskanchor_sim.scene import Body, Geom, Slide

Rgba = tuple[float, float, float, float]

RED: Rgba = (0.90, 0.12, 0.10, 1.0)
GREEN: Rgba = (0.10, 0.72, 0.20, 1.0)
BLUE: Rgba = (0.12, 0.30, 0.92, 1.0)
YELLOW: Rgba = (0.95, 0.82, 0.05, 1.0)
ORANGE: Rgba = (0.98, 0.50, 0.05, 1.0)
MAT: Rgba = (0.22, 0.24, 0.28, 1.0)
PAD: Rgba = (0.97, 0.97, 0.97, 1.0)
DARK: Rgba = (0.10, 0.10, 0.12, 1.0)
NEUTRAL: Rgba = (0.55, 0.55, 0.58, 1.0)

CUBE = 0.05
PAD_THICKNESS = 0.0008
BUTTON_TRAVEL = 0.012
PRESS_ON, PRESS_OFF = 0.006, 0.003  # cap travel (m) that counts as a press / as released


def block(name: str, rgba: Rgba, size: float = CUBE) -> Body:
    """A free cube, grasped at its centre from any of its four sides."""
    half = size / 2
    return Body(
        name=name,
        pos=(0.0, 0.0, half),
        kind="free",
        geoms=(Geom("box", (half, half, half), rgba, name=name),),
        grasp=Grasp(width=size, depth=size, height=size, symmetry=4),
    )


def cylinder(name: str, rgba: Rgba, radius: float = 0.025, height: float = 0.05) -> Body:
    return Body(
        name=name,
        pos=(0.0, 0.0, height / 2),
        kind="free",
        geoms=(Geom("cylinder", (radius, height / 2), rgba, name=name),),
        grasp=Grasp(width=2 * radius, depth=2 * radius, height=height, symmetry=4),
    )


def tall_box(name: str, rgba: Rgba, width: float = 0.045, height: float = 0.06) -> Body:
    """A box taller than a cube; 6 cm keeps its top below the palm when held at its centre."""
    return Body(
        name=name,
        pos=(0.0, 0.0, height / 2),
        kind="free",
        geoms=(Geom("box", (width / 2, width / 2, height / 2), rgba, name=name),),
        grasp=Grasp(width=width, depth=width, height=height, symmetry=4),
    )


def t_block(name: str, rgba: Rgba) -> Body:
    """A T: a 14 x 4 cm bar on top of a 4 x 8 cm stem, 4.5 cm tall.

    The origin (and grasp point) is the stem's centre; the bar lies towards local +y, so the
    fingers, closing along local x across the stem, stay clear of it. Only one yaw grasps it.
    """
    return Body(
        name=name,
        pos=(0.0, 0.0, 0.0225),
        kind="free",
        geoms=(
            Geom("box", (0.02, 0.04, 0.0225), rgba, name=f"{name}_stem"),
            Geom("box", (0.07, 0.02, 0.0225), rgba, pos=(0.0, 0.06, 0.0), name=f"{name}_bar"),
        ),
        grasp=Grasp(width=0.04, depth=0.08, height=0.045, symmetry=1),
    )


def pad(name: str, xy: tuple[float, float], half: float, rgba: Rgba) -> Body:
    """A flat square marker on the table (visual only: objects rest on the table through it)."""
    return Body(
        name=name,
        pos=(xy[0], xy[1], PAD_THICKNESS),
        geoms=(Geom("box", (half, half, PAD_THICKNESS), rgba, contact="none", name=name),),
    )


def tray(name: str, xy: tuple[float, float], half: float, rgba: Rgba, rim: Rgba = DARK) -> Body:
    """A square pad with a thin darker border, so trays read as containers, not mats."""
    edge = 0.006
    rims = tuple(
        Geom("box", size, rim, pos=(px, py, 0.001), contact="none")
        for size, px, py in (
            ((half, edge, 0.0018), 0.0, half - edge),
            ((half, edge, 0.0018), 0.0, -half + edge),
            ((edge, half, 0.0018), half - edge, 0.0),
            ((edge, half, 0.0018), -half + edge, 0.0),
        )
    )
    return Body(
        name=name,
        pos=(xy[0], xy[1], PAD_THICKNESS),
        geoms=(Geom("box", (half, half, PAD_THICKNESS), rgba, contact="none", name=name), *rims),
    )


def button(name: str, xy: tuple[float, float], rgba: Rgba = ORANGE) -> Body:
    """A push button: a dark base and a spring-loaded cap that travels down 12 mm.

    The cap's joint (named `name`) rests against its upper limit under spring preload, so
    it returns to exactly the same height after every press.
    """
    cap = Body(
        name=f"{name}_cap",
        pos=(0.0, 0.0, 0.02),
        geoms=(Geom("cylinder", (0.028, 0.008), rgba, pos=(0.0, 0.0, 0.008)),),
        slide=Slide(lower=-BUTTON_TRAVEL, upper=0.0, stiffness=60.0, springref=0.02, damping=1.0),
    )
    return Body(
        name=name,
        pos=(xy[0], xy[1], 0.0),
        geoms=(Geom("cylinder", (0.042, 0.01), DARK, pos=(0.0, 0.0, 0.01), contact="none"),),
        children=(cap,),
    )


def screen(
    name: str, xy: tuple[float, float], half_width: float, half_height: float, rgba: Rgba
) -> Body:
    """A board on a low stand, leaning back so it faces the main camera (and its headlight).

    The face geom is named `name` so a task can change its colour.
    """
    lean = math.radians(40.0)
    centre_y = math.sin(lean) * half_height
    centre_z = 0.02 + math.cos(lean) * half_height
    return Body(
        name=f"{name}_stand",
        pos=(xy[0], xy[1], 0.0),
        geoms=(
            Geom("box", (half_width + 0.01, 0.015, 0.01), DARK, pos=(0, 0, 0.01), contact="static"),
            Geom(
                "box",
                (half_width, 0.004, half_height),
                rgba,
                pos=(0.0, centre_y, centre_z),
                tilt=-lean,
                contact="none",
                name=name,
            ),
        ),
    )


def bin_box(name: str, xy: tuple[float, float], half: float, height: float = 0.05) -> Body:
    """An open-topped bin whose walls stop objects (the fingers pass over them)."""
    t = 0.006
    walls = tuple(
        Geom("box", size, NEUTRAL, pos=(px, py, height / 2), contact="static")
        for size, px, py in (
            ((half, t, height / 2), 0.0, half - t),
            ((half, t, height / 2), 0.0, -half + t),
            ((t, half, height / 2), half - t, 0.0),
            ((t, half, height / 2), -half + t, 0.0),
        )
    )
    floor = Geom(
        "box", (half, half, PAD_THICKNESS), DARK, pos=(0, 0, PAD_THICKNESS), contact="none"
    )
    return Body(name=name, pos=(xy[0], xy[1], 0.0), geoms=(floor, *walls))
