"""One entry point for an object's 3-D position from a rectified pair and its detection.

Methods, chosen by name through ``get_locator``:

- ``feature``: seed 003's Algorithm 1, the mean of feature-match positions (the visible
  surface, not the centroid).
- ``block_matching``: seed 003's Algorithm 2, StereoBM over Algorithm 1's disparity range,
  mean disparity over the mask.
- ``dense`` (default): region-restricted SGBM over a prior disparity range, then the cube's
  top face, center and edge give its centroid (``cube.fit_cube``).

Positions are in the rectified left camera frame (OpenCV axes, metres).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Annotated, Literal

import numpy as np

from manipercept.core.camera import CameraIntrinsics
from manipercept.core.config import ConfigRule, Range
from manipercept.core.records import Detection
from manipercept.core.timing import StageTimer
from manipercept.stereo.block_matching import (
    BlockMatchingConfig,
    BlockMatchingEstimate,
    block_matching_disparity,
    block_matching_position,
)
from manipercept.stereo.cube import CubeConfig, CubeEstimate, fit_cube
from manipercept.stereo.dense import RegionDisparity, SGBMConfig, region_disparity, to_grey
from manipercept.stereo.features import FeatureConfig, FeatureEstimate, feature_position
from manipercept.stereo.geometry import disparity_from_depth

DensePrior = Literal["geometry", "features"]
# A method's own estimate, when it got that far.
LocateDetail = FeatureEstimate | BlockMatchingEstimate | CubeEstimate | None


@dataclass(frozen=True)
class LocateConfig:
    """Configuration of every method.

    Attributes:
        depth_range_m: (nearest, farthest) depth a workpiece's surface can have, metres: the
            cube tops to the belt of the rig's geometry (cameras 0.45-0.7 m above the belt,
            cubes up to 50 mm). Gives Algorithm 1's right search window (f B / nearest) and
            the dense method's geometric disparity prior.
        dense_prior: disparity range of the dense method: "geometry" (from
            ``depth_range_m``, free) or "features" (Algorithm 1's match range widened by
            ``prior_margin_px``; narrower, but costs Algorithm 1's time).
        prior_margin_px: widening of Algorithm 1's range for the dense method, pixels.
        dense_box_margin_px: the detection box grown by this for dense matching, so the
            object's border is not the matched region's border.
        features: Algorithm 1.
        block_matching: Algorithm 2's StereoBM.
        sgbm: the dense matcher.
        cube: the top face and the centroid (``cube.known_edge`` for known workpieces).
    """

    depth_range_m: Annotated[tuple[float, float], Range(0.01, 100.0)] = (0.38, 0.75)
    dense_prior: DensePrior = "geometry"
    prior_margin_px: Annotated[float, Range(0.0, 1000.0)] = 4.0
    dense_box_margin_px: Annotated[int, Range(0, 1000)] = 4
    features: FeatureConfig = field(default_factory=FeatureConfig)
    block_matching: BlockMatchingConfig = field(default_factory=BlockMatchingConfig)
    sgbm: SGBMConfig = field(default_factory=SGBMConfig)
    cube: CubeConfig = field(default_factory=CubeConfig)

    def __post_init__(self) -> None:
        near, far = self.depth_range_m
        if not near < far:
            raise ConfigRule(("depth_range_m",), f"depth_range_m is (near, far): {near} must be below {far}")


@dataclass(frozen=True)
class LocateResult:
    """An object's position and how it was reached.

    Attributes:
        position: (3,) float64 metres in the rectified left camera frame, or None.
        reason: why there is no position (None when there is one).
        method: the method's name.
        times_ms: wall-clock milliseconds per stage, in order.
        detail: the method's own estimate (FeatureEstimate, BlockMatchingEstimate or
            CubeEstimate), when it got that far.
    """

    position: np.ndarray | None
    reason: str | None
    method: str
    times_ms: dict[str, float]
    detail: LocateDetail = None


@dataclass(frozen=True)
class StereoInput:
    """A rectified pair as the methods use it: (H, W) uint8 grey images and the geometry."""

    left_grey: np.ndarray
    right_grey: np.ndarray
    intrinsics: CameraIntrinsics
    baseline: float

    def disparity_of_depth(self, depth: float) -> float:
        return disparity_from_depth(depth, self.intrinsics.fx, self.baseline)


# A method: (pair, detection, config, timer) -> (position or None, reason or None, detail).
Locator = Callable[[StereoInput, Detection, LocateConfig, StageTimer],
                   tuple[np.ndarray | None, str | None, LocateDetail]]


def locate(left_rect: np.ndarray, right_rect: np.ndarray, intrinsics: CameraIntrinsics, baseline: float,
           detection: Detection, method: str = "dense", config: LocateConfig = LocateConfig()) -> LocateResult:
    """An object's 3-D position from a rectified pair and its detection in the left image.

    Args:
        left_rect, right_rect: (H, W, 3) uint8 RGB or (H, W) uint8 grey rectified images.
        intrinsics: rectified left camera.
        baseline: metres; the right camera sits at +baseline along the left camera's x.
        detection: box (and optional (H, W) mask) in the left image.
        method: "feature", "block_matching" or "dense".
        config: every method's parameters.
    """
    locator = get_locator(method)
    if left_rect.shape != right_rect.shape:
        raise ValueError(f"left image is {left_rect.shape}, right {right_rect.shape}")
    if detection.mask is not None and detection.mask.shape != left_rect.shape[:2]:
        raise ValueError(f"mask is {detection.mask.shape}, image {left_rect.shape[:2]}")
    height, width = left_rect.shape[:2]
    x0, y0, x1, y1 = detection.box
    if min(x1, width) - max(x0, 0) < 1 or min(y1, height) - max(y0, 0) < 1:
        return LocateResult(None, "box outside the image", method, {})
    timer = StageTimer()
    with timer.stage("grey"):
        pair = StereoInput(to_grey(left_rect), to_grey(right_rect), intrinsics, float(baseline))
    position, reason, detail = locator(pair, detection, config, timer)
    # Every stage runs once per call: its one sample is its time.
    times_ms = {name: samples[-1] for name, samples in timer.samples_ms.items()}
    return LocateResult(position, reason, method, times_ms, detail)


def get_locator(method: str) -> Locator:
    """The method of that name; ValueError naming the choices otherwise."""
    if method not in LOCATORS:
        raise ValueError(f"unknown method {method!r}; choose one of {', '.join(LOCATORS)}")
    return LOCATORS[method]


def _feature(pair: StereoInput, detection: Detection, config: LocateConfig, timer: StageTimer):
    with timer.stage("features"):
        estimate = feature_position(pair.left_grey, pair.right_grey, pair.intrinsics, pair.baseline, detection.box,
                                    pair.disparity_of_depth(config.depth_range_m[0]), config.features)
    return estimate.position, None if estimate.matches else "no feature matches", estimate


def _block_matching(pair: StereoInput, detection: Detection, config: LocateConfig, timer: StageTimer):
    position, reason, features = _feature(pair, detection, config, timer)
    if position is None:
        return None, f"{reason}: no disparity range", features
    with timer.stage("disparity"):
        region = block_matching_disparity(pair.left_grey, pair.right_grey, detection.box, features.disparity_range,
                                          config.block_matching)
    with timer.stage("position"):
        estimate = block_matching_position(region, _region_mask(detection, region), pair.intrinsics, pair.baseline)
    return estimate.position, None if estimate.valid_pixels else "no valid disparity in the mask", estimate


def _dense(pair: StereoInput, detection: Detection, config: LocateConfig, timer: StageTimer):
    if config.dense_prior == "features":
        position, reason, features = _feature(pair, detection, config, timer)
        if position is None:
            return None, f"{reason}: no disparity range", features
        low, high = features.disparity_range
        disparity_range = (low - config.prior_margin_px, high + config.prior_margin_px)
    else:
        near, far = config.depth_range_m
        disparity_range = (pair.disparity_of_depth(far), pair.disparity_of_depth(near))
    margin = config.dense_box_margin_px
    box = detection.box + np.array([-margin, -margin, margin, margin])
    with timer.stage("disparity"):
        region = region_disparity(pair.left_grey, pair.right_grey, box, disparity_range, config.sgbm)
    with timer.stage("cube"):
        estimate = fit_cube(region, _region_mask(detection, region), pair.intrinsics, pair.baseline, config.cube,
                            images=(pair.left_grey, pair.right_grey))
    if estimate is None:
        reason = "no valid disparity" if not np.isfinite(region.disparity).any() else "no top face found"
        return None, reason, None
    return estimate.centroid, None, estimate


LOCATORS: dict[str, Locator] = {"feature": _feature, "block_matching": _block_matching, "dense": _dense}


def _region_mask(detection: Detection, region: RegionDisparity) -> np.ndarray | None:
    """The detection's mask on the region's grid (None without a mask)."""
    if detection.mask is None:
        return None
    h, w = region.disparity.shape
    return detection.mask[region.y0:region.y0 + h, region.x0:region.x0 + w]

