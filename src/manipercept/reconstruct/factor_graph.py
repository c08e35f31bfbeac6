"""Per-body factor graph: sliding-window and global bundle adjustment (seed 001, Sec. 2.2).

One ``BodyTracker`` per segmented body. The camera is static and the body moves, so each
frame k has one pose variable, the camera in the body's frame ``X_k = T_object_camera``
(the paper's T_O1_Ck), and each landmark one point in the body frame. The factors are those
of Eq. 14:

- reprojection (Eq. 8, 11): a ``GenericStereoFactor3D`` per stereo observation (u_left,
  u_right, v on the rectified pair), Huber-robust;
- object motion (Eq. 12): between consecutive graph frames, the rigid motion that carries the
  body's triangulated points of the first frame onto those of the second (a Kabsch fit of the
  shared landmarks) as a ``BetweenFactorPose3``, Huber-robust;
- smoothness (Eq. 13): for three consecutive graph frames a, b, c, the per-frame twists
  Log(X_a^-1 X_b) / (b - a) and Log(X_b^-1 X_c) / (c - b) agree. A turntable's constant
  angular velocity makes them equal exactly (X_k = A Exp(k xi) B); the frame gaps let the
  keyframes be unevenly spaced.

Every frame is optimised with the last ``window - 1`` keyframes by Levenberg-Marquardt (the
oldest of them held fixed: the gauge), then kept as a keyframe when it has turned or lost
enough landmarks since the last one. Frames that are not kept follow their keyframe rigidly
after later optimisations. A loop that ``find_loop`` verified (stereo factors of the current
keyframe's observations on the early keyframe's landmarks) is closed by a pose graph over the
keyframes, the landmarks following their keyframes (milliseconds, where the batch BA takes
seconds); ``global_ba`` optimises all keyframes and landmarks with the loop factors.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Annotated

import cv2
import gtsam
import numpy as np
from scipy.spatial.transform import Rotation

from manipercept.core.camera import CameraIntrinsics
from manipercept.core.config import Range
from manipercept.core.se3 import apply, invert, make_T, rotation_angle
from manipercept.core.timing import StageTimer
from manipercept.errors import InputError
from manipercept.reconstruct.loop_closure import KeyframeDescriptors, LoopClosureConfig, LoopMatch, find_loop

# Stereo observations with a smaller disparity (pixels) have no usable depth.
_MIN_DISPARITY = 0.5
# The window's oldest keyframe (and the first one in the global BA) is held by this prior.
_GAUGE_SIGMA = 1e-6


@dataclass(frozen=True)
class BodyTrackerConfig:
    """Factor-graph settings.

    Attributes:
        pixel_sigma: pixels, noise of u_left, u_right and v in the reprojection factors.
        huber_k: Huber threshold in sigmas (all robust factors).
        motion_sigma_rotation, motion_sigma_translation: radians and metres, noise of the
            object-motion factor (Eq. 12).
        smoothness_sigma_rotation, smoothness_sigma_translation: radians and metres per
            frame, noise of the smoothness factor (Eq. 13).
        keyframe_sigma_rotation, keyframe_sigma_translation: radians and metres, noise of the
            relative pose of consecutive keyframes in the loop's pose graph. Measured on the
            turntable episode (seed 0), where the loop's pose (17 PnP inliers) is 2.8 mm off and
            the turn's drift 0.6 mm: model RMSE 0.160 mm with these, 0.163 with twice them, 0.195
            with 5e-4 / 5e-5; the batch BA 0.159, no loop 0.158.
        window: frames in the local BA: the last window - 1 keyframes and the current frame.
        keyframe_rotation: radians turned since the last keyframe that make a keyframe.
        keyframe_overlap: a frame that sees less than this fraction of the last keyframe's
            landmarks becomes a keyframe.
        min_observations: stereo observations a frame needs (InputError below).
        init_reprojection_error: pixels; a T_init that projects the known landmarks with a
            larger median error is replaced by solvePnPRansac on them (same threshold).
        iterations: Levenberg-Marquardt iterations of a local BA, at most.
        global_iterations: Levenberg-Marquardt iterations of the global BA and of the loop's
            pose graph, at most.
        relative_error_tolerance: an optimisation stops when an iteration lowers the error
            by less than this fraction (1e-3 cuts a third of the local BA time against GTSAM's
            1e-5 for the same poses on the synthetic turntable).
        loop: loop-closure detection.
    """

    pixel_sigma: Annotated[float, Range(1e-3, 10.0)] = 0.5
    huber_k: Annotated[float, Range(0.1, 100.0)] = 1.345
    motion_sigma_rotation: Annotated[float, Range(1e-6, 1.0)] = 0.01
    motion_sigma_translation: Annotated[float, Range(1e-7, 1.0)] = 0.002
    smoothness_sigma_rotation: Annotated[float, Range(1e-6, 1.0)] = 0.01
    smoothness_sigma_translation: Annotated[float, Range(1e-7, 1.0)] = 0.002
    keyframe_sigma_rotation: Annotated[float, Range(1e-7, 1.0)] = 1e-4
    keyframe_sigma_translation: Annotated[float, Range(1e-8, 1.0)] = 1e-5
    window: Annotated[int, Range(2, 100)] = 6
    keyframe_rotation: Annotated[float, Range(0.0, math.pi)] = math.radians(10.0)
    keyframe_overlap: Annotated[float, Range(0.0, 1.0)] = 0.6
    min_observations: Annotated[int, Range(3, 10**6)] = 8
    init_reprojection_error: Annotated[float, Range(0.1, 1000.0)] = 5.0
    iterations: Annotated[int, Range(1, 1000)] = 5
    global_iterations: Annotated[int, Range(1, 1000)] = 20
    relative_error_tolerance: Annotated[float, Range(1e-12, 1.0)] = 1e-3
    loop: LoopClosureConfig = field(default_factory=LoopClosureConfig)


@dataclass
class _GraphFrame:
    """One frame's observations and factors (mutable: its pose estimate changes)."""

    index: int
    landmark_ids: np.ndarray
    pixels: np.ndarray  # (N, 3) u_left, u_right, v
    points_camera: np.ndarray  # (N, 3) triangulated
    pose: gtsam.Pose3  # X = T_object_camera
    reprojection: list = field(default_factory=list)
    motion: gtsam.NonlinearFactor | None = None  # to the previous graph frame


def _key_pose(frame_index: int) -> int:
    return gtsam.symbol("x", frame_index)


def _key_landmark(landmark_id: int) -> int:
    return gtsam.symbol("l", landmark_id)


def _smoothness_error(gaps: tuple[int, int]):
    """Eq. 13 as a CustomFactor error: twist per frame of (a, b) minus that of (b, c)."""

    def error(factor: gtsam.CustomFactor, values: gtsam.Values, jacobians: list[np.ndarray] | None) -> np.ndarray:
        key_a, key_b, key_c = factor.keys()
        pose_a, pose_b, pose_c = (values.atPose3(k) for k in (key_a, key_b, key_c))
        Ha1, Hb1, Hb2, Hc2 = (np.zeros((6, 6), order="F") for _ in range(4))
        L1, L2 = np.zeros((6, 6), order="F"), np.zeros((6, 6), order="F")
        twist_ab = gtsam.Pose3.Logmap(pose_a.between(pose_b, Ha1, Hb1), L1) / gaps[0]
        twist_bc = gtsam.Pose3.Logmap(pose_b.between(pose_c, Hb2, Hc2), L2) / gaps[1]
        if jacobians is not None:
            jacobians[0] = -(L1 @ Ha1) / gaps[0]
            jacobians[1] = (L2 @ Hb2) / gaps[1] - (L1 @ Hb1) / gaps[0]
            jacobians[2] = (L2 @ Hc2) / gaps[1]
        return twist_bc - twist_ab

    return error


def _kabsch(points_from: np.ndarray, points_to: np.ndarray) -> np.ndarray:
    """T with points_to ~ T points_from (least squares, Eq. 12's minimiser)."""
    center_from, center_to = points_from.mean(axis=0), points_to.mean(axis=0)
    rotation, _ = Rotation.align_vectors(points_to - center_to, points_from - center_from)
    T = np.eye(4)
    T[:3, :3] = rotation.as_matrix()
    T[:3, 3] = center_to - T[:3, :3] @ center_from
    return T


class BodyTracker:
    """Poses and landmarks of one rigid body seen by a static rectified stereo pair.

    Usage::

        tracker = BodyTracker(intrinsics, baseline)
        for k, frame in enumerate(frames):
            T_camera_object = tracker.add_frame(k, ids, left_px, right_px, T_init, descriptors)
        tracker.global_ba()
        poses = tracker.poses()
    """

    def __init__(self, intrinsics: CameraIntrinsics, baseline: float, config: BodyTrackerConfig | None = None) -> None:
        """Args:
        intrinsics: the rectified left camera (the right one has the same K).
        baseline: metres between the rectified cameras (right camera at +x).
        config: settings.
        """
        if not baseline > 0:
            raise InputError("stereo calibration", f"baseline must be positive, got {baseline}")
        self.config = config or BodyTrackerConfig()
        self.K = intrinsics.K
        self.baseline = float(baseline)
        K = intrinsics.K
        self._calibration = gtsam.Cal3_S2Stereo(K[0, 0], K[1, 1], 0.0, K[0, 2], K[1, 2], self.baseline)
        c = self.config
        huber = gtsam.noiseModel.mEstimator.Huber.Create(c.huber_k)
        self._pixel_noise = gtsam.noiseModel.Robust.Create(huber, gtsam.noiseModel.Isotropic.Sigma(3, c.pixel_sigma))
        self._motion_noise = gtsam.noiseModel.Robust.Create(huber, gtsam.noiseModel.Diagonal.Sigmas(
            np.r_[np.full(3, c.motion_sigma_rotation), np.full(3, c.motion_sigma_translation)]))
        self._smooth_noise = gtsam.noiseModel.Diagonal.Sigmas(
            np.r_[np.full(3, c.smoothness_sigma_rotation), np.full(3, c.smoothness_sigma_translation)])
        self._gauge_noise = gtsam.noiseModel.Isotropic.Sigma(6, _GAUGE_SIGMA)
        self._landmark_noise = gtsam.noiseModel.Isotropic.Sigma(3, _GAUGE_SIGMA)
        self._keyframe_noise = gtsam.noiseModel.Diagonal.Sigmas(
            np.r_[np.full(3, c.keyframe_sigma_rotation), np.full(3, c.keyframe_sigma_translation)])
        self.landmarks: dict[int, np.ndarray] = {}  # id -> (3,) in the object frame
        self.keyframes: list[_GraphFrame] = []
        self._pending: _GraphFrame | None = None
        self._pending_new: dict[int, np.ndarray] = {}
        self._followers: dict[int, tuple[int, gtsam.Pose3]] = {}  # frame -> (keyframe, X_kf^-1 X)
        self._keyframe_descriptors: list[KeyframeDescriptors] = []
        self._loop_factors: list[gtsam.NonlinearFactor] = []
        self.loops: list[LoopMatch] = []
        self.replaced_initial_poses: list[int] = []  # frames whose T_init PnP replaced
        self.accumulated_rotation = 0.0
        self._last_pose: gtsam.Pose3 | None = None
        self._last_index = -1
        self._rotation_at_last_loop = -math.inf
        self.timer = StageTimer()

    def add_frame(
        self,
        frame_index: int,
        landmark_ids: np.ndarray,
        pixels_left: np.ndarray,
        pixels_right: np.ndarray,
        T_init: np.ndarray,
        descriptors: np.ndarray | Callable[[], np.ndarray] | None = None,
    ) -> np.ndarray:
        """Adds one frame's stereo observations of the body and runs the local BA.

        Args:
            frame_index: increasing frame number (the smoothness factor's time).
            landmark_ids: (N,) int track ids, stable across the frames a point is tracked.
            pixels_left, pixels_right: (N, 2) rectified pixels (u, v); v is taken from the left.
            T_init: initial T_camera_object, e.g. the segmentation's T_curr_prev composed with
                the previous pose; on the first frame it defines the body frame.
            descriptors: optional (N, D) uint8 descriptors, or a function that gives them
                (called only when the frame becomes a keyframe: describing costs); with them,
                keyframes are checked for a loop closure.

        Returns:
            The optimised T_camera_object of this frame.
        """
        start = time.perf_counter_ns()
        frame, valid = self._observe(frame_index, landmark_ids, pixels_left, pixels_right, T_init)
        if descriptors is not None and not callable(descriptors):
            descriptors = _valid_descriptors(descriptors, valid, frame_index)
        frame.pose = self._checked_initial_pose(frame)
        self._pending = frame
        self._pending_new = {int(i): frame.pose.transformFrom(p) for i, p in
                             zip(frame.landmark_ids, frame.points_camera) if int(i) not in self.landmarks}
        if self.keyframes:
            frame.motion = self._motion_factor(self.keyframes[-1], frame)
        with self.timer.stage("local_ba"):
            self.local_ba()
        if self._last_pose is not None:
            self.accumulated_rotation += rotation_angle(self._last_pose.between(frame.pose).rotation().matrix())
        self._last_pose, self._last_index = frame.pose, frame_index
        if self._is_keyframe(frame):
            self._commit(frame, _valid_descriptors(descriptors(), valid, frame_index) if callable(descriptors)
                         else descriptors)
        else:
            keyframe = self.keyframes[-1]
            self._followers[frame_index] = (keyframe.index, keyframe.pose.between(frame.pose))
        self._pending, self._pending_new = None, {}
        self.timer.add("frame", (time.perf_counter_ns() - start) / 1e6)
        return invert(frame.pose.matrix())

    def local_ba(self) -> None:
        """Levenberg-Marquardt on the last keyframes and the current frame (oldest held fixed)."""
        frames = self.keyframes[-(self.config.window - 1):] + [self._pending] if self._pending else (
            self.keyframes[-self.config.window:])
        self._optimise(frames, [], self.config.iterations)

    def global_ba(self) -> None:
        """Levenberg-Marquardt on all keyframes, all their landmarks and the loop factors."""
        self._optimise(self.keyframes, self._loop_factors, self.config.global_iterations)

    def pose(self, frame_index: int) -> np.ndarray:
        """T_camera_object of a frame given to add_frame (keyframes as last optimised)."""
        for keyframe in self.keyframes:
            if keyframe.index == frame_index:
                return invert(keyframe.pose.matrix())
        if frame_index not in self._followers:
            raise KeyError(frame_index)
        keyframe_index, offset = self._followers[frame_index]
        keyframe = next(kf for kf in self.keyframes if kf.index == keyframe_index)
        return invert(keyframe.pose.compose(offset).matrix())

    def poses(self) -> dict[int, np.ndarray]:
        """frame index -> T_camera_object of every frame given to add_frame."""
        indices = sorted([kf.index for kf in self.keyframes] + list(self._followers))
        return {index: self.pose(index) for index in indices}

    @property
    def keyframe_indices(self) -> list[int]:
        return [kf.index for kf in self.keyframes]

    def _observe(self, frame_index: int, landmark_ids: np.ndarray, pixels_left: np.ndarray,
                 pixels_right: np.ndarray, T_init: np.ndarray) -> tuple[_GraphFrame, np.ndarray]:
        """Checks the input, drops observations without depth and triangulates the rest.

        Returns:
            The frame and the (N,) mask of the observations it kept.
        """
        ids = np.asarray(landmark_ids, dtype=np.int64).ravel()
        left = np.asarray(pixels_left, dtype=np.float64).reshape(-1, 2)
        right = np.asarray(pixels_right, dtype=np.float64).reshape(-1, 2)
        T_init = np.asarray(T_init, dtype=np.float64)
        source = f"frame {frame_index}"
        if not (len(ids) == len(left) == len(right)):
            raise InputError(source, f"{len(ids)} ids, {len(left)} left and {len(right)} right pixels")
        if T_init.shape != (4, 4) or not np.all(np.isfinite(T_init)):
            raise InputError(source, "T_init must be a finite 4x4 pose")
        if frame_index <= self._last_index:
            raise InputError(source, f"frames must come in increasing order (last was {self._last_index})")
        if len(np.unique(ids)) != len(ids):
            raise InputError(source, "landmark ids repeat")
        disparity = left[:, 0] - right[:, 0]
        valid = np.isfinite(disparity) & (disparity > _MIN_DISPARITY) & np.all(np.isfinite(left), axis=1)
        if valid.sum() < self.config.min_observations:
            raise InputError(source, f"{int(valid.sum())} stereo observations with depth, "
                                     f"at least {self.config.min_observations} needed")
        ids, left, disparity = ids[valid], left[valid], disparity[valid]
        K = self.K
        z = K[0, 0] * self.baseline / disparity
        points = np.column_stack([(left[:, 0] - K[0, 2]) * z / K[0, 0], (left[:, 1] - K[1, 2]) * z / K[1, 1], z])
        pixels = np.column_stack([left[:, 0], left[:, 0] - disparity, left[:, 1]])
        frame = _GraphFrame(frame_index, ids, pixels, points, gtsam.Pose3(invert(T_init)))
        key = _key_pose(frame_index)
        frame.reprojection = [
            gtsam.GenericStereoFactor3D(gtsam.StereoPoint2(*p), self._pixel_noise, key, _key_landmark(int(i)),
                                        self._calibration)
            for i, p in zip(ids, pixels)
        ]
        return frame, valid

    def _checked_initial_pose(self, frame: _GraphFrame) -> gtsam.Pose3:
        """T_init, or a PnP pose on the known landmarks where T_init does not project them.

        A wrong initial motion (a PnP flip on a planar view) would send the local BA into a
        wrong minimum; the known landmarks show it at no cost and solvePnPRansac replaces it.
        """
        known = np.array([int(i) in self.landmarks for i in frame.landmark_ids], dtype=bool)
        if known.sum() < 6:
            return frame.pose
        points = np.array([self.landmarks[int(i)] for i in frame.landmark_ids[known]])
        pixels = frame.pixels[known][:, [0, 2]]
        T_camera_object = invert(frame.pose.matrix())
        camera = apply(T_camera_object, points)
        error = np.full(len(points), np.inf)
        ahead = camera[:, 2] > 0
        error[ahead] = np.linalg.norm(camera[ahead, :2] / camera[ahead, 2:] @ self.K[:2, :2].T + self.K[:2, 2]
                                      - pixels[ahead], axis=1)
        if np.median(error) <= self.config.init_reprojection_error:
            return frame.pose
        found, rvec, tvec, inliers = cv2.solvePnPRansac(points, pixels, self.K, None, flags=cv2.SOLVEPNP_SQPNP,
                                                        reprojectionError=self.config.init_reprojection_error)
        if not found or inliers is None or len(inliers) < 6:
            return frame.pose
        self.replaced_initial_poses.append(frame.index)
        return gtsam.Pose3(invert(make_T(cv2.Rodrigues(rvec)[0], tvec.ravel())))

    def _motion_factor(self, previous: _GraphFrame, frame: _GraphFrame) -> gtsam.NonlinearFactor | None:
        """Eq. 12: Kabsch fit of the shared landmarks' camera points, as X_prev^-1 X."""
        _, prev_at, at = np.intersect1d(previous.landmark_ids, frame.landmark_ids, return_indices=True)
        if len(at) < 3:
            return None
        T_motion = _kabsch(previous.points_camera[prev_at], frame.points_camera[at])  # camera, prev -> now
        return gtsam.BetweenFactorPose3(_key_pose(previous.index), _key_pose(frame.index),
                                        gtsam.Pose3(invert(T_motion)), self._motion_noise)

    def _optimise(self, frames: list[_GraphFrame], loop_factors: list, iterations: int) -> None:
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        graph.add(gtsam.PriorFactorPose3(_key_pose(frames[0].index), frames[0].pose, self._gauge_noise))
        seen: set[int] = set()
        for position, frame in enumerate(frames):
            values.insert(_key_pose(frame.index), frame.pose)
            for factor in frame.reprojection:
                graph.add(factor)
            seen.update(int(i) for i in frame.landmark_ids)
            if position > 0 and frame.motion is not None:
                graph.add(frame.motion)
            if position > 1:
                a, b = frames[position - 2], frames[position - 1]
                gaps = (b.index - a.index, frame.index - b.index)
                keys = [_key_pose(a.index), _key_pose(b.index), _key_pose(frame.index)]
                graph.add(gtsam.CustomFactor(self._smooth_noise, keys, _smoothness_error(gaps)))
        for factor in loop_factors:
            graph.add(factor)
            seen.add(int(gtsam.Symbol(factor.keys()[1]).index()))
        for landmark_id in seen:
            point = self.landmarks.get(landmark_id)
            values.insert(_key_landmark(landmark_id), point if point is not None else self._pending_new[landmark_id])
        result = gtsam.LevenbergMarquardtOptimizer(graph, values, self._params(iterations)).optimize()
        for frame in frames:
            frame.pose = result.atPose3(_key_pose(frame.index))
        for landmark_id in seen:
            point = result.atPoint3(_key_landmark(landmark_id))
            if landmark_id in self.landmarks:
                self.landmarks[landmark_id] = point
            else:
                self._pending_new[landmark_id] = point

    def _is_keyframe(self, frame: _GraphFrame) -> bool:
        if not self.keyframes:
            return True
        last = self.keyframes[-1]
        if rotation_angle(last.pose.between(frame.pose).rotation().matrix()) > self.config.keyframe_rotation:
            return True
        shared = len(np.intersect1d(last.landmark_ids, frame.landmark_ids))
        return shared < self.config.keyframe_overlap * len(last.landmark_ids)

    def _commit(self, frame: _GraphFrame, descriptors: np.ndarray | None) -> None:
        """Keeps the frame as a keyframe, its new landmarks in the map; checks for a loop."""
        self.landmarks.update(self._pending_new)
        self.keyframes.append(frame)
        if descriptors is None:
            return
        current = KeyframeDescriptors(frame.index, frame.landmark_ids, descriptors, self.accumulated_rotation)
        if self.accumulated_rotation - self._rotation_at_last_loop >= self.config.loop.min_rotation:
            start = time.perf_counter_ns()
            loop = find_loop(current, frame.pixels[:, [0, 2]], self._keyframe_descriptors, self.landmarks, self.K,
                             self.config.loop)
            if loop is not None:
                self._close(frame, loop)
                self.timer.add("loop_closure", (time.perf_counter_ns() - start) / 1e6)
        self._keyframe_descriptors.append(current)

    def _close(self, frame: _GraphFrame, loop: LoopMatch) -> None:
        key = _key_pose(frame.index)
        for observation, landmark_id in zip(loop.observations, loop.matched_landmark_ids):
            self._loop_factors.append(gtsam.GenericStereoFactor3D(
                gtsam.StereoPoint2(*frame.pixels[observation]), self._pixel_noise, key,
                _key_landmark(int(landmark_id)), self._calibration))
        self.loops.append(loop)
        self._rotation_at_last_loop = self.accumulated_rotation
        self._pose_graph(frame, loop)

    def _loop_pose(self, frame: _GraphFrame, loop: LoopMatch) -> tuple[gtsam.Pose3, np.ndarray]:
        """The current keyframe's pose on the early landmarks alone, and its (6, 6) covariance.

        The loop's stereo factors with those landmarks held by tight priors, from the PnP pose.
        """
        key = _key_pose(frame.index)
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        values.insert(key, gtsam.Pose3(invert(loop.T_camera_object)))
        for factor, landmark_id in zip(self._loop_factors[-len(loop.observations):], loop.matched_landmark_ids):
            graph.add(factor)
            point = self.landmarks[int(landmark_id)]
            graph.add(gtsam.PriorFactorPoint3(_key_landmark(int(landmark_id)), point, self._landmark_noise))
            values.insert(_key_landmark(int(landmark_id)), point)
        params = self._params(self.config.global_iterations)
        result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
        return result.atPose3(key), gtsam.Marginals(graph, result).marginalCovariance(key)

    def _pose_graph(self, frame: _GraphFrame, loop: LoopMatch) -> None:
        """Closes the loop on the keyframe poses alone, then moves the landmarks with them.

        A batch BA over every keyframe and landmark costs seconds (``global_ba``); the pose
        graph (the tracked relative poses of consecutive keyframes, the loop's pose on the
        early landmarks) spreads the loop's error along the turn in milliseconds. Each
        landmark then follows the keyframes that observe it (the mean of their corrections).
        """
        loop_pose, covariance = self._loop_pose(frame, loop)
        early = next(kf for kf in self.keyframes if kf.index == loop.matched_frame_index)
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        first = self.keyframes[0]
        graph.add(gtsam.PriorFactorPose3(_key_pose(first.index), first.pose, self._gauge_noise))
        for previous, keyframe in zip(self.keyframes, self.keyframes[1:]):
            graph.add(gtsam.BetweenFactorPose3(_key_pose(previous.index), _key_pose(keyframe.index),
                                               previous.pose.between(keyframe.pose), self._keyframe_noise))
        loop_noise = gtsam.noiseModel.Gaussian.Covariance(covariance)
        graph.add(gtsam.BetweenFactorPose3(_key_pose(early.index), _key_pose(frame.index),
                                           early.pose.between(loop_pose), loop_noise))
        for keyframe in self.keyframes:
            values.insert(_key_pose(keyframe.index), keyframe.pose)
        params = self._params(self.config.global_iterations)
        result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
        corrections = []
        for keyframe in self.keyframes:
            pose = result.atPose3(_key_pose(keyframe.index))
            corrections.append(pose.matrix() @ invert(keyframe.pose.matrix()))
            keyframe.pose = pose
        ids = np.concatenate([kf.landmark_ids for kf in self.keyframes])
        owner = np.concatenate([np.full(len(kf.landmark_ids), k) for k, kf in enumerate(self.keyframes)])
        unique, inverse = np.unique(ids, return_inverse=True)
        points = np.array([self.landmarks[int(i)] for i in unique])
        D = np.asarray(corrections)[owner]
        moved = np.einsum("nij,nj->ni", D[:, :3, :3], points[inverse]) + D[:, :3, 3]
        total = np.zeros_like(points)
        np.add.at(total, inverse, moved)
        total /= np.bincount(inverse)[:, None]
        self.landmarks.update({int(i): p for i, p in zip(unique, total)})

    def _params(self, iterations: int) -> gtsam.LevenbergMarquardtParams:
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(iterations)
        params.setRelativeErrorTol(self.config.relative_error_tolerance)
        return params


def _valid_descriptors(descriptors: np.ndarray, valid: np.ndarray, frame_index: int) -> np.ndarray:
    """The descriptors of the observations kept (``valid``), after checking their count."""
    descriptors = np.asarray(descriptors)
    if len(descriptors) != len(valid):
        raise InputError(f"frame {frame_index}", f"{len(descriptors)} descriptors for {len(valid)} observations")
    return descriptors[valid]
