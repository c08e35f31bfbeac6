"""conveyor-stereo (seed 003): a calibrated stereo pair -> the 3-D position of each cube.

Per stereo pair, as the paper's Figure 6: rectify with the estimated calibration -> detection
boxes and masks on the rectified left image -> position per method (Algorithm 1: features;
Algorithm 2: block matching; the default: region-restricted SGBM and the cube's centroid from
its top face) -> class from the cube's colour. Positions are in the ORIGINAL left camera frame
(the calibration's), so ``T_world_left`` from the cell's extrinsic calibration places them.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from manipercept.calibrate import StereoCalibration
from manipercept.core.records import Detection
from manipercept.core.se3 import apply
from manipercept.stereo.cube import CubeEstimate
from manipercept.stereo.locate import LocateConfig, locate
from manipercept.stereo.rectify import Rectifier

METHODS = ("dense", "feature", "block_matching")


@dataclass(frozen=True)
class ConveyorStereoPipelineConfig:
    """Attributes:
    methods: position methods run on every cube; the first is the one the robot acts on.
    locate: settings of the position methods.
    label: the detector's label of workpieces.
    palette: class -> mean RGB in [0, 1] of its cubes (the sorting classes).
    """

    methods: tuple[str, ...] = METHODS
    locate: LocateConfig = field(default_factory=LocateConfig)
    label: str = "cube"
    palette: dict[str, tuple[float, float, float]] = field(default_factory=dict)


@dataclass(frozen=True)
class WorkpieceEstimate:
    """One detected cube.

    Attributes:
        detection: the detection it came from (rectified left image).
        cube_class: nearest palette class of its colour, or "" without a palette.
        positions: method -> (3,) centroid in the left camera frame (metres), None if the
            method failed; ``reasons`` says why.
        face_direction_left: (3,) unit direction of one of the cube's top edges in the left
            camera frame (the dense method measures it), None otherwise.
        times_ms: method -> milliseconds (one thread), rectification excluded.
    """

    detection: Detection
    cube_class: str
    positions: dict[str, np.ndarray | None]
    reasons: dict[str, str]
    face_direction_left: np.ndarray | None
    times_ms: dict[str, float]


class ConveyorStereoPipeline:
    """Rectifies a pair and locates each detected cube with every configured method."""

    def __init__(self, calibration: StereoCalibration,
                 config: ConveyorStereoPipelineConfig = ConveyorStereoPipelineConfig()) -> None:
        unknown = set(config.methods) - set(METHODS)
        if unknown:
            raise ValueError(f"unknown position methods {sorted(unknown)}; choose from {', '.join(METHODS)}")
        self.config = config
        self.rectifier = Rectifier(calibration)

    def rectify(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.rectifier.rectify(left, right)

    def process(self, left_rect: np.ndarray, right_rect: np.ndarray, detections: list[Detection]) -> list[WorkpieceEstimate]:
        """Positions of every detection labelled as a workpiece, in the left camera frame."""
        T_left_rect = self.rectifier.T_left_rectleft
        estimates = []
        for detection in detections:
            if detection.label != self.config.label:
                continue
            positions, reasons, times, face = {}, {}, {}, None
            for method in self.config.methods:
                start = time.perf_counter_ns()
                result = locate(left_rect, right_rect, self.rectifier.intrinsics, self.rectifier.baseline, detection,
                                method, self.config.locate)
                times[method] = (time.perf_counter_ns() - start) / 1e6
                positions[method] = None if result.position is None else apply(T_left_rect, result.position)
                reasons[method] = result.reason
                if isinstance(result.detail, CubeEstimate):
                    # The edge's angle is measured in the image plane; near a top view that is
                    # the face's direction to a fraction of a degree.
                    edge = np.array([np.cos(result.detail.yaw), np.sin(result.detail.yaw), 0.0])
                    face = T_left_rect[:3, :3] @ edge
            estimates.append(WorkpieceEstimate(detection, self._classify(left_rect, detection), positions, reasons,
                                               face, times))
        return estimates

    def _classify(self, left_rect: np.ndarray, detection: Detection) -> str:
        """The palette class nearest in chromaticity (brightness varies with the light) to the
        mean colour of the cube's pixels."""
        if not self.config.palette:
            return ""
        x0, y0, x1, y1 = np.round(detection.box).astype(int)
        region = left_rect[max(y0, 0):y1, max(x0, 0):x1].reshape(-1, 3).astype(np.float64)
        if detection.mask is not None:
            mask = cv2.erode(detection.mask.astype(np.uint8), np.ones((5, 5), np.uint8))
            inside = mask[max(y0, 0):y1, max(x0, 0):x1].reshape(-1).astype(bool)
            region = region[inside] if inside.any() else region
        colour = region.mean(axis=0) if len(region) else np.ones(3)
        names = list(self.config.palette)
        palette = np.array([self.config.palette[name] for name in names])
        chroma = colour / max(colour.sum(), 1e-9)
        distances = np.linalg.norm(palette / palette.sum(axis=1, keepdims=True) - chroma, axis=1)
        return names[int(np.argmin(distances))]
