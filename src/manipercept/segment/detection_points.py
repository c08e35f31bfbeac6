"""An object's points from its detection: the mask (or the box) on the organized point map.

Mask edges carry the depth sensor's worst errors (flying pixels, mixed foreground and
background), so the mask is eroded first. A box without a mask also frames the object's
support, the background and its neighbours; ``segment/box_points.py`` separates the object
from them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Annotated

import cv2
import numba
import numpy as np

from manipercept.core.config import PIXEL_COUNT, Range
from manipercept.core.records import Detection
from manipercept.segment.box_points import BoxPointsConfig, box_object_points


class SkipReason(StrEnum):
    """Why a detection gave no object points (reported, never raised)."""

    OUTSIDE_IMAGE = "box outside the image"
    EMPTY_BOX = "empty box"
    NO_DEPTH = "no valid depth in the box"
    TOO_FEW_POINTS = "too few points"
    # An estimate checked against its box (estimate/box_check.py):
    CENTROID_OUTSIDE_BOX = "centroid reprojects outside the box"
    CENTROID_DEPTH_OUTSIDE_RANGE = "centroid depth outside the object's depth range"
    BOX_TOO_LARGE = "oriented box larger than the box allows at its depth"


@dataclass(frozen=True)
class ObjectPointsConfig:
    """Attributes:
    mask_erosion_px: pixels removed from the mask's edge before taking points.
    box: how the object is found in a box without a mask (segment/box_points.py).
    min_points: fewer valid points than this and the detection is skipped.
    """

    mask_erosion_px: Annotated[int, Range(0, 50)] = 2
    box: BoxPointsConfig = field(default_factory=BoxPointsConfig)
    min_points: Annotated[int, Range(4, PIXEL_COUNT.maximum)] = 20


def box_pixels(box: np.ndarray, height: int, width: int) -> tuple[int, int, int, int] | SkipReason:
    """Integer pixels (c0, r0, c1, r1) a box touches, clipped to the image, or why there are none."""
    x0, y0, x1, y1 = box
    if not np.all(np.isfinite(box)) or x1 <= x0 or y1 <= y0:
        return SkipReason.EMPTY_BOX
    if x1 <= 0 or y1 <= 0 or x0 >= width or y0 >= height:
        return SkipReason.OUTSIDE_IMAGE
    c0, r0 = max(int(np.floor(x0)), 0), max(int(np.floor(y0)), 0)
    c1, r1 = min(int(np.ceil(x1)), width), min(int(np.ceil(y1)), height)
    if c1 <= c0 or r1 <= r0:
        return SkipReason.EMPTY_BOX
    return c0, r0, c1, r1


def object_points(point_map: np.ndarray, detection: Detection,
                  config: ObjectPointsConfig = ObjectPointsConfig()) -> tuple[np.ndarray, SkipReason | None]:
    """(N, 3) camera-frame points of the detected object, or an empty array and the reason.

    Args:
        point_map: (H, W, 3) organized points, NaN where there is no depth.
        detection: box in pixels and optional (H, W) mask.
        config: erosion and limits.
    """
    points, reason, _ = object_points_and_support(point_map, detection, config)
    return points, reason


def object_points_and_support(point_map: np.ndarray, detection: Detection,
                              config: ObjectPointsConfig = ObjectPointsConfig(),
                              ) -> tuple[np.ndarray, SkipReason | None, np.ndarray | None]:
    """As :func:`object_points`, with the (3,) camera-frame normal of the support the object
    stands on (toward the camera) when a box without a mask found one, else None."""
    height, width = point_map.shape[:2]
    pixels = box_pixels(detection.box, height, width)
    if isinstance(pixels, SkipReason):
        return np.empty((0, 3), np.float32), pixels, None
    c0, r0, c1, r1 = pixels
    window = point_map[r0:r1, c0:c1]
    up = None
    if detection.mask is not None and detection.mask.shape == (height, width):
        region: np.ndarray = detection.mask[r0:r1, c0:c1].view(np.uint8)
        if config.mask_erosion_px > 0:
            size = 2 * config.mask_erosion_px + 1
            region = cv2.erode(region, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size)))
        points = _masked_points(window, region)
        if len(points) == 0 and not np.isfinite(window[..., 2]).any():
            return points, SkipReason.NO_DEPTH, None
    else:
        if not np.isfinite(window[..., 2]).any():
            return np.empty((0, 3), np.float32), SkipReason.NO_DEPTH, None
        found = box_object_points(point_map, pixels, config.box)
        points = found.points
        up = None if found.plane is None else found.plane[:3]
    if len(points) < config.min_points:
        return np.empty((0, 3), np.float32), SkipReason.TOO_FEW_POINTS, None
    return points, None, up


@numba.njit(cache=True)
def _masked_points(window: np.ndarray, region: np.ndarray) -> np.ndarray:
    """Points of ``window`` (h, w, 3) under a nonzero ``region`` (h, w) with finite depth.

    Compiled, and reading the point map only under the mask: numpy's boolean gather copies
    the strided window first and costs 0.1-0.3 ms for a rod's tall, thin box.
    """
    points = np.empty((np.count_nonzero(region), 3), window.dtype)
    count = 0
    for r in range(region.shape[0]):
        for c in range(region.shape[1]):
            if region[r, c] and np.isfinite(window[r, c, 2]):
                points[count, 0], points[count, 1], points[count, 2] = window[r, c, 0], window[r, c, 1], window[r, c, 2]
                count += 1
    return points[:count]
