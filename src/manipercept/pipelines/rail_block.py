"""rail-block (seed 000): labelled parts -> centroids -> tracks -> the block's permissible motion.

Per frame, as the paper's flowchart: detections (boxes) -> instance segmentation by depth
edges (Algorithm 1-2) -> centroid per part -> filtering (box-size rejection, association,
Kalman filter, Eq. 4-7) -> motion model per block (Eq. 8-10) and a push plan.

Centroids are computed in the camera frame and tracked in a fixed frame: the robot's world
frame when the frame carries its camera pose (from the arm's kinematics), else the camera
frame of a static camera.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from manipercept.core.camera import depth_to_point_map
from manipercept.core.records import Detection, ObjectEstimate, OrientedBox, RGBDFrame
from manipercept.core.se3 import apply, invert
from manipercept.core.sensor_noise import DepthNoiseModel
from manipercept.core.timing import StageTimer
from manipercept.estimate.box_check import BoxCheckConfig, box_allowance, check_against_box
from manipercept.estimate.centroid import PartMethod, part_estimator
from manipercept.kinematics.motion_model import (
    MotionModel,
    MotionModelConfig,
    estimate_motion_models,
    lambda_from_direction,
    push_plan,
)
from manipercept.segment.depth_edges import DepthEdgeConfig, segment_by_depth_edges
from manipercept.segment.detection_points import ObjectPointsConfig, SkipReason, object_points
from manipercept.track.centroid_tracker import CentroidTracker, Track, TrackerConfig

ROLE_SHAPES = {"block": "box", "bearing": "cylinder", "rod": "rod"}
"""The labels the pipeline knows and the shape each is estimated as (estimate/centroid.py)."""
ROLES = tuple(ROLE_SHAPES)
MAX_POINTS_PER_PART = 3000
UP_WORLD = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class RailBlockPipelineConfig:
    """Attributes:
    segmentation: depth-edge instance segmentation (Algorithm 1-2).
    use_detector_masks: take a detection's own instance mask when it has one (eroded, on
        valid depth); False: group depth-edge surfaces by every box (Algorithm 1-2).
    box_points: with ``use_detector_masks``, how a detection without a mask is segmented:
        "support_and_depth" (segment/box_points.py: support plane, depth discontinuities,
        the framed surface) or "depth_edges" (Algorithm 1-2 for the frame's detections).
    points: mask erosion and the box-only segmentation's settings.
    box_check: how an estimate is checked against its detection's box before it is kept.
    centroid_method: "mean", "obb" (center of the minimal box: the paper's) or "shape"
        (the default: cylinder axis fits for rods and bearings, an upright box for blocks
        when gravity is known from the camera pose, else the minimal box); the estimator of
        each role's shape (``ROLE_SHAPES``) is ``estimate.centroid.part_estimator``'s.
    depth_noise: the depth camera's noise (defaults: a Kinect-class sensor; ``eval
        rail-block`` sets the simulated camera's).
    fit_weights: "uniform" (the default: every point weighs the same) or "sensor_noise" (the
        rod and bearing fits weight each point by the inverse variance of its error along the
        surface normal, from ``depth_noise``; better on a synthetic rod seen whole, not on the
        simulated rail-block episodes: see docs/rail-block.md).
    rod_axis: a rod's axis: "fused" (the default: its points' principal axis and the cylinder
        surface fit's axis combined by their covariances), "moments" (the principal axis alone,
        the fit refining the axis's position and the radius) or "surface" (the surface fit's
        axis, which trades against a thin rod's poorly seen curvature: see docs/rail-block.md).
    tracker: filtering stage (Eq. 4-7).
    motion: motion model (Eq. 8-10) and push plan.
    """

    segmentation: DepthEdgeConfig = field(default_factory=DepthEdgeConfig)
    use_detector_masks: bool = True
    box_points: Literal["support_and_depth", "depth_edges"] = "support_and_depth"
    points: ObjectPointsConfig = field(default_factory=ObjectPointsConfig)
    box_check: BoxCheckConfig = field(default_factory=BoxCheckConfig)
    centroid_method: PartMethod = "shape"
    depth_noise: DepthNoiseModel = field(default_factory=DepthNoiseModel)
    fit_weights: Literal["uniform", "sensor_noise"] = "uniform"
    rod_axis: Literal["fused", "moments", "surface"] = "fused"
    tracker: TrackerConfig = field(default_factory=lambda: TrackerConfig(box_check_exempt_labels=("rod",),
                                                                         axis_gate_rad=0.05))
    # Spurious detections make short-lived or rarely-hit tracks; real parts are seen often.
    motion: MotionModelConfig = field(
        default_factory=lambda: MotionModelConfig(method="rod_axis", min_observations=5, min_hit_rate=0.3))

    @classmethod
    def paper(cls) -> RailBlockPipelineConfig:
        """The paper's method: normal-only edges, minimal-OBB centers, greedy association, Eq. 8-9."""
        return cls(segmentation=DepthEdgeConfig.paper(), use_detector_masks=False, centroid_method="obb",
                   tracker=TrackerConfig(association="greedy", process_noise="fixed",
                                         coast_velocity_half_life=float("inf")),
                   motion=MotionModelConfig(method="paper"))


@dataclass(frozen=True)
class PartEstimate:
    """One detected part in one frame, in the tracking frame, with the track it went to."""

    detection_index: int
    estimate: ObjectEstimate
    track_id: int | None


@dataclass(frozen=True)
class BlockMotion:
    """A block's permissible motion and push plan, in the tracking frame."""

    model: MotionModel
    push_start: np.ndarray
    push_goal: np.ndarray


@dataclass(frozen=True)
class FrameParts:
    """Steps 2-3 of one frame: the kept parts' estimates (tracking frame) with their detection
    indices, the skipped detections (index, reason) and the camera's pose in the tracking frame."""

    estimates: list[ObjectEstimate]
    indices: list[int]
    skipped: list[tuple[int, str]]
    T_tracking_camera: np.ndarray


@dataclass(frozen=True)
class RailBlockResult:
    """What one frame gives.

    Attributes:
        parts: estimates of this frame's detections (tracking frame) with their track ids.
        tracks: every track after this frame (tracking frame).
        motions: one per block with a motion model (tracking frame).
        skipped: (detection index, reason) of detections that gave no estimate.
        T_camera_tracking: maps tracking-frame coordinates into this frame's camera frame.
    """

    parts: list[PartEstimate]
    tracks: list[Track]
    motions: list[BlockMotion]
    skipped: list[tuple[int, str]]
    T_camera_tracking: np.ndarray


class RailBlockPipeline:
    """Steps 2-5 of the paper per frame; holds the tracks between frames."""

    def __init__(self, config: RailBlockPipelineConfig = RailBlockPipelineConfig(), timer: StageTimer | None = None):
        self.config = config
        self.timer = timer or StageTimer()
        self.tracker = CentroidTracker(config.tracker)
        noise = config.depth_noise if config.fit_weights == "sensor_noise" else None
        self._estimators = {role: part_estimator(config.centroid_method, shape, noise, config.rod_axis)
                            for role, shape in ROLE_SHAPES.items()}

    def process(self, frame: RGBDFrame, detections: list[Detection]) -> RailBlockResult:
        """Steps 2-5 on one frame's detections (step 1): segment, estimate, filter, motion model."""
        return self.track(self.measure(frame, detections), frame.stamp)

    def measure(self, frame: RGBDFrame, detections: list[Detection]) -> FrameParts:
        """Steps 2-3 (segment, estimate): they hold no state between frames, so the frames of a
        recording can be measured in parallel and then tracked in order (``centroids --jobs``)."""
        known = [i for i, d in enumerate(detections) if d.label in ROLES]
        skipped = [(i, f"unknown label {d.label!r}") for i, d in enumerate(detections) if d.label not in ROLES]
        # The robot's kinematics give the camera pose, and with it gravity; a static camera
        # without a pose is tracked in its own frame.
        posed = frame.T_world_camera is not None
        T_tracking_camera = frame.T_world_camera if frame.T_world_camera is not None else np.eye(4)
        with self.timer.stage("segment"):
            segments = self._segment(frame, [detections[i] for i in known])
        with self.timer.stage("centroid"):
            estimates, indices = [], []
            for index, (points, reason) in zip(known, segments):
                if reason is not None:
                    skipped.append((index, reason.value))
                    continue
                estimate = self._estimate(detections[index], points, frame, T_tracking_camera, posed)
                if isinstance(estimate, SkipReason):
                    skipped.append((index, estimate.value))
                    continue
                estimates.append(estimate)
                indices.append(index)
        return FrameParts(estimates, indices, sorted(skipped), T_tracking_camera)

    def track(self, parts: FrameParts, stamp: float) -> RailBlockResult:
        """Steps 4-5 (filter, motion model) on a frame's measured parts, frames in order."""
        with self.timer.stage("filter"):
            tracks = self.tracker.update(parts.estimates, stamp)
            track_ids = list(self.tracker.last_track_ids)
        with self.timer.stage("motion"):
            models = estimate_motion_models(tracks, self.config.motion)
            motions = [self._with_push_plan(model, tracks) for model in models]
        estimates = [PartEstimate(i, e, t) for i, e, t in zip(parts.indices, parts.estimates, track_ids)]
        return RailBlockResult(estimates, tracks, motions, parts.skipped, invert(parts.T_tracking_camera))

    def _segment(self, frame: RGBDFrame, detections: list[Detection]) -> list[tuple[np.ndarray, SkipReason | None]]:
        """Each detection's points in the camera frame: from its own mask, or from depth-edge
        surfaces in its box."""
        point_map = depth_to_point_map(frame.depth_image(), frame.intrinsics)
        masked = all(d.mask is not None for d in detections)
        if self.config.use_detector_masks and (masked or self.config.box_points == "support_and_depth"):
            # A mask where the detector gave one; the box alone (segment/box_points.py) elsewhere.
            return [object_points(point_map, d, self.config.points) for d in detections]
        return [(s.points, s.skip) for s in segment_by_depth_edges(point_map, detections, self.config.segmentation)]

    def _estimate(self, detection: Detection, points_camera: np.ndarray, frame: RGBDFrame,
                  T_tracking_camera: np.ndarray, posed: bool) -> ObjectEstimate | SkipReason:
        """One part's centroid and box in the tracking frame, by the estimator of its role,
        or why it does not fit its detection's box.

        Args:
            detection: the part's detection (label, box).
            points_camera: (N, 3) the part's points in the camera frame.
            frame: the frame (its intrinsics).
            T_tracking_camera: the camera pose in the tracking frame.
            posed: the tracking frame is the world (z up), else the static camera's frame.
        """
        count = len(points_camera)
        # A regular subsample bounds the cost per part; a few thousand points pin a box or a
        # cylinder as well as tens of thousands (the block fills 10 % of a frame).
        sample = points_camera[:: max(1, count // MAX_POINTS_PER_PART)]
        allowance = box_allowance(detection.box, sample, frame.intrinsics, self.config.box_check)
        # A fit's radius is bounded by the box only for box-only points, where background or a
        # neighbour can make it diverge. With a mask the points are the part's own, and a short
        # rod stub's fitted axis beats its box's long side even when the radius is off (seed 1:
        # the fallback on masked rods doubled the direction p95, 1.75e-3 -> 3.3e-3 rad).
        max_radius = allowance.max_radius if detection.mask is None else None
        estimate = self._estimators[detection.label](
            detection.label, apply(T_tracking_camera, sample), "world" if posed else "static_camera",
            viewpoint=T_tracking_camera[:3, 3], up=UP_WORLD if posed else None, max_radius=max_radius)
        # Checked in the camera frame against its box before it is kept.
        T_camera_tracking = invert(T_tracking_camera)
        box = estimate.obb
        box_camera = None if box is None else OrientedBox(apply(T_camera_tracking, box.center), box.extent,
                                                          T_camera_tracking[:3, :3] @ box.R)
        reason = check_against_box(apply(T_camera_tracking, estimate.centroid), box_camera, allowance,
                                   frame.intrinsics, self.config.box_check)
        return reason if reason is not None else dataclasses.replace(estimate, num_points=count)

    def _with_push_plan(self, model: MotionModel, tracks: list[Track]) -> BlockMotion:
        block = next(t for t in tracks if t.track_id == model.block_id)
        extent = block.extent if block.extent is not None else np.zeros(3)
        start, goal = push_plan(block.centroid, extent, model.direction, self.config.motion.approach_offset,
                                self.config.motion.travel)
        return BlockMotion(model, start, goal)


def frame_record(name: str, detections: list[Detection], result: RailBlockResult) -> dict:
    """One frame of ``manipercept centroids`` output, in the camera frame (metres); see
    docs/rail-block.md for the schema."""
    T = result.T_camera_tracking
    tracks = {t.track_id: t for t in result.tracks}
    objects = []
    for part in result.parts:
        estimate = part.estimate
        track = None if part.track_id is None else tracks.get(part.track_id)
        box = estimate.obb
        objects.append({
            "label": estimate.label,
            "track_id": part.track_id,
            "centroid": apply(T, estimate.centroid).tolist(),
            "centroid_filtered": None if track is None else apply(T, track.centroid).tolist(),
            "obb": None if box is None else {"center": apply(T, box.center).tolist(), "extent": box.extent.tolist(),
                                             "rotation": (T[:3, :3] @ box.R).tolist()},
            "num_points": estimate.num_points,
        })
    motion = None
    if result.motions:
        model = result.motions[0].model
        direction = T[:3, :3] @ model.direction
        motion = {"direction": direction.tolist(), "lambda": lambda_from_direction(direction).tolist(),
                  "block_track_id": model.block_id}
    return {"frame": name, "objects": objects, "motion": motion,
            "skipped": [{"box": detections[i].box.tolist(), "label": detections[i].label, "reason": reason}
                        for i, reason in result.skipped]}
