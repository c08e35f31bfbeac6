"""An estimate checked against the box it came from, before it is written.

A detection's box bounds its object: the centroid must reproject inside the box, lie at the
depth of the object's own points, and the oriented box can be no larger than the box allows
at that depth (the box's width and height in pixels x depth / f, with a margin, and a depth
extent no more than a multiple of that): its longest side fits the diagonal of the box's
larger side and that depth extent, its middle side the box's own diagonal, and its extent
along the view ray the depth extent. A background surface leaking into a box, or a shape
fit that diverged, breaks one of these; the estimate is then skipped with the reason.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

import numpy as np

from manipercept.core.camera import CameraIntrinsics
from manipercept.core.config import Range, require_order
from manipercept.core.records import OrientedBox
from manipercept.segment.detection_points import SkipReason


@dataclass(frozen=True)
class BoxCheckConfig:
    """Attributes:
    depth_percentiles: the object's depth range: these percentiles of its points' depths.
    depth_margin_m: the centroid may lie this far outside that range (a shape fit's center
        lies behind the visible surface).
    size_margin: the box allows its size at the object's far depth times (1 + this).
    size_margin_px: and this many pixels more on each side (a tight box around a small object).
    depth_extent_ratio: the box's extent along the view ray may be at most this multiple of
        the larger side the box allows.
    """

    depth_percentiles: Annotated[tuple[float, float], Range(0.0, 100.0)] = (1.0, 99.0)
    depth_margin_m: Annotated[float, Range(0.0, 1.0)] = 0.02
    size_margin: Annotated[float, Range(0.0, 10.0)] = 0.25
    size_margin_px: Annotated[float, Range(0.0, 1000.0)] = 4.0
    depth_extent_ratio: Annotated[float, Range(0.01, 100.0)] = 1.5

    def __post_init__(self) -> None:
        require_order(self, "depth_percentiles")


@dataclass(frozen=True)
class BoxAllowance:
    """What a box allows an estimate, from the box and the object's camera-frame points.

    Attributes:
        box: (4,) x0, y0, x1, y1 pixels.
        depth_range: (near, far) metres, the object's depth percentiles.
        width: metres the box spans across at the far depth, margins included.
        height: metres the box spans down at the far depth, margins included.
        depth_extent: metres an estimate's box may span along the view ray.
    """

    box: np.ndarray
    depth_range: tuple[float, float]
    width: float
    height: float
    depth_extent: float

    @property
    def max_radius(self) -> float:
        """The largest cylinder radius the box allows (its diameter across the box's larger side)."""
        return 0.5 * max(self.width, self.height)


def box_allowance(box: np.ndarray, points_camera: np.ndarray, intrinsics: CameraIntrinsics,
                  config: BoxCheckConfig = BoxCheckConfig()) -> BoxAllowance:
    """The allowance of a detection's box for the (N, 3) camera-frame points taken from it."""
    x0, y0, x1, y1 = np.asarray(box, dtype=np.float64)
    near, far = (float(v) for v in np.percentile(points_camera[:, 2], config.depth_percentiles))
    grow = 1.0 + config.size_margin
    width = ((x1 - x0) * grow + 2 * config.size_margin_px) * far / intrinsics.fx
    height = ((y1 - y0) * grow + 2 * config.size_margin_px) * far / intrinsics.fy
    return BoxAllowance(np.array([x0, y0, x1, y1]), (near, far), width, height,
                        config.depth_extent_ratio * max(width, height))


def check_against_box(centroid_camera: np.ndarray, obb_camera: OrientedBox | None, allowance: BoxAllowance,
                      intrinsics: CameraIntrinsics, config: BoxCheckConfig = BoxCheckConfig()) -> SkipReason | None:
    """Why an estimate does not fit its box, or None when it does.

    Args:
        centroid_camera: (3,) the estimate's centroid in the camera frame.
        obb_camera: its oriented box in the camera frame (None: no box to check).
        allowance: the detection box's allowance (``box_allowance``).
        intrinsics: the camera that saw the box.
        config: margins.
    """
    x0, y0, x1, y1 = allowance.box
    near, far = allowance.depth_range
    z = float(centroid_camera[2])
    if not np.all(np.isfinite(centroid_camera)) or not near - config.depth_margin_m <= z <= far + config.depth_margin_m:
        return SkipReason.CENTROID_DEPTH_OUTSIDE_RANGE
    u, v = intrinsics.project(np.asarray(centroid_camera, dtype=np.float64)[None, :])[0]
    if not (x0 <= u <= x1 and y0 <= v <= y1):
        return SkipReason.CENTROID_OUTSIDE_BOX
    if obb_camera is not None:
        # Sides, not spans along the image axes: a minimal box turned in the image plane spans
        # up to 1.4x its sides (a bottle's box tilted 45 degrees), and is still right.
        longest, middle, _ = np.sort(obb_camera.extent)[::-1]
        wide, narrow = max(allowance.width, allowance.height), min(allowance.width, allowance.height)
        depth_span = float(np.abs(obb_camera.R[2]) @ obb_camera.extent)  # along the view ray
        if not (np.all(np.isfinite(obb_camera.extent)) and longest <= np.hypot(wide, allowance.depth_extent)
                and middle <= np.hypot(wide, narrow) and depth_span <= allowance.depth_extent):
            return SkipReason.BOX_TOO_LARGE
    return None
