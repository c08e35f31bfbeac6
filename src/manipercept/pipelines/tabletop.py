"""The tabletop chain: detections + depth -> object points -> centroid and oriented box.

The smallest system on the shared stages; it proves the chain from sensor to estimate.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from manipercept.core.camera import depth_to_point_map
from manipercept.core.records import Detection, ObjectEstimate, RGBDFrame
from manipercept.estimate.centroid import centroid_estimator, minimal_obb
from manipercept.core.timing import StageTimer
from manipercept.segment.detection_points import ObjectPointsConfig, object_points


@dataclass(frozen=True)
class TabletopPipelineConfig:
    """Attributes:
    centroid_method: "mean" (point mean) or "obb" (centre of the minimal oriented box).
    points: how an object's points are taken from its detection.
    """

    centroid_method: str = "obb"
    points: ObjectPointsConfig = field(default_factory=ObjectPointsConfig)


@dataclass(frozen=True)
class FrameResult:
    """Estimates in the camera frame, and the detections that gave none, with the reason."""

    estimates: list[ObjectEstimate]
    estimate_detection: list[int]
    skipped: list[tuple[Detection, str]]


class TabletopPipeline:
    def __init__(self, config: TabletopPipelineConfig = TabletopPipelineConfig(), timer: StageTimer | None = None):
        self.config = config
        self.estimate_centroid = centroid_estimator(config.centroid_method)
        self.timer = timer or StageTimer()

    def process(self, frame: RGBDFrame, detections: list[Detection]) -> FrameResult:
        with self.timer.stage("point_map"):
            point_map = depth_to_point_map(frame.depth, frame.intrinsics)
        estimates, indices, skipped = [], [], []
        with self.timer.stage("segment_estimate"):
            for index, detection in enumerate(detections):
                points, reason = object_points(point_map, detection, self.config.points)
                if reason is not None:
                    skipped.append((detection, reason.value))
                    continue
                centroid, box = self.estimate_centroid(points)
                estimates.append(ObjectEstimate(detection.label, centroid, len(points),
                                                box if box is not None else minimal_obb(points)))
                indices.append(index)
        return FrameResult(estimates, indices, skipped)
