"""The seed-000 rig: a block with two linear bearings sliding on two parallel rods."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

import numpy as np

from manipercept.core.config import Range
from manipercept.core.se3 import make_T
from manipercept.sim.models.articulated import ArticulatedModel, articulated_model, table_pose
from manipercept.sim.models.urdf import Z_TO_X, JointSpec, LinkSpec, Part
from manipercept.sim.world import World


@dataclass(frozen=True)
class RailBlockConfig:
    """A block sliding on two parallel rods (the seed-000 rig). Lengths in metres.

    The base frame has x along the rail, z up, origin on the table midway between the rods.

    Attributes:
        position: base frame origin in the world (on the table surface).
        rail_yaw_rad: rail direction in the table plane, from the world x axis.
        rod_length, rod_spacing, rod_radius: the two rods (spacing between their axes).
        rod_height: height of the rod axes above the table.
        support_thickness: length along the rail of each end support.
        block_size: (along rail, across, height) of the block.
        bearing_radius, bearing_length: the two linear bearings, coaxial with the rods; their
            upper halves are inside the block, the lower halves show below it (and, when longer
            than the block, their ends stick out in front of and behind it).
        block_mass: kg of the block and its bearings together.
        block_position: initial joint position (block center from the rail middle, metres).
        friction: force in N that holds the block in place.
        block_rgba, bearing_rgba, rod_rgba, support_rgba: colours.
    """

    position: tuple[float, float, float] = (0.6, 0.0, 0.0)
    rail_yaw_rad: float = 0.0
    rod_length: Annotated[float, Range(0.01, 10.0)] = 0.40
    rod_spacing: Annotated[float, Range(0.001, 10.0)] = 0.10
    rod_radius: Annotated[float, Range(0.0005, 1.0)] = 0.006
    rod_height: Annotated[float, Range(0.0, 1.0)] = 0.05
    support_thickness: Annotated[float, Range(0.001, 1.0)] = 0.02
    block_size: Annotated[tuple[float, float, float], Range(0.001, 10.0)] = (0.08, 0.14, 0.04)
    bearing_radius: Annotated[float, Range(0.0005, 1.0)] = 0.014
    bearing_length: Annotated[float, Range(0.001, 10.0)] = 0.06
    block_mass: Annotated[float, Range(0.001, 1000.0)] = 0.5
    block_position: float = 0.05
    friction: Annotated[float, Range(0.0, 10000.0)] = 2.0
    block_rgba: Annotated[tuple[float, float, float, float], Range(0.0, 1.0)] = (0.8, 0.55, 0.3, 1.0)
    bearing_rgba: Annotated[tuple[float, float, float, float], Range(0.0, 1.0)] = (0.25, 0.25, 0.3, 1.0)
    rod_rgba: Annotated[tuple[float, float, float, float], Range(0.0, 1.0)] = (0.75, 0.75, 0.78, 1.0)
    support_rgba: Annotated[tuple[float, float, float, float], Range(0.0, 1.0)] = (0.25, 0.25, 0.3, 1.0)


def rail_block_travel(config: RailBlockConfig) -> float:
    """Largest |joint position| of the block before it or a bearing meets an end support."""
    return config.rod_length / 2 - config.support_thickness - max(config.block_size[0], config.bearing_length) / 2


def rail_block(world: World, config: RailBlockConfig | None = None, name: str = "rail_block") -> ArticulatedModel:
    """Loads the rail-block rig with one link per labelled part.

    PyBullet's segmentation mask tells links apart, not the shapes of a link, so every labelled
    part is a link of its own: base "rails" (the two end supports) with the rods "rod_left" and
    "rod_right" on fixed joints; link "block" on prismatic joint "slide" along the base x axis,
    carrying "bearing_left" and "bearing_right" on fixed joints. Each link is named after its
    only part; :func:`parts_by_link` maps link indices to parts.

    Part labels: "rod", "support", "block", "bearing".
    """
    cfg = config or RailBlockConfig()
    half_spacing, h = cfg.rod_spacing / 2, cfg.rod_height
    support_height = h + 2 * cfg.rod_radius + 0.01
    support_width = cfg.rod_spacing + 2 * cfg.bearing_radius + 0.02
    support_x = cfg.rod_length / 2 - cfg.support_thickness / 2
    base = LinkSpec("rails", (
        Part("support_back", "support", "box", (cfg.support_thickness, support_width, support_height),
             make_T(None, [-support_x, 0, support_height / 2]), cfg.support_rgba),
        Part("support_front", "support", "box", (cfg.support_thickness, support_width, support_height),
             make_T(None, [support_x, 0, support_height / 2]), cfg.support_rgba),
    ), mass=0.0)
    length, width, height = cfg.block_size
    block_volume = length * width * height
    bearing_volume = np.pi * cfg.bearing_radius**2 * cfg.bearing_length
    bearing_mass = cfg.block_mass * bearing_volume / (block_volume + 2 * bearing_volume)
    links, joints = [base], []
    for side, y in (("left", half_spacing), ("right", -half_spacing)):
        # Link frames sit at the part centers, axes as the base's (x along the rail).
        links.append(LinkSpec(f"rod_{side}", (
            Part(f"rod_{side}", "rod", "cylinder", (cfg.rod_radius, cfg.rod_length), make_T(Z_TO_X), cfg.rod_rgba),
        ), mass=0.1))
        joints.append(JointSpec(f"rod_{side}_mount", "fixed", "rails", f"rod_{side}", make_T(None, [0, y, h])))
    # Block link frame: on the rail center line at rod-axis height.
    links.append(LinkSpec("block", (
        Part("block", "block", "box", cfg.block_size, make_T(None, [0, 0, height / 2]), cfg.block_rgba),
    ), mass=cfg.block_mass - 2 * bearing_mass))
    travel = rail_block_travel(cfg)
    joints.append(JointSpec("slide", "prismatic", "rails", "block", make_T(None, [0, 0, h]), (1.0, 0.0, 0.0),
                            -travel, travel, cfg.friction))
    for side, y in (("left", half_spacing), ("right", -half_spacing)):
        links.append(LinkSpec(f"bearing_{side}", (
            Part(f"bearing_{side}", "bearing", "cylinder", (cfg.bearing_radius, cfg.bearing_length), make_T(Z_TO_X),
                 cfg.bearing_rgba),
        ), mass=bearing_mass))
        joints.append(JointSpec(f"bearing_{side}_mount", "fixed", "block", f"bearing_{side}",
                                make_T(None, [0, y, 0])))
    model = articulated_model(world, name, links, joints, table_pose(cfg.position, cfg.rail_yaw_rad))
    model.set_joint(world, "slide", cfg.block_position)
    return model
