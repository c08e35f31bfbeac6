"""conveyor-stereo (seed 003): a calibrated stereo pair -> the 3-D position of each cube.

Per stereo pair, as the paper's Figure 6: rectify with the estimated calibration (grey: the
detector brings its own input) -> detection boxes and masks on the rectified left image ->
position per method (Algorithm 1: features;
Algorithm 2: block matching; the default: region-restricted SGBM and the cube's centroid from
its top face) -> class from the cube's colour. Positions are in the ORIGINAL left camera frame
(the calibration's), so ``T_world_left`` from the cell's extrinsic calibration places them.
"""

from __future__ import annotations

import typing
from dataclasses import dataclass, field
from typing import Annotated, Literal

import numpy as np

from manipercept.calibrate import StereoCalibration
from manipercept.core.config import Range
from manipercept.core.records import Detection, StereoFrame
from manipercept.core.se3 import apply
from manipercept.core.timing import StageTimer
from manipercept.estimate.color import mean_color, nearest_color_class
from manipercept.stereo.cube import CubeEstimate
from manipercept.stereo.dense import to_grey
from manipercept.stereo.locate import LocateConfig, LocateResult, locate
from manipercept.stereo.rectify import Rectifier

PositionMethod = Literal["dense", "feature", "block_matching"]
METHODS: tuple[PositionMethod, ...] = typing.get_args(PositionMethod)
ROW_MARGIN_PX = 64  # rows kept beyond a detection's (scaled) box: feature scale space, blocks


@dataclass(frozen=True)
class ConveyorStereoPipelineConfig:
    """Attributes:
    methods: position methods run on every cube; the first is the one the robot acts on.
    locate: settings of the position methods.
    label: the detector's label of workpieces.
    palette: class -> mean RGB in [0, 1] of its cubes (the sorting classes).
    """

    methods: tuple[PositionMethod, ...] = METHODS
    locate: LocateConfig = field(default_factory=LocateConfig)
    label: str = "cube"
    palette: Annotated[dict[str, tuple[float, float, float]], Range(0.0, 1.0)] = field(default_factory=dict)


@dataclass(frozen=True)
class WorkpieceEstimate:
    """One detected cube.

    Attributes:
        detection: the detection it came from (rectified left image).
        cube_class: nearest palette class of its colour, or "" without a palette.
        positions: method -> (3,) centroid in the left camera frame (metres), None if the
            method failed; ``reasons`` says why (None where it did not fail).
        face_direction_left: (3,) unit direction of one of the cube's top edges in the left
            camera frame (the dense method measures it), None otherwise.
        times_ms: method -> milliseconds (one thread), rectification excluded; the first
            method's includes the colour class.
    """

    detection: Detection
    cube_class: str
    positions: dict[str, np.ndarray | None]
    reasons: dict[str, str | None]
    face_direction_left: np.ndarray | None
    times_ms: dict[str, float]


@dataclass(frozen=True)
class PairResult:
    """What one stereo pair gives: the cubes, and the rectification's milliseconds."""

    workpieces: list[WorkpieceEstimate]
    rectify_ms: float


class ConveyorStereoPipeline:
    """Rectifies a pair and locates each detected cube with every configured method.

    The pair's calibration is the rig's, given once: a ``StereoFrame`` carries the cameras'
    pinholes and ``T_left_right`` but not their distortion nor the rectification.
    """

    def __init__(self, calibration: StereoCalibration,
                 config: ConveyorStereoPipelineConfig = ConveyorStereoPipelineConfig(),
                 timer: StageTimer | None = None) -> None:
        unknown = set(config.methods) - set(METHODS)
        if unknown:
            raise ValueError(f"unknown position methods {sorted(unknown)}; choose from {', '.join(METHODS)}")
        self.config = config
        self.timer = timer or StageTimer()
        self.rectifier = Rectifier(calibration)

    def process(self, frame: StereoFrame, detections: list[Detection]) -> PairResult:
        """Positions of every detection labelled as a workpiece, in the left camera frame.

        Args:
            frame: the pair as the cameras give it (RGB or grey, not rectified); its images
                are used, the geometry is the calibration's.
            detections: boxes and masks in the RECTIFIED left image (the detector's input).
        """
        detections = [d for d in detections if d.label == self.config.label]
        if not detections:
            return PairResult([], 0.0)
        with self.timer.stage("rectify"):
            left_rect, right_rect = self._rectify_rows(frame, detections)
        workpieces = []
        for detection in detections:
            results: dict[str, LocateResult] = {}
            for method in self.config.methods:
                with self.timer.stage(method):
                    results[method] = locate(left_rect, right_rect, self.rectifier.intrinsics,
                                             self.rectifier.baseline, detection, method, self.config.locate)
            with self.timer.stage("classify"):
                cube_class = self._classify(frame.left, detection)
            workpieces.append(self._workpiece(detection, cube_class, results))
        return PairResult(workpieces, self._last_ms("rectify"))

    def _rectify_rows(self, frame: StereoFrame, detections: list[Detection]) -> tuple[np.ndarray, np.ndarray]:
        """(H, W) uint8 grey rectified pair, remapped in the detections' rows only (0 elsewhere).

        Matching needs those rows only (the box scaled up and a margin for descriptors and
        blocks), in grey: ~5 ms at 2048 px instead of ~40 for the whole pair.
        """
        heights = [d.box[3] - d.box[1] for d in detections]
        band = (min(d.box[1] - (0.2 * h + ROW_MARGIN_PX) for d, h in zip(detections, heights)),
                max(d.box[3] + (0.2 * h + ROW_MARGIN_PX) for d, h in zip(detections, heights)))
        rows = (max(int(band[0]), 0), min(int(np.ceil(band[1])), frame.left.shape[0]))
        left_rect, right_rect = self.rectifier.rectify(frame.left, frame.right, rows=rows)
        return _grey_rows(left_rect, rows), _grey_rows(right_rect, rows)

    def _classify(self, left: np.ndarray, detection: Detection) -> str:
        """The palette class of the cube's colour in the rectified left view ("" without a
        palette or colour); only the detection's box is rectified, in colour."""
        if not self.config.palette or left.ndim != 3:
            return ""
        x0, y0, x1, y1 = (int(v) for v in np.round(detection.box))
        window = self.rectifier.rectify_left_window(left, (x0, y0, x1, y1))
        mask = None
        if detection.mask is not None:
            h, w = detection.mask.shape
            mask = detection.mask[max(y0, 0):min(y1, h), max(x0, 0):min(x1, w)]
        return nearest_color_class(mean_color(window, mask), self.config.palette)

    def _workpiece(self, detection: Detection, cube_class: str,
                   results: dict[str, LocateResult]) -> WorkpieceEstimate:
        """The methods' results in the original left camera frame, with their milliseconds."""
        T_left_rect = self.rectifier.T_left_rectleft
        positions = {m: None if r.position is None else apply(T_left_rect, r.position) for m, r in results.items()}
        face = None
        for result in results.values():
            if isinstance(result.detail, CubeEstimate):
                # The edge's angle is measured in the image plane; near a top view that is
                # the face's direction to a fraction of a degree.
                edge = np.array([np.cos(result.detail.yaw), np.sin(result.detail.yaw), 0.0])
                face = T_left_rect[:3, :3] @ edge
        times = {method: self._last_ms(method) for method in results}
        times[self.config.methods[0]] += self._last_ms("classify")  # the robot acts on it: its class comes with it
        return WorkpieceEstimate(detection, cube_class, positions, {m: r.reason for m, r in results.items()}, face,
                                 times)

    def _last_ms(self, stage: str) -> float:
        """Milliseconds of the latest run of ``stage``."""
        return self.timer.samples_ms[stage][-1]


def _grey_rows(image: np.ndarray, rows: tuple[int, int]) -> np.ndarray:
    """(H, W) uint8 grey of ``image`` converted in ``rows`` only (0 elsewhere)."""
    if image.ndim == 2:
        return image
    grey = np.zeros(image.shape[:2], np.uint8)
    grey[rows[0]:rows[1]] = to_grey(image[rows[0]:rows[1]])
    return grey
