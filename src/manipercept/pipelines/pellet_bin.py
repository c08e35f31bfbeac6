"""The pellet-bin chain (seed 004): laser scan (+ camera image) -> pellet poses and a pick order.

One scan: crop to the bin, condition (voxel grid, statistical outliers), normals and
curvature, region growing, Algorithm 1 per patch, Algorithm 2 for the patches the size
check did not qualify, one estimate per pellet, graspability, approachability, pick order.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
import open3d as o3d

from manipercept.estimate.pellets import (
    ImageRefineConfig,
    PelletEstimate,
    PelletEstimateConfig,
    PelletGeometry,
    estimate_pellets,
    refine_with_image,
    suppress_duplicates,
)
from manipercept.core.camera import CameraIntrinsics
from manipercept.core.timing import StageTimer
from manipercept.manipulation.approachability import Approachability, BinGeometry, check_approach
from manipercept.segment.region_growing import RegionGrowingConfig, estimate_normals, grow_regions


@dataclass(frozen=True)
class PelletBinPipelineConfig:
    """Attributes:
    bin_geometry: the bin (inner rectangle, floor, wall top), world frame.
    wall_margin: metres; the crop keeps points this far inside the walls (their inner faces
        and the scanner's mixed pixels at the rim go).
    floor_margin: metres; points this close above the floor are floor.
    voxel_size: metres; the voxel grid that evens the sampling density.
    outlier_neighbours: k of the statistical outlier removal.
    outlier_std_ratio: points whose mean neighbour distance exceeds the mean by this many
        standard deviations go.
    growing: normals and region growing (k, distance, normal angle, seed curvature).
    pellet: the known pellet (radius, height range).
    estimate: Algorithm 1 (flat / cylindrical curvature, size tolerance, fit).
    image: Algorithm 2 (ROI, circle and edge search).
    image_refinement: run Algorithm 2 on occluded and merged patches when an image is given.
    cup_radius: metres; a patch narrower than the suction cup's diameter is not graspable.
    rod_radius: metres; the gripper rod of the approachability check.
    max_reroute: radians; the largest tilt toward vertical a re-routed approach may take.
    toward_sensor: unit direction toward the scanner, world frame.
    """

    bin_geometry: BinGeometry = field(default_factory=BinGeometry)
    wall_margin: float = 0.002
    floor_margin: float = 0.0015
    voxel_size: float = 0.001
    outlier_neighbours: int = 16
    outlier_std_ratio: float = 2.0
    growing: RegionGrowingConfig = field(default_factory=RegionGrowingConfig)
    pellet: PelletGeometry = field(default_factory=PelletGeometry)
    estimate: PelletEstimateConfig = field(default_factory=PelletEstimateConfig)
    image: ImageRefineConfig = field(default_factory=ImageRefineConfig)
    image_refinement: bool = True
    cup_radius: float = 0.004
    rod_radius: float = 0.008
    max_reroute: float = float(np.radians(15.0))
    toward_sensor: tuple[float, float, float] = (0.0, 0.0, 1.0)


@dataclass(frozen=True)
class PelletScanResult:
    """Attributes:
    pellets: one estimate per pellet, in pick order.
    approach: approachability of each pellet (same order).
    graspable: whether each pellet's patch holds the suction cup (same order).
    patch_count: patches region growing found.
    points_used: points after cropping and conditioning.
    timings_ms: milliseconds of each stage of this scan.
    """

    pellets: list[PelletEstimate]
    approach: list[Approachability]
    graspable: list[bool]
    patch_count: int
    points_used: int
    timings_ms: dict[str, float]


def crop_to_bin(points_world: np.ndarray, bin_geometry: BinGeometry, wall_margin: float,
                floor_margin: float) -> np.ndarray:
    """(N,) bool: points inside the bin's walls (less a margin), above its floor (plus a margin)."""
    (x0, y0), (x1, y1) = bin_geometry.inner_min, bin_geometry.inner_max
    x, y, z = points_world[:, 0], points_world[:, 1], points_world[:, 2]
    return ((x > x0 + wall_margin) & (x < x1 - wall_margin) & (y > y0 + wall_margin) & (y < y1 - wall_margin)
            & (z > bin_geometry.floor_z + floor_margin))


def condition_cloud(points: np.ndarray, voxel_size: float, outlier_neighbours: int,
                    outlier_std_ratio: float) -> np.ndarray:
    """Voxel grid (even density), then statistical outlier removal, both Open3D's.

    22k points of a 125-pellet scan: the voxel grid 5-7 ms (a numpy grid takes 3 ms: not
    worth its code), the outlier removal 26 ms with its own k-NN search (SciPy's k-NN alone
    takes 50 ms).

    Returns:
        (M, 3) voxel centroids that pass the outlier test.
    """
    if len(points) == 0:
        return points
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)).voxel_down_sample(voxel_size)
    if len(cloud.points) > outlier_neighbours:
        cloud, _ = cloud.remove_statistical_outlier(outlier_neighbours, outlier_std_ratio)
    return np.asarray(cloud.points)


class PelletBinPipeline:
    """Scan (+ image) -> pellets in pick order; one instance serves many scans, timing each."""

    def __init__(self, config: PelletBinPipelineConfig = PelletBinPipelineConfig(), timer: StageTimer | None = None):
        self.config = config
        self.timer = timer or StageTimer()
        self.toward = np.asarray(config.toward_sensor, dtype=np.float64)

    def process(self, points_world: np.ndarray, image: np.ndarray | None = None,
                intrinsics: CameraIntrinsics | None = None,
                T_world_camera: np.ndarray | None = None) -> PelletScanResult:
        """Pellet poses of one scan.

        Args:
            points_world: (N, 3) finite scan points, world frame.
            image: optional (H, W) grey or (H, W, 3) RGB uint8 image for Algorithm 2.
            intrinsics: the image's camera (needed with ``image``).
            T_world_camera: (4, 4) the camera's pose (needed with ``image``).
        """
        config, timer = self.config, self.timer
        start = {name: len(samples) for name, samples in timer.samples_ms.items()}
        with timer.stage("crop"):
            points = points_world[crop_to_bin(points_world, config.bin_geometry, config.wall_margin,
                                              config.floor_margin)]
        with timer.stage("condition"):
            points = condition_cloud(points, config.voxel_size, config.outlier_neighbours, config.outlier_std_ratio)
        if len(points) < config.growing.normal_neighbours:
            return PelletScanResult([], [], [], 0, len(points), self._timings(start))
        with timer.stage("normals"):
            surface = estimate_normals(points, config.growing.normal_neighbours, self.toward)
        with timer.stage("region_growing"):
            patches = grow_regions(surface, config.growing)
        with timer.stage("estimate"):
            estimates = estimate_pellets(points, surface, patches, config.pellet, config.estimate, self.toward)
        if image is not None and config.image_refinement:
            if intrinsics is None or T_world_camera is None:
                raise ValueError("image refinement needs the camera's intrinsics and pose")
            with timer.stage("image"):
                grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)  # once, not per patch
                # The paper's Algorithm 2 is for what the size check did not qualify.
                estimates = [refined for estimate, patch in zip(estimates, patches)
                             for refined in ([estimate] if estimate.status == "qualified" else
                                             refine_with_image(estimate, points[patch], grey, intrinsics,
                                                               T_world_camera, config.pellet, config.image))]
        with timer.stage("select"):
            pellets = suppress_duplicates(estimates, config.pellet.radius)  # a top and a side of one pellet
            approach = [check_approach(p.surface_point, p.approach_normal, config.bin_geometry, config.rod_radius,
                                       config.max_reroute) for p in pellets]
            graspable = [bool(p.extent.min() >= 2 * config.cup_radius) for p in pellets]  # the cup fits the patch
            order = self._pick_order(pellets, approach, graspable)
        return PelletScanResult([pellets[i] for i in order], [approach[i] for i in order],
                                [graspable[i] for i in order], len(patches), len(points), self._timings(start))

    def _pick_order(self, pellets: list[PelletEstimate], approach: list[Approachability],
                    graspable: list[bool]) -> list[int]:
        """Pickable (approachable and graspable) first, then qualified, then highest first."""
        return sorted(range(len(pellets)), key=lambda i: (not (approach[i].approachable and graspable[i]),
                                                          pellets[i].status != "qualified",
                                                          -float(pellets[i].centre @ self.toward)))

    def _timings(self, start: dict[str, int]) -> dict[str, float]:
        """Milliseconds of the stages this call ran (the timer keeps every call's samples)."""
        return {name: float(sum(samples[start.get(name, 0):])) for name, samples in self.timer.samples_ms.items()
                if len(samples) > start.get(name, 0)}
