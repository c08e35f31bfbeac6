"""Synthetic pellet scenes for the pellet-bin tests: heaps, hand-placed pellets, camera images.

The heap and the top-down scan come from ``manipercept.sim.pellet_heap``, the scoring against
the truth from ``manipercept.bench.pellet_bin`` (the benchmark runs on the same scans, and
installed code cannot import the tests); this module adds the camera image and hand-placed
scenes.
"""

from __future__ import annotations

import numpy as np

from manipercept.bench.pellet_bin import score_poses
from manipercept.core import CameraIntrinsics
from manipercept.core.se3 import apply, invert, look_at
from manipercept.manipulation.approachability import BinGeometry
from manipercept.sim.pellet_heap import HEAP_BIN, PelletHeap, pellet_heap, ray_cylinder, scan_top_down

__all__ = ["HEAP_BIN", "PelletHeap", "camera_over_bin", "pellet_heap", "placed_pellets", "render_image",
           "score_poses", "scan_top_down"]

FLOOR_GREY = 150.0


def placed_pellets(centers, axes, radius: float = 0.006, height: float = 0.0155, seed: int = 0,
                   bin_geometry: BinGeometry = HEAP_BIN) -> PelletHeap:
    """The scan of pellets at given poses (all of one size)."""
    centers = np.asarray(centers, dtype=np.float64).reshape(-1, 3)
    axes = np.asarray(axes, dtype=np.float64).reshape(-1, 3)
    axes = axes / np.linalg.norm(axes, axis=1, keepdims=True)
    count = len(centers)
    return scan_top_down(centers, axes, np.full(count, radius), np.full(count, height), bin_geometry,
                         np.random.default_rng(seed))


def camera_over_bin(bin_geometry: BinGeometry = HEAP_BIN, width: int = 640, height: int = 512,
                    distance: float = 0.35) -> tuple[CameraIntrinsics, np.ndarray]:
    """A camera looking down at the bin's middle from slightly off its axis (T_world_camera)."""
    middle = np.array([*(0.5 * (np.array(bin_geometry.inner_min) + bin_geometry.inner_max)), bin_geometry.floor_z])
    T_world_camera = look_at(middle + np.array([0.02, 0.01, distance]), middle, up=np.array([0.0, 1.0, 0.0]))
    return CameraIntrinsics.from_fov(width, height, np.radians(26.0)), T_world_camera


def render_image(heap: PelletHeap, intrinsics: CameraIntrinsics, T_world_camera: np.ndarray,
                 noise: float = 2.0, seed: int = 0) -> np.ndarray:
    """(H, W) uint8 grey image: black pellets (Lambertian, head light) on a grey floor."""
    height, width = intrinsics.height, intrinsics.width
    u, v = np.meshgrid(np.arange(width), np.arange(height))
    rays = intrinsics.normalized_rays(np.column_stack([u.ravel(), v.ravel()]))
    directions = rays @ T_world_camera[:3, :3].T
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    origin = T_world_camera[:3, 3]
    nearest = (heap.bin_geometry.floor_z - origin[2]) / directions[:, 2]  # the floor plane
    shade = np.full(len(directions), FLOOR_GREY)
    T_camera_world = invert(T_world_camera)
    for center, axis, r, h in zip(heap.centers, heap.axes, heap.radii, heap.heights):
        corners = center + (0.5 * h + r) * np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
        pixels = intrinsics.project(apply(T_camera_world, corners))
        x0, y0 = np.clip(np.floor(pixels.min(axis=0)).astype(int), 0, [width - 1, height - 1])
        x1, y1 = np.clip(np.ceil(pixels.max(axis=0)).astype(int), 0, [width - 1, height - 1])
        cells = (np.arange(y0, y1 + 1)[:, None] * width + np.arange(x0, x1 + 1)[None, :]).ravel()
        t, _, normals = ray_cylinder(np.tile(origin, (len(cells), 1)), directions[cells], center, axis, r, h)
        closer = t < nearest[cells]
        nearest[cells[closer]] = t[closer]
        lit = np.clip(-(normals[closer] * directions[cells[closer]]).sum(axis=1), 0.0, 1.0)
        shade[cells[closer]] = 20.0 + 60.0 * lit
    image = shade + np.random.default_rng(seed).normal(0.0, noise, shade.shape)
    return np.clip(np.round(image), 0, 255).astype(np.uint8).reshape(height, width)
