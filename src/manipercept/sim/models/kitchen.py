"""Kitchen units generated in code: a carcass with several fronts (drawers, doors, flaps), each
with its handle, as one articulated body per unit.

Unit frame: origin on the floor (or the unit's underside) at the middle of its front edge, x out
of the fronts, y to the right of a viewer facing the fronts, z up. Fronts are overlay panels on
the carcass's open face, x in [0, thickness], with gaps between them. Every front is its own
link on its own joint; its handle is a further link fixed to it (and a drawer's box another), so
a segmentation mask with link indices tells front, handle and box apart. Self-collision inside a
unit is off (PyBullet's default for a URDF), so drawers slide and doors swing freely in the
carcass; other bodies (a robot, the neighbouring units) collide with every link.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from manipercept.core.se3 import make_T
from manipercept.sim.models.articulated import ArticulatedModel, articulated_model
from manipercept.sim.models.urdf import Z_TO_X, Z_TO_Y, JointSpec, LinkSpec, Part
from manipercept.sim.world import World

FrontKind = Literal["drawer", "door", "flap"]
HandleKind = Literal["bar", "knob", "recess"]
HingeSide = Literal["left", "right", "bottom", "top"]

POST_SIZE = 0.012  # square section of a bar handle's posts
RECESS_DEPTH = 0.002  # a recessed grip is drawn as a dark slot this thick on the front's face


@dataclass(frozen=True)
class HandleSpec:
    """A handle on a front, in the front's panel coordinates.

    Attributes:
        kind: "bar" (a cylinder on two posts), "knob" (a short cylinder out of the front) or
            "recess" (a dark slot in the front, a recessed grip).
        offset: (y, z) of the handle's center from the panel's center, metres (y to the right).
        length: bar or slot length; knob: its diameter.
        vertical: bar or slot along z (else along y).
        standoff: bar: distance of the bar's axis from the face; knob: its length.
        radius: bar or knob radius; slot: half its width.
    """

    kind: HandleKind
    offset: tuple[float, float]
    length: float
    vertical: bool
    standoff: float
    radius: float


@dataclass(frozen=True)
class FrontSpec:
    """One front of a unit.

    Attributes:
        name: unique in the scene (link and joint names derive from it).
        kind: "drawer" (prismatic along x), "door" (revolute about a vertical hinge) or
            "flap" (revolute about a horizontal hinge).
        center: (y, z) of the panel's center in the unit frame.
        size: (width, height) of the panel.
        hinge_side: the edge the hinge is on, seen from the front ("left"/"right" for doors,
            "bottom"/"top" for flaps), None for drawers.
        handle: its handle.
        travel: upper joint limit: metres for a drawer, radians for a door or flap.
    """

    name: str
    kind: FrontKind
    center: tuple[float, float]
    size: tuple[float, float]
    hinge_side: HingeSide | None
    handle: HandleSpec
    travel: float


@dataclass(frozen=True)
class UnitSpec:
    """A kitchen unit: carcass and fronts.

    Attributes:
        name: unique in the scene.
        size: (depth, width, height) of the carcass.
        T_world_unit: pose of the unit frame.
        fronts: its fronts.
        thickness: of the carcass panels and the fronts.
        carcass_rgba, front_rgba, handle_rgba: colours (a recess is near black).
        friction: joint friction, N or N m (holds a front where it is, yields to a pull).
        front_mass: kg of each front link.
    """

    name: str
    size: tuple[float, float, float]
    T_world_unit: np.ndarray
    fronts: tuple[FrontSpec, ...]
    thickness: float = 0.018
    carcass_rgba: tuple[float, float, float, float] = (0.9, 0.9, 0.88, 1.0)
    front_rgba: tuple[float, float, float, float] = (0.8, 0.8, 0.78, 1.0)
    handle_rgba: tuple[float, float, float, float] = (0.35, 0.35, 0.37, 1.0)
    friction: float = 1.0
    front_mass: float = 1.0


_RECESS_RGBA = (0.04, 0.04, 0.04, 1.0)


def joint_frame(front: FrontSpec, thickness: float) -> tuple[np.ndarray, tuple[float, float, float]]:
    """(T_unit_joint, axis in the joint frame) of a front; positive joint values open it.

    Drawers: the joint frame is the panel's outer face center, axis +x. Doors and flaps: the
    frame lies on the hinge line on the panel's outer face (the edge a viewer sees), so the
    panel swings out without entering the neighbouring fronts' space.
    """
    (y, z), (w, h) = front.center, front.size
    if front.kind == "drawer":
        return make_T(None, [thickness, y, z]), (1.0, 0.0, 0.0)
    # Rotating about -z swings a panel lying toward +y (hinge on the left) out to +x; the others alike.
    placement = {"left": ((y - w / 2, z), (0.0, 0.0, -1.0)), "right": ((y + w / 2, z), (0.0, 0.0, 1.0)),
                 "bottom": ((y, z - h / 2), (0.0, 1.0, 0.0)), "top": ((y, z + h / 2), (0.0, -1.0, 0.0))}
    (jy, jz), axis = placement[str(front.hinge_side)]
    return make_T(None, [thickness, jy, jz]), axis


def panel_center_in_joint(front: FrontSpec, thickness: float) -> np.ndarray:
    """(3,) center of the panel (its volume) in the front's joint frame."""
    T_unit_joint, _ = joint_frame(front, thickness)
    return np.array([thickness / 2, *front.center]) - T_unit_joint[:3, 3]


def grip_center_in_joint(front: FrontSpec, thickness: float) -> np.ndarray:
    """(3,) where a hand closes on the handle, in the front's joint frame: the bar's axis
    midpoint, the knob's center, the slot's center on the face."""
    handle = front.handle
    out = {"bar": thickness + handle.standoff, "knob": thickness + handle.standoff / 2,
           "recess": thickness + RECESS_DEPTH / 2}[handle.kind]
    center = panel_center_in_joint(front, thickness)
    return np.array([out - thickness / 2, 0.0, 0.0]) + center + np.array([0.0, *handle.offset])


def _handle_parts(front: FrontSpec, thickness: float, rgba) -> tuple[Part, ...]:
    handle, name = front.handle, f"{front.name}_handle"
    grip = grip_center_in_joint(front, thickness)
    along = np.array([0.0, 0.0, 1.0]) if handle.vertical else np.array([0.0, 1.0, 0.0])
    if handle.kind == "knob":
        return (Part(name, "handle", "cylinder", (handle.radius, handle.standoff), make_T(Z_TO_X, grip), rgba),)
    if handle.kind == "recess":
        extent = (RECESS_DEPTH, 2 * handle.radius, handle.length) if handle.vertical else \
            (RECESS_DEPTH, handle.length, 2 * handle.radius)
        return (Part(name, "handle", "box", extent, make_T(None, grip), _RECESS_RGBA),)
    bar_rotation = np.eye(3) if handle.vertical else Z_TO_Y
    posts = tuple(
        Part(f"{name}_post_{k}", "handle", "box", (handle.standoff, POST_SIZE, POST_SIZE),
             make_T(None, grip - [handle.standoff / 2, 0, 0] + sign * 0.4 * handle.length * along), rgba)
        for k, sign in enumerate((-1.0, 1.0)))
    return (Part(name, "handle", "cylinder", (handle.radius, handle.length), make_T(bar_rotation, grip), rgba), *posts)


def _drawer_box(front: FrontSpec, unit: UnitSpec) -> tuple[Part, ...]:
    """A drawer's open box behind its front, inside the carcass (joint frame coordinates)."""
    depth, width, _ = unit.size
    t = unit.thickness
    box_depth = depth - 3 * t
    box_width = min(front.size[0], width - 2 * t) - 0.02
    box_height = 0.7 * front.size[1]
    floor = -front.size[1] / 2 + 0.01
    x = -t - box_depth / 2  # from the panel's back face (x = 0 of the unit) inwards
    rgba = unit.carcass_rgba
    return (
        Part(f"{front.name}_box_bottom", "drawer_box", "box", (box_depth, box_width, t),
             make_T(None, [x, 0, floor + t / 2]), rgba),
        *(Part(f"{front.name}_box_side_{k}", "drawer_box", "box", (box_depth, t, box_height),
               make_T(None, [x, sign * (box_width - t) / 2, floor + box_height / 2]), rgba)
          for k, sign in enumerate((-1.0, 1.0))),
        Part(f"{front.name}_box_back", "drawer_box", "box", (t, box_width - 2 * t, box_height),
             make_T(None, [-t - box_depth + t / 2, 0, floor + box_height / 2]), rgba),
    )


def _carcass(unit: UnitSpec) -> LinkSpec:
    depth, width, height = unit.size
    t, rgba, n = unit.thickness, unit.carcass_rgba, unit.name
    return LinkSpec(f"{n}_carcass", (
        Part(f"{n}_bottom", "cabinet", "box", (depth, width, t), make_T(None, [-depth / 2, 0, t / 2]), rgba),
        Part(f"{n}_top", "cabinet", "box", (depth, width, t), make_T(None, [-depth / 2, 0, height - t / 2]), rgba),
        *(Part(f"{n}_side_{k}", "cabinet", "box", (depth, t, height - 2 * t),
               make_T(None, [-depth / 2, sign * (width - t) / 2, height / 2]), rgba)
          for k, sign in enumerate((-1.0, 1.0))),
        Part(f"{n}_back", "cabinet", "box", (t, width - 2 * t, height - 2 * t),
             make_T(None, [-depth + t / 2, 0, height / 2]), rgba),
    ), mass=0.0)


def kitchen_unit(world: World, unit: UnitSpec) -> ArticulatedModel:
    """Loads a unit: link "<front>" (the panel, label "front") on joint "<front>_joint" per
    front, link "<front>_handle" fixed to it, and for a drawer link "<front>_box" fixed to it.

    Joint limits are [0, travel]; every joint starts at 0 (closed).
    """
    t = unit.thickness
    links, joints = [_carcass(unit)], []
    for front in unit.fronts:
        T_unit_joint, axis = joint_frame(front, t)
        center = panel_center_in_joint(front, t)
        panel = Part(f"{front.name}_panel", "front", "box", (t, *front.size), make_T(None, center), unit.front_rgba)
        links.append(LinkSpec(front.name, (panel,), unit.front_mass))
        joints.append(JointSpec(f"{front.name}_joint", "revolute" if front.kind != "drawer" else "prismatic",
                                links[0].name, front.name, T_unit_joint, axis, 0.0, front.travel, unit.friction))
        handle = _handle_parts(front, t, unit.handle_rgba)
        links.append(LinkSpec(f"{front.name}_handle", handle, 0.05))
        joints.append(JointSpec(f"{front.name}_handle_fix", "fixed", front.name, f"{front.name}_handle"))
        if front.kind == "drawer":
            links.append(LinkSpec(f"{front.name}_box", _drawer_box(front, unit), 0.5))
            joints.append(JointSpec(f"{front.name}_box_fix", "fixed", front.name, f"{front.name}_box"))
    return articulated_model(world, unit.name, links, joints, unit.T_world_unit)


def panel_corners_in_joint(front: FrontSpec, thickness: float) -> np.ndarray:
    """(8, 3) corners of the panel box in the front's joint frame."""
    half = np.array([thickness, *front.size]) / 2
    signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1], indexing="ij")).reshape(3, -1).T
    return panel_center_in_joint(front, thickness) + signs * half
