"""Scene description: bodies and geoms that render to one MJCF model.

Every task builds its model from the same table, lights, cameras and gripper (see
`gripper.py`) plus its own bodies. Collision classes keep the contact set small:

- `none`: visual only (mats, pads, cue screens, the scripted hand);
- `static`: collides with objects but not with the fingers (table, bin walls);
- `object`: collides with everything, fingers included (blocks, the button cap).

The fingers (contype 2) touch `object` geoms (conaffinity bit 2) and nothing else. While an
object is held, its conaffinity bit 2 is cleared so the weld alone holds it (`gripper.py`).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from taskanchor_sim import gripper
from taskanchor_sim.poses import tilted_yaw_quat, yaw_quat

Contact = Literal["none", "static", "object"]
BodyKind = Literal["static", "free", "mocap"]
GeomKind = Literal["box", "cylinder", "sphere", "capsule"]

CONTACT_BITS: dict[Contact, tuple[int, int]] = {
    "none": (0, 0),
    "static": (1, 1),
    "object": (1, 3),
}

TABLE_HALF_SIZE = (0.40, 0.34)
TABLE_RGBA = (0.62, 0.57, 0.50, 1.0)
MAIN_CAMERA_POS = (0.0, -0.40, 0.74)
MAIN_CAMERA_TARGET = (0.0, 0.07, 0.0)
MAIN_CAMERA_FOVY = 42.0
PHYSICS_TIMESTEP = 0.002


@dataclass(frozen=True)
class Geom:
    """One geom; `pos` and `yaw` are relative to its body."""

    kind: GeomKind
    size: tuple[float, ...]
    rgba: tuple[float, float, float, float]
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw: float = 0.0
    contact: Contact = "object"
    name: str | None = None
    tilt: float = 0.0  # about the geom's x axis, before the yaw (screens facing the camera)

    def to_xml(self) -> str:
        contype, conaffinity = CONTACT_BITS[self.contact]
        name = f' name="{self.name}"' if self.name else ""
        quat = tilted_yaw_quat(self.yaw, self.tilt)
        return (
            f'<geom{name} type="{self.kind}" size="{_fmt(self.size)}" pos="{_fmt(self.pos)}" '
            f'quat="{_fmt(quat)}" rgba="{_fmt(self.rgba)}" '
            f'contype="{contype}" conaffinity="{conaffinity}"/>'
        )


@dataclass(frozen=True)
class Slide:
    """A vertical spring-loaded slide joint (the button cap)."""

    lower: float
    upper: float
    stiffness: float
    springref: float
    damping: float

    def to_xml(self, name: str) -> str:
        return (
            f'<joint name="{name}" type="slide" axis="0 0 1" range="{self.lower} {self.upper}" '
            f'stiffness="{self.stiffness}" springref="{self.springref}" damping="{self.damping}"/>'
        )


@dataclass(frozen=True)
class Body:
    name: str
    pos: tuple[float, float, float]
    geoms: tuple[Geom, ...]
    kind: BodyKind = "static"
    yaw: float = 0.0
    grasp: gripper.Grasp | None = None
    slide: Slide | None = None
    children: tuple[Body, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        if self.grasp is not None and self.kind != "free":
            raise ValueError(f"body {self.name!r}: only free bodies can be grasped")
        if self.kind != "static" and self.slide is not None:
            raise ValueError(f"body {self.name!r}: only a static body can carry a slide joint")

    def to_xml(self) -> str:
        mocap = ' mocap="true"' if self.kind == "mocap" else ""
        inner = []
        if self.kind == "free":
            inner.append(f'<freejoint name="{self.name}"/>')
        if self.slide is not None:
            inner.append(self.slide.to_xml(self.name))
        inner.extend(g.to_xml() for g in self.geoms)
        inner.extend(c.to_xml() for c in self.children)
        return (
            f'<body name="{self.name}" pos="{_fmt(self.pos)}" quat="{_fmt(yaw_quat(self.yaw))}"'
            f"{mocap}>" + "".join(inner) + "</body>"
        )

    def walk(self) -> Iterable[Body]:
        yield self
        for child in self.children:
            yield from child.walk()


@dataclass(frozen=True)
class Scene:
    bodies: tuple[Body, ...]
    image_size: int

    def graspable(self) -> dict[str, gripper.Grasp]:
        return {b.name: b.grasp for top in self.bodies for b in top.walk() if b.grasp is not None}

    def to_xml(self) -> str:
        buffer = max(640, self.image_size)
        welds = "".join(
            f'<weld name="{gripper.weld_name(name)}" body1="{gripper.BODY}" body2="{name}" '
            f'active="false" solref="0.004 1"/>'
            for name in self.graspable()
        )
        table_x, table_y = TABLE_HALF_SIZE
        return f"""
<mujoco model="taskanchor">
  <statistic extent="1" center="0 0 0.1"/>
  <option timestep="{PHYSICS_TIMESTEP}" integrator="implicitfast"/>
  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <map znear="0.01"/>
    <global offwidth="{buffer}" offheight="{buffer}"/>
    <headlight ambient="0.3 0.3 0.3" diffuse="0.35 0.35 0.35" specular="0 0 0"/>
  </visual>
  <default><geom solref="0.004 1" friction="1 0.01 0.001"/></default>
  <worldbody>
    <light pos="0.2 -0.3 1.6" dir="-0.1 0.2 -1" diffuse="0.45 0.45 0.45" specular="0 0 0"
           castshadow="false"/>
    <geom name="floor" type="plane" size="3 3 0.1" pos="0 0 -0.6" rgba="0.35 0.37 0.40 1"
          contype="0" conaffinity="0"/>
    <geom name="table" type="box" size="{table_x} {table_y} 0.02" pos="0 0 -0.02"
          rgba="{_fmt(TABLE_RGBA)}" contype="1" conaffinity="1"/>
    <camera name="main" pos="{_fmt(MAIN_CAMERA_POS)}"
            xyaxes="{_fmt(look_at_xyaxes(MAIN_CAMERA_POS, MAIN_CAMERA_TARGET))}"
            fovy="{MAIN_CAMERA_FOVY}"/>
    {gripper.body_xml()}
    {"".join(b.to_xml() for b in self.bodies)}
  </worldbody>
  <actuator>{gripper.actuator_xml()}</actuator>
  <equality>{welds}</equality>
</mujoco>"""


def look_at_xyaxes(pos: tuple[float, ...], target: tuple[float, ...]) -> np.ndarray:
    """MJCF `xyaxes` of a camera at `pos` looking at `target` with world +z up in the image."""
    forward = np.asarray(target, float) - np.asarray(pos, float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return np.concatenate([right, up])


def _fmt(values: Iterable[float]) -> str:
    return " ".join(f"{float(v):.6g}" for v in values)
