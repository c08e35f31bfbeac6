"""conveyor-stereo (seed 003): a calibrated stereo pair -> the 3-D position of each cube.

Per stereo pair, as the paper's Figure 6: rectify with the estimated calibration (grey: the
detector brings its own input) -> detection boxes and masks on the rectified left image ->
position per method (Algorithm 1: features;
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
from manipercept.stereo.dense import to_grey
from manipercept.stereo.locate import LocateConfig, locate
from manipercept.stereo.rectify import Rectifier

METHODS = ("dense", "feature", "block_matching")
ROW_MARGIN_PX = 64  # rows kept beyond a detection's (scaled) box: feature scale space, blocks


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
        times_ms: method -> milliseconds (one thread), rectification excluded; the first
            method's includes the colour class.
    """

    detection: Detection
    cube_class: str
    positions: dict[str, np.ndarray | None]
    reasons: dict[str, str]
    face_direction_left: np.ndarray | None
    times_ms: dict[str, float]


@dataclass(frozen=True)
class PairResult:
    """What one stereo pair gives: the cubes, and the rectification's milliseconds."""

    workpieces: list[WorkpieceEstimate]
    rectify_ms: float


class ConveyorStereoPipeline:
    """Rectifies a pair and locates each detected cube with every configured method."""

    def __init__(self, calibration: StereoCalibration,
                 config: ConveyorStereoPipelineConfig = ConveyorStereoPipelineConfig()) -> None:
        unknown = set(config.methods) - set(METHODS)
        if unknown:
            raise ValueError(f"unknown position methods {sorted(unknown)}; choose from {', '.join(METHODS)}")
        self.config = config
        self.rectifier = Rectifier(calibration)

    def process(self, left: np.ndarray, right: np.ndarray, detections: list[Detection]) -> PairResult:
        """Positions of every detection labelled as a workpiece, in the left camera frame.

        Args:
            left, right: the pair as the cameras give it (RGB or grey, not rectified).
            detections: boxes and masks in the RECTIFIED left image (the detector's input).
        """
        detections = [d for d in detections if d.label == self.config.label]
        if not detections:
            return PairResult([], 0.0)
        start = time.perf_counter_ns()
        # Matching needs the detections' rows only (the box scaled up and a margin for
        # descriptors and blocks), in grey: ~5 ms at 2048 px instead of ~40 for the whole pair.
        heights = [d.box[3] - d.box[1] for d in detections]
        band = (min(d.box[1] - (0.2 * h + ROW_MARGIN_PX) for d, h in zip(detections, heights)),
                max(d.box[3] + (0.2 * h + ROW_MARGIN_PX) for d, h in zip(detections, heights)))
        rows = (max(int(band[0]), 0), min(int(np.ceil(band[1])), left.shape[0]))
        left_rect, right_rect = (_grey_rows(image, rows) for image in self.rectifier.rectify(left, right, rows=rows))
        rectify_ms = (time.perf_counter_ns() - start) / 1e6
        T_left_rect = self.rectifier.T_left_rectleft
        workpieces = []
        for detection in detections:
            positions, reasons, times, face = {}, {}, {}, None
            for method in self.config.methods:
                start = time.perf_counter_ns()
                result = locate(left_rect, right_rect, self.rectifier.intrinsics, self.rectifier.baseline, detection,
                                method, self.config.locate)
                if method == self.config.methods[0]:  # the robot acts on this one: its class comes with it
                    cube_class = self._classify(left, detection)
                times[method] = (time.perf_counter_ns() - start) / 1e6
                positions[method] = None if result.position is None else apply(T_left_rect, result.position)
                reasons[method] = result.reason
                if isinstance(result.detail, CubeEstimate):
                    # The edge's angle is measured in the image plane; near a top view that is
                    # the face's direction to a fraction of a degree.
                    edge = np.array([np.cos(result.detail.yaw), np.sin(result.detail.yaw), 0.0])
                    face = T_left_rect[:3, :3] @ edge
            workpieces.append(WorkpieceEstimate(detection, cube_class, positions, reasons, face, times))
        return PairResult(workpieces, rectify_ms)

    def _classify(self, left: np.ndarray, detection: Detection) -> str:
        """The palette class nearest in chromaticity (brightness varies with the light) to the
        mean colour of the cube's pixels in the rectified left view."""
        if not self.config.palette or left.ndim != 3:
            return ""
        x0, y0, x1, y1 = (int(v) for v in np.round(detection.box))
        window = self.rectifier.rectify_left_window(left, (x0, y0, x1, y1)).reshape(-1, 3).astype(np.float64)
        if detection.mask is not None:
            h, w = detection.mask.shape
            mask = cv2.erode(detection.mask[max(y0, 0):min(y1, h), max(x0, 0):min(x1, w)].astype(np.uint8),
                             np.ones((5, 5), np.uint8)).reshape(-1).astype(bool)
            window = window[mask] if mask.any() else window
        colour = window.mean(axis=0) if len(window) else np.ones(3)
        names = list(self.config.palette)
        palette = np.array([self.config.palette[name] for name in names])
        chroma = colour / max(colour.sum(), 1e-9)
        distances = np.linalg.norm(palette / palette.sum(axis=1, keepdims=True) - chroma, axis=1)
        return names[int(np.argmin(distances))]


def _grey_rows(image: np.ndarray, rows: tuple[int, int]) -> np.ndarray:
    """(H, W) uint8 grey of ``image`` converted in ``rows`` only (0 elsewhere)."""
    if image.ndim == 2:
        return image
    grey = np.zeros(image.shape[:2], np.uint8)
    grey[rows[0]:rows[1]] = to_grey(image[rows[0]:rows[1]])
    return grey

