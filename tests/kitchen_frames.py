"""Rendered cabinet fronts for the kitchen-fronts tests: a frame, its detections and the truth.

A drawer or a door of ``sim/models/cabinets.py`` in front of a Kinect-like 640x480 camera.
Detections come from the rendered segmentation: the front detection is the moving link's
mask (handle included, as an instance mask of the front would be); the handle detection is
the part of that link that stands out of the panel's face (the handle and its posts), read in
the link frame from the true depth. Truth: the joint axis, the front's outer face and the
handle bar's center, in the world frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from manipercept.core.camera import CameraIntrinsics, depth_to_point_map
from manipercept.core.records import Detection, RGBDFrame
from manipercept.core.se3 import apply, invert, look_at, make_T
from manipercept.sim.camera import RGBDCamera
from manipercept.sim.models.cabinets import CabinetConfig, door, drawer
from manipercept.sim.noise import DepthNoiseConfig
from manipercept.sim.world import World

INTRINSICS = CameraIntrinsics.from_fov(640, 480, np.radians(45.0))


@dataclass(frozen=True)
class FrontTruth:
    """World-frame truth of the one front in a rendered frame."""

    kind: str
    axis_point: np.ndarray
    axis_direction: np.ndarray
    plane_point: np.ndarray
    plane_normal: np.ndarray
    handle_position: np.ndarray


def _box(mask: np.ndarray) -> np.ndarray:
    rows, cols = np.nonzero(mask)
    return np.array([cols.min(), rows.min(), cols.max() + 1, rows.max() + 1], dtype=np.float64)


def render_front(kind: str, hinge_side: str = "left", standoff: float = 1.0, view_yaw_deg: float = 0.0,
                 opening: float = 0.0, noise: bool = False, seed: int = 0, size=(0.40, 0.45, 0.60),
                 neighbours: bool = False) -> tuple[RGBDFrame, list[Detection], FrontTruth]:
    """Renders one drawer ("prismatic") or door ("revolute") and returns frame, detections, truth.

    The cabinet faces the world's -x at x = 1 m; the camera stands ``standoff`` from its front,
    raised 0.5 / 1.1 of it, ``view_yaw_deg`` around the vertical, looking at the front's center.
    ``neighbours`` puts a unit on either side, flush with the carcass (a kitchen row).
    """
    config = CabinetConfig(position=(1.0, 0.0, 0.0), yaw_rad=float(np.pi), size=size, hinge_side=hinge_side,
                           opening=opening)
    with World(seed=seed) as world:
        model = (drawer if kind == "prismatic" else door)(world, config)
        if neighbours:
            for side in (-1.0, 1.0):
                world.add_box((size[0] / 2, 0.15, size[2] / 2),
                              make_T(None, [1.0, side * (size[1] / 2 + 0.151), size[2] / 2]), mass=0.0,
                              color=(0.85, 0.85, 0.8, 1.0), label="unit")
        link, joint = ("drawer", "drawer_slide") if kind == "prismatic" else ("door", "hinge")
        front_x = 1.0 - size[0] / 2 - config.panel_thickness
        center = np.array([front_x, 0.0, size[2] / 2])
        yaw = np.radians(view_yaw_deg)
        eye = center + standoff * np.array([-np.cos(yaw), np.sin(yaw), 0.0]) + [0.0, 0.0, 0.5]
        eye = center + standoff * (eye - center) / np.linalg.norm(eye - center)
        depth_noise = DepthNoiseConfig() if noise else None
        camera = RGBDCamera(INTRINSICS, look_at(eye, center), noise=depth_noise)
        capture = camera.capture(world, np.random.default_rng(seed))
        axis = model.joint_axis_world(world, joint)
        T_world_link = model.T_world_link(world, link)
        handle = model.part_centroids_world(world)[f"{link}_handle"]
        normal = T_world_link[:3, 0].copy()
    assert capture.instance_mask is not None and capture.link_mask is not None
    link_pixels = (capture.instance_mask == model.body_id) & (capture.link_mask == model.link_index[link])
    # Handle pixels: the link's points in front of the panel's outer face (link x > thickness).
    points = depth_to_point_map(capture.depth_true, INTRINSICS).reshape(-1, 3)
    in_link = apply(invert(T_world_link) @ capture.frame.T_world_camera, points).reshape(480, 640, 3)
    with np.errstate(invalid="ignore"):
        handle_pixels = link_pixels & (in_link[..., 0] > config.panel_thickness + 1e-3)
    label = "front_translational" if kind == "prismatic" else "front_rotational"
    detections = [Detection(_box(link_pixels), label, 1.0, link_pixels),
                  Detection(_box(handle_pixels), "handle", 1.0, handle_pixels)]
    plane_point = apply(T_world_link, [config.panel_thickness, 0.0, 0.0])
    truth = FrontTruth(kind, axis.point_world, axis.direction_world, plane_point, normal, handle)
    return capture.frame, detections, truth
