"""The tabletop chain: detections + depth -> object points -> centroid and oriented box.

The smallest system on the shared stages; it proves the chain from sensor to estimate.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated

import numpy as np

from manipercept.core.camera import depth_to_point_map
from manipercept.core.config import Range
from manipercept.core.records import Detection, ObjectEstimate, RGBDFrame
from manipercept.core.timing import StageTimer
from manipercept.estimate.box_check import BoxCheckConfig, box_allowance, check_against_box
from manipercept.estimate.centroid import CentroidMethod, part_estimator
from manipercept.segment.detection_points import ObjectPointsConfig, object_points_and_support


@dataclass(frozen=True)
class TabletopPipelineConfig:
    """Attributes:
    centroid_method: "mean" (point mean) or "obb" (center of the minimal oriented box), for
        objects estimated as boxes (``estimate.centroid.part_estimator``).
    points: how an object's points are taken from its detection.
    upright_on_support: a box-only detection whose support plane was found is estimated as
        a box upright on that plane (estimate/box_fit.py) when that box is at most
        ``upright_volume_ratio`` times the minimal box's volume: the minimal box of a box's two
        visible faces tilts onto their diagonal with the same volume, while an object that does
        not stand upright (a laptop's tilted lid) has a far larger upright box.
    upright_volume_ratio: see ``upright_on_support``.
    box_check: how an estimate is checked against its detection's box before it is kept.
    """

    centroid_method: CentroidMethod = "obb"
    points: ObjectPointsConfig = field(default_factory=ObjectPointsConfig)
    upright_on_support: bool = True
    upright_volume_ratio: Annotated[float, Range(1.0, 100.0)] = 1.3
    box_check: BoxCheckConfig = field(default_factory=BoxCheckConfig)


@dataclass(frozen=True)
class FrameResult:
    """Estimates in the camera frame, and the detections that gave none, with the reason."""

    estimates: list[ObjectEstimate]
    estimate_detection: list[int]
    skipped: list[tuple[Detection, str]]


class TabletopPipeline:
    """RGB-D frame + detections -> centroid and minimal box of each object; one instance serves many frames."""

    def __init__(self, config: TabletopPipelineConfig = TabletopPipelineConfig(), timer: StageTimer | None = None):
        self.config = config
        self.estimator = part_estimator(config.centroid_method, "box")
        self.upright_estimator = part_estimator("shape", "box")
        self.timer = timer or StageTimer()

    def process(self, frame: RGBDFrame, detections: list[Detection]) -> FrameResult:
        """Centroid and minimal box of each detection's points in one frame.

        Args:
            frame: an RGB-D frame (depth needed).
            detections: boxes (and masks) in the frame's pixels.

        Returns:
            The estimates in camera coordinates, the detections skipped with their reasons.
        """
        with self.timer.stage("point_map"):
            point_map = depth_to_point_map(frame.depth_image(), frame.intrinsics)
        estimates, indices, skipped = [], [], []
        with self.timer.stage("segment_estimate"):
            for index, detection in enumerate(detections):
                points, reason, up = object_points_and_support(point_map, detection, self.config.points)
                if reason is not None:
                    skipped.append((detection, reason.value))
                    continue
                allowance = box_allowance(detection.box, points, frame.intrinsics, self.config.box_check)
                estimate = self.estimator(detection.label, points, "camera", max_radius=allowance.max_radius)
                if up is not None and self.config.upright_on_support:
                    upright = self.upright_estimator(detection.label, points, "camera", up=up)
                    # ``estimate``'s box is the points' minimal box, whichever centroid method.
                    if _volume(upright) <= self.config.upright_volume_ratio * _volume(estimate):
                        estimate = upright
                # Checked against its box before it is kept: a leak or a diverged fit is skipped.
                reason = check_against_box(estimate.centroid, estimate.obb, allowance, frame.intrinsics,
                                           self.config.box_check)
                if reason is not None:
                    skipped.append((detection, reason.value))
                    continue
                estimates.append(estimate)
                indices.append(index)
        return FrameResult(estimates, indices, skipped)


def _volume(estimate: ObjectEstimate) -> float:
    return float(np.prod(estimate.obb.extent)) if estimate.obb is not None else float("inf")
