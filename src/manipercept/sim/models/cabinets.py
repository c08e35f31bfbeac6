"""Cabinets with one moving front: a drawer on a prismatic joint or a door on a revolute one."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

import numpy as np

from manipercept.core.config import Range
from manipercept.core.se3 import make_T
from manipercept.sim.models.articulated import ArticulatedModel, articulated_model, table_pose
from manipercept.sim.models.urdf import Z_TO_Y, JointSpec, LinkSpec, Part
from manipercept.sim.world import World


@dataclass
class CabinetConfig:
    """A cabinet carcass with one front (drawer or door). Lengths in metres.

    The cabinet frame has x out of the front, z up, origin on the floor below the carcass center.

    Attributes:
        position: cabinet frame origin in the world.
        yaw_rad: direction the front faces, from the world x axis.
        size: (depth, width, height) of the carcass.
        panel_thickness: of the carcass walls and the front.
        handle_length, handle_radius, handle_standoff: the bar handle on the front (its axis
            across the drawer, along the height of a door) and its distance from the front.
        front_mass: kg of the moving link.
        opening: initial joint position (metres for a drawer, radians for a door).
        drawer_travel: how far a drawer pulls out.
        door_max_angle: largest opening angle of a door in radians.
        hinge_side: door only: "left" or "right" edge seen from the front.
        friction: joint friction (N or N m).
    """

    position: tuple[float, float, float] = (0.8, 0.0, 0.0)
    yaw_rad: float = float(np.pi)
    size: Annotated[tuple[float, float, float], Range(0.01, 10.0)] = (0.40, 0.45, 0.35)
    panel_thickness: Annotated[float, Range(0.001, 1.0)] = 0.018
    handle_length: Annotated[float, Range(0.001, 2.0)] = 0.14
    handle_radius: Annotated[float, Range(0.001, 0.1)] = 0.008
    handle_standoff: Annotated[float, Range(0.0, 1.0)] = 0.03
    front_mass: Annotated[float, Range(0.001, 1000.0)] = 1.5
    opening: float = 0.0
    drawer_travel: Annotated[float, Range(0.0, 2.0)] = 0.30
    door_max_angle: Annotated[float, Range(0.0, 3.1416)] = float(np.radians(110.0))
    hinge_side: Literal["left", "right"] = "left"
    friction: Annotated[float, Range(0.0, 1000.0)] = 2.0


_CARCASS = (0.85, 0.85, 0.8, 1.0)
_FRONT = (0.55, 0.35, 0.2, 1.0)
_HANDLE = (0.3, 0.3, 0.32, 1.0)


def _carcass(cfg: CabinetConfig) -> LinkSpec:
    depth, width, height = cfg.size
    t = cfg.panel_thickness
    return LinkSpec("cabinet", (
        Part("cabinet_bottom", "cabinet", "box", (depth, width, t), make_T(None, [0, 0, t / 2]), _CARCASS),
        Part("cabinet_top", "cabinet", "box", (depth, width, t), make_T(None, [0, 0, height - t / 2]), _CARCASS),
        Part("cabinet_left", "cabinet", "box", (depth, t, height - 2 * t),
             make_T(None, [0, width / 2 - t / 2, height / 2]), _CARCASS),
        Part("cabinet_right", "cabinet", "box", (depth, t, height - 2 * t),
             make_T(None, [0, -width / 2 + t / 2, height / 2]), _CARCASS),
        Part("cabinet_back", "cabinet", "box", (t, width - 2 * t, height - 2 * t),
             make_T(None, [-depth / 2 + t / 2, 0, height / 2]), _CARCASS),
    ), mass=0.0)


def drawer(world: World, config: CabinetConfig | None = None, name: str = "drawer") -> ArticulatedModel:
    """Loads a cabinet with a drawer: link "drawer" (front, handle, box) on prismatic joint
    "drawer_slide" along the cabinet x axis (out of the front), from 0 (closed) to ``drawer_travel``.

    Part labels: "cabinet", "front", "handle", "drawer_box".
    """
    cfg = config or CabinetConfig()
    depth, width, height = cfg.size
    t, gap = cfg.panel_thickness, 0.003
    inner_width, inner_height = width - 2 * t - 2 * gap, height - 2 * t - 2 * gap
    box_depth, box_height = depth - 2 * t - gap, inner_height * 0.7
    # Drawer frame: center of the front panel's back face when closed, flush with the carcass.
    box_floor = -inner_height / 2
    parts = (
        Part("drawer_front", "front", "box", (t, inner_width, inner_height), make_T(None, [t / 2, 0, 0]), _FRONT),
        Part("drawer_handle", "handle", "cylinder", (cfg.handle_radius, cfg.handle_length),
             make_T(Z_TO_Y, [t + cfg.handle_standoff, 0, inner_height * 0.25]), _HANDLE),
        Part("drawer_handle_post_left", "handle", "box", (cfg.handle_standoff, 0.012, 0.012),
             make_T(None, [t + cfg.handle_standoff / 2, cfg.handle_length * 0.4, inner_height * 0.25]), _HANDLE),
        Part("drawer_handle_post_right", "handle", "box", (cfg.handle_standoff, 0.012, 0.012),
             make_T(None, [t + cfg.handle_standoff / 2, -cfg.handle_length * 0.4, inner_height * 0.25]), _HANDLE),
        Part("drawer_bottom", "drawer_box", "box", (box_depth, inner_width, t),
             make_T(None, [-box_depth / 2, 0, box_floor + t / 2]), _CARCASS),
        Part("drawer_side_left", "drawer_box", "box", (box_depth, t, box_height),
             make_T(None, [-box_depth / 2, inner_width / 2 - t / 2, box_floor + box_height / 2]), _CARCASS),
        Part("drawer_side_right", "drawer_box", "box", (box_depth, t, box_height),
             make_T(None, [-box_depth / 2, -inner_width / 2 + t / 2, box_floor + box_height / 2]), _CARCASS),
        Part("drawer_back", "drawer_box", "box", (t, inner_width - 2 * t, box_height),
             make_T(None, [-box_depth + t / 2, 0, box_floor + box_height / 2]), _CARCASS),
    )
    slide = JointSpec("drawer_slide", "prismatic", "cabinet", "drawer", make_T(None, [depth / 2, 0, height / 2]),
                      (1.0, 0.0, 0.0), 0.0, cfg.drawer_travel, cfg.friction)
    model = articulated_model(world, name, [_carcass(cfg), LinkSpec("drawer", parts, cfg.front_mass)], [slide],
                              table_pose(cfg.position, cfg.yaw_rad))
    model.set_joint(world, "drawer_slide", cfg.opening)
    return model


def door(world: World, config: CabinetConfig | None = None, name: str = "door") -> ArticulatedModel:
    """Loads a cabinet with a door: link "door" (panel, handle) on revolute joint "hinge", a
    vertical axis at the front edge of the ``hinge_side``; positive angles open it outwards.

    Part labels: "cabinet", "front", "handle".
    """
    cfg = config or CabinetConfig()
    if cfg.hinge_side not in ("left", "right"):
        raise ValueError(f"hinge_side must be 'left' or 'right', got {cfg.hinge_side!r}")
    depth, width, height = cfg.size
    t, gap = cfg.panel_thickness, 0.003
    # Seen from the front (looking along -x), "left" is +y.
    side = 1.0 if cfg.hinge_side == "left" else -1.0
    panel_width, panel_height = width - 2 * gap, height - 2 * gap
    # Door frame: on the hinge axis at mid height; the panel extends from it across the front.
    parts = (
        Part("door_panel", "front", "box", (t, panel_width, panel_height),
             make_T(None, [t / 2, -side * panel_width / 2, 0]), _FRONT),
        Part("door_handle", "handle", "cylinder", (cfg.handle_radius, cfg.handle_length),
             make_T(None, [t + cfg.handle_standoff, -side * (panel_width - 0.05), 0]), _HANDLE),
        Part("door_handle_post_top", "handle", "box", (cfg.handle_standoff, 0.012, 0.012),
             make_T(None, [t + cfg.handle_standoff / 2, -side * (panel_width - 0.05), cfg.handle_length * 0.4]),
             _HANDLE),
        Part("door_handle_post_bottom", "handle", "box", (cfg.handle_standoff, 0.012, 0.012),
             make_T(None, [t + cfg.handle_standoff / 2, -side * (panel_width - 0.05), -cfg.handle_length * 0.4]),
             _HANDLE),
    )
    hinge_origin = make_T(None, [depth / 2, side * (width / 2 - gap), height / 2])
    # About +z on the left, -z on the right: either way a positive angle swings the door out.
    hinge = JointSpec("hinge", "revolute", "cabinet", "door", hinge_origin, (0.0, 0.0, side), 0.0,
                      cfg.door_max_angle, cfg.friction)
    model = articulated_model(world, name, [_carcass(cfg), LinkSpec("door", parts, cfg.front_mass)], [hinge],
                              table_pose(cfg.position, cfg.yaw_rad))
    model.set_joint(world, "hinge", cfg.opening)
    return model
