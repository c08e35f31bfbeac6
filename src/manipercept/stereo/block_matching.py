"""Seed 003's Algorithm 2: an object's position from a block-matching disparity map.

The disparity range comes from Algorithm 1's matches (min..max, rounded out to multiples of
16 as StereoBM needs); OpenCV's StereoBM (SAD, block 11, uniqueness 25, the paper's values)
computes the disparity; its mean over the object's segmentation mask gives Z = f B / d (Eq. 5),
and X, Y follow from Eq. 9 at the mask's centroid pixel. Rectified left camera frame, metres.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

import cv2
import numpy as np

from manipercept.core.camera import CameraIntrinsics
from manipercept.core.config import ConfigRule, Range
from manipercept.stereo.dense import RegionDisparity, crop_pair
from manipercept.stereo.geometry import points_from_disparity


@dataclass(frozen=True)
class BlockMatchingConfig:
    """StereoBM with the paper's block size and uniqueness threshold.

    Attributes:
        block_size: SAD window side, pixels (odd).
        uniqueness_ratio: percent by which the best SAD must beat the second best.
        texture_threshold: minimum texture of a block (OpenCV's default).
    """

    block_size: Annotated[int, Range(5, 255)] = 11
    uniqueness_ratio: Annotated[int, Range(0, 100)] = 25
    texture_threshold: Annotated[int, Range(0, 10**6)] = 10

    def __post_init__(self) -> None:
        if self.block_size % 2 == 0:
            raise ConfigRule(("block_size",), f"block_size must be odd, got {self.block_size}")


@dataclass(frozen=True)
class BlockMatchingEstimate:
    """Algorithm 2's result.

    Attributes:
        position: (3,) float64 metres in the rectified left camera frame, or None.
        disparity_mean: mean valid disparity inside the mask, pixels (NaN when none).
        valid_pixels: mask pixels with a valid disparity.
        mask_pixels: pixels of the mask (inside the box).
    """

    position: np.ndarray | None
    disparity_mean: float
    valid_pixels: int
    mask_pixels: int


def search_range(disparity_min: float, disparity_max: float) -> tuple[int, int]:
    """(min_disparity, num_disparities) covering [min, max], rounded out to multiples of 16."""
    low = int(np.floor(disparity_min / 16.0)) * 16
    high = int(np.ceil(disparity_max / 16.0)) * 16
    return low, max(high - low, 16)


def block_matching_disparity(left_grey: np.ndarray, right_grey: np.ndarray, box: np.ndarray,
                             disparity_range: tuple[float, float],
                             config: BlockMatchingConfig = BlockMatchingConfig()) -> RegionDisparity:
    """StereoBM disparity of the left image inside ``box`` (x0, y0, x1, y1 px), NaN invalid.

    Only the box's rows and the columns the rounded disparity range needs are matched (see
    ``dense.crop_pair``): on a 2048 x 2048 frame that is a few percent of the full map, with
    the same values inside the box.
    """
    min_disparity, num_disparities = search_range(*disparity_range)
    pair = crop_pair(left_grey, right_grey, box, min_disparity, num_disparities, config.block_size // 2)
    matcher = cv2.StereoBM.create(numDisparities=num_disparities, blockSize=config.block_size)
    matcher.setUniquenessRatio(config.uniqueness_ratio)
    matcher.setTextureThreshold(config.texture_threshold)
    matcher.setSpeckleWindowSize(0)  # the paper's disparityBM has no speckle filter
    fixed = matcher.compute(pair.left, pair.right)
    disparity = fixed.astype(np.float32) / np.float32(16.0)
    disparity[fixed < 0] = np.nan
    return pair.box_disparity(disparity + np.float32(min_disparity))


def block_matching_position(region: RegionDisparity, mask: np.ndarray | None, intrinsics: CameraIntrinsics,
                            baseline: float) -> BlockMatchingEstimate:
    """Mean disparity over the mask -> Z (Eq. 5); X, Y at the mask's centroid pixel (Eq. 9).

    Args:
        region: disparity of the box.
        mask: bool, the region's shape: the object's pixels inside the box; None = the box.
        intrinsics: rectified left camera.
        baseline: metres.
    """
    if mask is None:
        mask = np.ones(region.disparity.shape, dtype=bool)
    valid = mask & np.isfinite(region.disparity)
    if not valid.any():
        return BlockMatchingEstimate(None, float("nan"), 0, int(mask.sum()))
    d = float(region.disparity[valid].mean())
    rows, cols = np.nonzero(mask)
    u, v = cols.mean() + region.x0, rows.mean() + region.y0
    position = points_from_disparity(u, v, d, intrinsics, baseline)
    return BlockMatchingEstimate(position, d, int(valid.sum()), int(mask.sum()))
