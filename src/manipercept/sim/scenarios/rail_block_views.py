"""Views of the rail-block scene (seed 000, Table I): where the wrist camera looks from, and the
joint angles that take it there.

The arm visits the paper's three views of the block: positive isometric, straight, negative
isometric. Views are defined around the (first) block, not in absolute coordinates, so they
follow the rail wherever an episode puts it. Seen from above, with ``toward_base`` the
horizontal direction from the block to the arm base:

- straight: the camera stands between the base and the block (azimuth 0), looking at the block;
- pos_iso: the viewpoint swung by the isometric azimuth about the vertical through the block,
  to the base's +y side (the arm's left, Table I's y = +0.25);
- neg_iso: the same to the base's -y side.

All three look down at the block from one elevation above the horizontal at one standoff,
image rows level. Where the IK cannot reach a view (or a view is not accepted: the scene asks
that the straight view sees all five parts) nearby views are tried: other elevations, standoffs
and rolls about the optical axis; the view actually used is kept in :class:`ViewPose`.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from manipercept.core.records import RGBDFrame
from manipercept.core.se3 import look_at, make_T, rotation_from_axis_angle
from manipercept.sim.camera import RGBDCamera, SimCapture
from manipercept.sim.robot import Arm, UnreachableError
from manipercept.sim.world import World

VIEW_NAMES = ("pos_iso", "straight", "neg_iso")
"""The views in the order the arm visits them."""


@dataclass(frozen=True)
class ViewPose:
    """A camera view the arm can reach.

    Attributes:
        name: one of :data:`VIEW_NAMES`.
        T_world_camera: (4, 4) the camera pose the arm is sent to.
        q: (7,) joint angles that reach it.
        azimuth_rad: viewpoint about the vertical through the block, from the straight view;
            positive towards the base's +y side.
        elevation_rad: above the table plane.
        standoff_m: distance to the look-at point.
        roll_rad: rotation about the optical axis away from level image rows.
        nominal: the view drawn for the episode was reachable (no fallback needed).
    """

    name: str
    T_world_camera: np.ndarray
    q: np.ndarray
    azimuth_rad: float
    elevation_rad: float
    standoff_m: float
    roll_rad: float
    nominal: bool


def view_pose(target_world: np.ndarray, T_world_base: np.ndarray, azimuth_rad: float, elevation_rad: float,
              standoff_m: float, roll_rad: float = 0.0) -> np.ndarray:
    """T_world_camera looking at ``target_world`` from a viewpoint around it (see the module doc).

    Args:
        target_world: (3,) the look-at point (the block centroid).
        T_world_base: robot base pose; azimuth 0 is the horizontal direction to its origin.
        azimuth_rad: about the vertical through the target; positive towards the base's +y side.
        elevation_rad: above the horizontal.
        standoff_m: distance from the target.
        roll_rad: about the optical axis, from level image rows.
    """
    target = np.asarray(target_world, dtype=np.float64)
    toward_base = T_world_base[:3, 3] - target
    toward_base[2] = 0.0
    toward_base /= np.linalg.norm(toward_base)
    # Seen from the base looking at the block, its +y side is on the left of the line of sight.
    base_left = np.cross([0.0, 0.0, 1.0], -toward_base)
    horizontal = np.cos(azimuth_rad) * toward_base + np.sin(azimuth_rad) * base_left
    eye = target + standoff_m * (np.cos(elevation_rad) * horizontal + np.sin(elevation_rad) * np.array([0, 0, 1.0]))
    T = look_at(eye, target)
    return T @ make_T(rotation_from_axis_angle([0.0, 0.0, 1.0], roll_rad))


def _fallbacks(step_deg: float = 5.0, step_m: float = 0.05, roll_deg: float = 15.0) -> list[tuple[float, float, float]]:
    """(elevation change rad, standoff change m, roll rad), nominal first, then by distance from it."""
    deltas = itertools.product([0, -1, 1, -2, 2], [0, 1, -1], [0, 1, -1, 2, -2])
    ordered = sorted(deltas, key=lambda d: abs(d[0]) + abs(d[1]) + abs(d[2]))
    return [(np.radians(e * step_deg), s * step_m, np.radians(r * roll_deg)) for e, s, r in ordered]


def plan_views(arm: Arm, T_world_base: np.ndarray, T_flange_camera: np.ndarray, target_world: np.ndarray,
               standoff_m: float, elevation_rad: float, iso_azimuth_rad: float,
               accept: Callable[[str, np.ndarray], bool]) -> dict[str, ViewPose]:
    """The three views of ``target_world`` drawn for an episode, or reachable ones near them.

    Args:
        arm: the arm; its IK is seeded view to view.
        T_world_base: robot base pose.
        T_flange_camera: the camera mount.
        target_world: (3,) the look-at point (the first block's centroid).
        standoff_m, elevation_rad: of all three views.
        iso_azimuth_rad: azimuth of the isometric views from the straight one.
        accept: ``accept(name, q)``: whether a reachable view may be used.

    Raises:
        UnreachableError: no view near one of the drawn ones is reachable and accepted.
    """
    azimuths = {"pos_iso": iso_azimuth_rad, "straight": 0.0, "neg_iso": -iso_azimuth_rad}
    views: dict[str, ViewPose] = {}
    q_seed = arm.rest_pose
    for name in VIEW_NAMES:
        # Seeded from the view before (the IK also tries the rest pose): short joint moves, and
        # the straight view, symmetric and folded near the base, converges far more often.
        for d_elevation, d_standoff, roll in _fallbacks():
            T_world_camera = view_pose(target_world, T_world_base, azimuths[name], elevation_rad + d_elevation,
                                       standoff_m + d_standoff, roll)
            q = arm.solve_ik(T_world_camera, T_flange_camera, q_seed)
            if q is None or not accept(name, q):
                continue
            views[name] = ViewPose(name, T_world_camera, q, float(azimuths[name]), float(elevation_rad + d_elevation),
                                   float(standoff_m + d_standoff), float(roll),
                                   bool(d_elevation == 0 and d_standoff == 0 and roll == 0))
            q_seed = q
            break
        else:
            raise UnreachableError(f"the arm reaches no {name} view of the block at "
                                   f"{np.round(target_world, 3).tolist()}")
    return views


def part_pixels(world: World, arm: Arm, camera: RGBDCamera, q: np.ndarray,
                part_mask: Callable[[SimCapture], np.ndarray], num_parts: int) -> np.ndarray:
    """(num_parts,) pixels of each part id below ``num_parts`` the camera would show with the arm at
    ``q`` (rendered noise-free); the arm is put back where it was."""
    saved = arm.joint_positions()
    arm.reset_joints(q)
    camera.follow_mount(world)
    mask = part_mask(_render_capture(world, camera))
    arm.reset_joints(saved)
    return np.bincount(mask[mask >= 0], minlength=num_parts)[:num_parts]


def _render_capture(world: World, camera: RGBDCamera) -> SimCapture:
    """A noise-free capture at the camera's current pose (for planning)."""
    images = camera.render(world, segmentation=True)
    frame = RGBDFrame(images.color, images.depth, camera.intrinsics, world.time, "", camera.T_world_camera)
    return SimCapture(frame, images.depth, images.instance_mask, images.link_mask, {}, images.color)
