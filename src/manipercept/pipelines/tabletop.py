"""The tabletop chain: detections + depth -> object points -> centroid and oriented box.

The smallest system on the shared stages; it proves the chain from sensor to estimate.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from manipercept.core.camera import depth_to_point_map
from manipercept.core.records import Detection, ObjectEstimate, RGBDFrame
from manipercept.core.timing import StageTimer
from manipercept.estimate.box_check import BoxCheckConfig, box_allowance, check_against_box
from manipercept.estimate.centroid import part_estimator
from manipercept.segment.detection_points import ObjectPointsConfig, object_points


@dataclass(frozen=True)
class TabletopPipelineConfig:
    """Attributes:
    centroid_method: "mean" (point mean) or "obb" (center of the minimal oriented box), for
        objects estimated as boxes (``estimate.centroid.part_estimator``).
    points: how an object's points are taken from its detection.
    box_check: how an estimate is checked against its detection's box before it is kept.
    """

    centroid_method: str = "obb"
    points: ObjectPointsConfig = field(default_factory=ObjectPointsConfig)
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
                points, reason = object_points(point_map, detection, self.config.points)
                if reason is not None:
                    skipped.append((detection, reason.value))
                    continue
                allowance = box_allowance(detection.box, points, frame.intrinsics, self.config.box_check)
                estimate = self.estimator(detection.label, points, "camera", max_radius=allowance.max_radius)
                # Checked against its box before it is kept: a leak or a diverged fit is skipped.
                reason = check_against_box(estimate.centroid, estimate.obb, allowance, frame.intrinsics,
                                           self.config.box_check)
                if reason is not None:
                    skipped.append((detection, reason.value))
                    continue
                estimates.append(estimate)
                indices.append(index)
        return FrameResult(estimates, indices, skipped)
