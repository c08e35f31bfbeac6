"""The pellet-bin chain (seed 004): laser scan (+ camera image) -> pellet poses and a pick order.

One scan: crop to the bin, condition (voxel grid, statistical outliers), normals and
curvature, region growing, Algorithm 1 per patch, Algorithm 2 for the patches the size
check did not qualify, one estimate per pellet, graspability, approachability, pick order.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated

import cv2
import numpy as np

from manipercept.core.config import ConfigRule, Range
from manipercept.core.records import RangeScan, RGBDFrame
from manipercept.core.timing import StageTimer
from manipercept.estimate.pellets import (
    ImageRefineConfig,
    PelletEstimate,
    PelletEstimateConfig,
    PelletGeometry,
    estimate_pellets,
    refine_with_image,
    suppress_duplicates,
)
from manipercept.manipulation.approachability import Approachability, BinGeometry, check_approach
from manipercept.segment.cloud_conditioning import condition_cloud, crop_to_bin
from manipercept.segment.region_growing import RegionGrowingConfig, estimate_normals, grow_regions

# Fewer qualified pellets than this share of at least MIN_ESTIMATES estimates: not these pellets.
MIN_QUALIFIED_SHARE = 0.25
MIN_ESTIMATES = 20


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
    wall_margin: Annotated[float, Range(0.0, 0.1)] = 0.002
    floor_margin: Annotated[float, Range(0.0, 0.1)] = 0.0015
    voxel_size: Annotated[float, Range(0.0001, 0.1)] = 0.001
    outlier_neighbours: Annotated[int, Range(1, 1000)] = 16
    outlier_std_ratio: Annotated[float, Range(0.1, 100.0)] = 2.0
    growing: RegionGrowingConfig = field(default_factory=RegionGrowingConfig)
    pellet: PelletGeometry = field(default_factory=PelletGeometry)
    estimate: PelletEstimateConfig = field(default_factory=PelletEstimateConfig)
    image: ImageRefineConfig = field(default_factory=ImageRefineConfig)
    image_refinement: bool = True
    cup_radius: Annotated[float, Range(0.0005, 0.1)] = 0.004
    rod_radius: Annotated[float, Range(0.0, 0.1)] = 0.008
    max_reroute: Annotated[float, Range(0.0, 1.5708)] = float(np.radians(15.0))
    toward_sensor: Annotated[tuple[float, float, float], Range(-1.0, 1.0)] = (0.0, 0.0, 1.0)

    def __post_init__(self) -> None:
        if abs(float(np.linalg.norm(self.toward_sensor)) - 1.0) > 1e-6:
            raise ConfigRule(("toward_sensor",), f"toward_sensor must be a unit vector, got {self.toward_sensor}")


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


class PelletBinPipeline:
    """Scan (+ image) -> pellets in pick order; one instance serves many scans, timing each."""

    def __init__(self, config: PelletBinPipelineConfig = PelletBinPipelineConfig(), timer: StageTimer | None = None):
        self.config = config
        self.timer = timer or StageTimer()
        self.toward = np.asarray(config.toward_sensor, dtype=np.float64)

    def process(self, scan: RangeScan, image: RGBDFrame | None = None) -> PelletScanResult:
        """Pellet poses of one scan.

        Args:
            scan: the range scan (its points carried into the world frame by its poses).
            image: optional camera image for Algorithm 2: ``color`` (H, W, 3) RGB or (H, W) grey
                uint8, with ``intrinsics`` and ``T_world_camera`` (needed); ``depth`` is not
                used (None for a colour camera).
        """
        config, timer = self.config, self.timer
        start = {name: len(samples) for name, samples in timer.samples_ms.items()}
        with timer.stage("crop"):
            points_world = scan.points_world()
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
            if image.T_world_camera is None:
                raise ValueError("image refinement needs the camera's pose (image.T_world_camera)")
            with timer.stage("image"):
                color = image.color  # once to grey, not per patch
                grey = color if color.ndim == 2 else cv2.cvtColor(color, cv2.COLOR_RGB2GRAY)
                # The paper's Algorithm 2 is for what the size check did not qualify.
                estimates = [refined for estimate, patch in zip(estimates, patches)
                             for refined in ([estimate] if estimate.status == "qualified" else
                                             refine_with_image(estimate, points[patch], grey, image.intrinsics,
                                                               image.T_world_camera, config.pellet, config.image))]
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
                                                          -float(pellets[i].center @ self.toward)))

    def _timings(self, start: dict[str, int]) -> dict[str, float]:
        """Milliseconds of the stages this call ran (the timer keeps every call's samples)."""
        return {name: float(sum(samples[start.get(name, 0):])) for name, samples in self.timer.samples_ms.items()
                if len(samples) > start.get(name, 0)}


def pellet_warnings(result: PelletScanResult, radius: float) -> list[str]:
    """A warning when few of the scan's patches fit the pellet's size: not a bin of these pellets.

    Returns:
        One sentence when at least ``MIN_ESTIMATES`` pellets were estimated and fewer than
        ``MIN_QUALIFIED_SHARE`` of them passed the size check ("qualified"), else nothing.
    """
    qualified = sum(p.status == "qualified" for p in result.pellets)
    if len(result.pellets) < MIN_ESTIMATES or qualified >= MIN_QUALIFIED_SHARE * len(result.pellets):
        return []
    return [f"only {qualified} of {len(result.pellets)} estimates fit a pellet of radius {1000 * radius:g} mm: no bin "
            "of such pellets found (the other 'pellets' are patches of something else)"]
