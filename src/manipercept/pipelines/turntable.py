"""turntable-occlusion (seed 001): online segmentation, tracking and modelling of rigid bodies.

Per ``StereoFrame``: the front end's keypoints (``stereo/keypoints.py``); the live tracks of the
previous frame placed in this one (``match_frames``: GMS + Lucas-Kanade) give the 2D-3D
correspondences; on the first pair and whenever a tracked body keeps fewer than
``segmentation.resegment_points`` points (and fewer than ``resegment_share`` of those after its
last segmentation), ``segment_motions`` (Algorithm 1) splits them into
bodies, matched to the tracked bodies by their points; otherwise each body's motion is its
tracks' PnP, and a correspondence belongs to the body whose motion reprojects it within
``segmentation.inlier_px`` (a track keeps its body while that body explains it). Each track's
stereo observation in the new frame comes from Lucas-Kanade between the rectified left and
right images, started at the previous frame's disparity; every body's ``BodyTracker`` takes
them (local BA per frame, loop closure and global BA after a full turn). New triangulated
keypoints away from the live tracks start new tracks; they join a body on the next frame.

Everything is in the rectified left camera frame (``StereoKeypoints.T_left_camera`` takes it
to the original left camera).
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field
from typing import Annotated

import cv2
import gtsam
import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from manipercept.calibrate import StereoCalibration
from manipercept.core.config import SEED, Range
from manipercept.core.records import StereoFrame, StereoKeypoints
from manipercept.core.se3 import apply, invert, make_T
from manipercept.core.timing import StageTimer
from manipercept.errors import InputError
from manipercept.reconstruct.factor_graph import BodyTracker, BodyTrackerConfig
from manipercept.reconstruct.model import ModelConfig, fuse_model, measure_relative_pose
from manipercept.segment.motion_segmentation import MotionSegmentationConfig, needs_resegmentation, segment_motions
from manipercept.stereo.dense import to_grey
from manipercept.stereo.keypoints import KeypointFrontendConfig, describe_at, match_frames, stereo_keypoints
from manipercept.stereo.rectify import Rectifier


@dataclass(frozen=True)
class TurntableConfig:
    """Pipeline settings.

    Attributes:
        frontend: keypoints, stereo block correlation, frame-to-frame matching.
        segmentation: Algorithm 1 and its re-segmentation trigger (``resegment_points``).
        tracker: each body's factor graph (local/global BA, loop closure); window 3, 2
            local and 5 global iterations here (see below; 2 local iterations against 5: CPU
            frame time 48 against 78 ms, model RMSE 0.1605 against 0.1604 mm on the turn).
        model: fusion of a body's points into its model.
        new_track_px: a triangulated keypoint farther than this from every live track starts
            a new track.
        stereo_backtrack_px: a track's left-to-right Lucas-Kanade must track back within this.
        stereo_row_px: ... and end within this of its row (the pair is rectified).
        ba_points: a body's tracker (local and global BA, loop closure) takes about this many
            of its tracks per frame (all, when it has fewer); its model takes all of them.
        unexplained_points: this many correspondences that no tracked body explains are
            segmented on their own.
        resegment_share: a tracked body asks for a new segmentation of all correspondences
            when it keeps fewer than ``segmentation.resegment_points`` points and fewer than
            this share of those it held after its last segmentation (a small body that keeps
            its points, the tool's 30-150, is tracked, not segmented every frame).
        min_pnp_points: a tracked body needs this many correspondences for its PnP motion.
        max_unseen_frames: a body without correspondences (hidden by another) waits this many
            frames to be found again, then it is lost.
        relink_distance: metres; a newly segmented body is a waiting one when its points, moved
            by that body's constant-velocity pose, lie this close to its landmarks (median).
        seed: the segmentation's sampling.
    """

    frontend: KeypointFrontendConfig = field(default_factory=KeypointFrontendConfig)
    segmentation: MotionSegmentationConfig = field(default_factory=MotionSegmentationConfig)
    # 5 global iterations: on seed 0's turn the same model RMSE and move errors as 20, half
    # off the loop closure. A window of 3: with the tool tracked in every frame, the same RMSE
    # (0.091 mm), rotation (0.079 against 0.077 deg) and loop as 4, at 31 against 39 ms CPU a
    # frame (the turn's first 40 frames side by side; 6 -> 4 took a fifth off before).
    tracker: BodyTrackerConfig = field(
        default_factory=lambda: BodyTrackerConfig(window=3, iterations=2, global_iterations=5))
    model: ModelConfig = field(default_factory=ModelConfig)
    new_track_px: Annotated[float, Range(0.0, 100.0)] = 2.0
    stereo_backtrack_px: Annotated[float, Range(0.0, 100.0)] = 0.5
    stereo_row_px: Annotated[float, Range(0.0, 100.0)] = 0.5
    ba_points: Annotated[int, Range(8, 10**6)] = 500
    unexplained_points: Annotated[int, Range(4, 10**6)] = 40
    resegment_share: Annotated[float, Range(0.0, 1.0)] = 0.5
    min_pnp_points: Annotated[int, Range(6, 10**6)] = 12
    max_unseen_frames: Annotated[int, Range(0, 10**6)] = 10
    relink_distance: Annotated[float, Range(0.0, 1.0)] = 0.002
    seed: Annotated[int, SEED] = 0


@dataclass(frozen=True)
class TurntableFrameResult:
    """One frame's output.

    Attributes:
        index: frame number (0 = the first frame given to the pipeline).
        poses: body id -> T_camera_object of the bodies tracked in this frame (as estimated
            online; ``TurntablePipeline.poses`` gives them after the global BA).
        track_pixels: (N, 2) the live tracks' pixels in this frame (rectified left image).
        track_points: (N, 3) their points in this frame (camera frame): the unsegmented cloud.
        track_labels: (N,) their body ids, -1 none.
        segmented: the segmentation ran on this frame's correspondences (all, or those no
            tracked body explains).
        bodies_found: bodies after the segmentation: the tracked ones and those it found (0
            when it did not run).
    """

    index: int
    poses: dict[int, np.ndarray]
    track_pixels: np.ndarray
    track_points: np.ndarray
    track_labels: np.ndarray
    segmented: bool
    bodies_found: int


@dataclass
class _Tracks:
    """The live tracks in the current frame (rows aligned)."""

    ids: np.ndarray  # (N,) int64
    pixels: np.ndarray  # (N, 2) rectified left
    right_u: np.ndarray  # (N,) rectified right u as the tracker takes it (u_left - f b / z)
    points: np.ndarray  # (N, 3) rectified left camera
    descriptors: np.ndarray  # (N, D) uint8, from the keypoint that started the track
    labels: np.ndarray  # (N,) body id, -1 none

    def take(self, rows: np.ndarray) -> _Tracks:
        return _Tracks(self.ids[rows], self.pixels[rows], self.right_u[rows], self.points[rows],
                       self.descriptors[rows], self.labels[rows])

    @staticmethod
    def concat(a: _Tracks, b: _Tracks) -> _Tracks:
        return _Tracks(*(np.concatenate([x, y]) for x, y in zip(
            (a.ids, a.pixels, a.right_u, a.points, a.descriptors, a.labels),
            (b.ids, b.pixels, b.right_u, b.points, b.descriptors, b.labels))))


@dataclass
class _Body:
    tracker: BodyTracker
    T_camera_object: np.ndarray  # last frame's
    last_seen: int
    clouds: dict[int, np.ndarray] = field(default_factory=dict)  # frame -> its tracked points (camera)
    cloud_ids: dict[int, np.ndarray] = field(default_factory=dict)  # frame -> their track ids
    segmented_points: int = 0  # its points after the last segmentation
    lost: bool = False
    relinked: bool = False  # found again after hiding: its new tracks start on the previous frame

    def predicted(self, k: int, span: int = 5) -> np.ndarray:
        """T_camera_object at frame k by the mean velocity of the last ``span`` tracked frames
        (the tracker's optimised poses; one PnP motion of a half-hidden body is not enough)."""
        poses = self.tracker.poses()
        first = max((f for f in poses if f <= self.last_seen - span), default=min(poses))
        if first == self.last_seen:
            return self.T_camera_object
        step = gtsam.Pose3.Logmap(gtsam.Pose3(poses[self.last_seen] @ invert(poses[first]))) / (self.last_seen - first)
        return gtsam.Pose3.Expmap(step * (k - self.last_seen)).matrix() @ poses[self.last_seen]


_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0


class TurntablePipeline:
    """Segments, tracks and models the rigid bodies of a stereo sequence, frame by frame."""

    def __init__(self, calibration: StereoCalibration, config: TurntableConfig | None = None) -> None:
        self.config = config or TurntableConfig()
        self.rectifier = Rectifier(calibration)
        self.intrinsics = self.rectifier.intrinsics
        self.K = self.intrinsics.K
        P1, P2 = calibration.P1, calibration.P2
        self._cx_offset = float(P1[0, 2] - P2[0, 2])  # rectified principal points' difference
        self.timer = StageTimer()
        self.bodies: dict[int, _Body] = {}
        self._rng = np.random.default_rng(self.config.seed)
        self._tracks: _Tracks | None = None
        self._image: np.ndarray | None = None
        self._keypoints: StereoKeypoints | None = None
        self._ids = itertools.count()
        self._body_ids = itertools.count()
        self._index = -1
        self._descriptors: dict[int, np.ndarray] = {}  # track id -> descriptor (the landmarks')

    def process(self, frame: StereoFrame) -> TurntableFrameResult:
        """Runs one stereo frame through the pipeline.

        Raises:
            InputError: the images do not have the calibration's size.
        """
        self._index += 1
        k = self._index
        config = self.config
        with self.timer.stage("front_end"):
            keypoints = stereo_keypoints(frame, self.rectifier, config.frontend)
            _, right = self.rectifier.rectify(to_grey(frame.left), to_grey(frame.right))
            tracks, correspondences = self._advance(keypoints, right)
        if tracks is None:  # the first frame: its triangulated keypoints start the tracks
            self._start_tracks(keypoints, None)
            started = self._tracks
            assert started is not None
            return TurntableFrameResult(k, {}, started.pixels.copy(), started.points.copy(), started.labels.copy(),
                                        False, 0)
        segmented, found = False, 0
        start, start_cpu = time.perf_counter_ns(), time.process_time_ns()
        motions = self._track_motions(correspondences, tracks)
        if motions:
            self._label(correspondences, tracks, motions)
        tracking_ms = (time.perf_counter_ns() - start) / 1e6
        tracking_cpu_ms = (time.process_time_ns() - start_cpu) / 1e6
        # The paper's trigger (a tracked body keeps too few points: too few of its own, since
        # its last segmentation) or a hidden body: segment all correspondences; enough that no
        # tracked body explains (a body the last segmentation missed, or one coming into view):
        # segment those alone, where a small body is no longer small beside the others
        # (Algorithm 1 misses bodies under ~6 % of the matches).
        dropped = [count for body_id, count in ((b, int(np.sum(tracks.labels == b))) for b in motions)
                   if count < config.resegment_share * self.bodies[body_id].segmented_points]
        waiting = sum(not body.lost for body in self.bodies.values()) - len(motions)
        unexplained = np.flatnonzero(tracks.labels < 0)
        if not motions or (dropped and needs_resegmentation(dropped, config.segmentation)) or waiting > 0:
            rows = np.arange(len(tracks.labels))
        elif len(unexplained) >= config.unexplained_points:
            rows = unexplained
        else:
            rows = None
        if rows is not None:
            with self.timer.stage("segmentation"):
                segmentation = segment_motions(correspondences[0][rows], correspondences[1][rows], self.K,
                                               config.segmentation, self._rng)
            labels = np.full(len(tracks.labels), -1, np.int64)
            labels[rows] = segmentation.labels
            motions = self._adopt(labels, [b.T_curr_prev for b in segmentation.bodies], tracks, motions)
            segmented, found = True, len(motions)
            self._label(correspondences, tracks, motions)
            for body_id in motions:
                if body_id in self.bodies:
                    self.bodies[body_id].segmented_points = int(np.sum(tracks.labels == body_id))
        start, start_cpu = time.perf_counter_ns(), time.process_time_ns()
        poses = self._update_bodies(k, tracks, motions, keypoints.image)
        self.timer.add("tracking", tracking_ms + (time.perf_counter_ns() - start) / 1e6)
        # The process's CPU time beside it: wall time on a shared machine counts the others' work.
        self.timer.add("tracking_cpu", tracking_cpu_ms + (time.process_time_ns() - start_cpu) / 1e6)
        result = TurntableFrameResult(k, poses, tracks.pixels.copy(), tracks.points.copy(), tracks.labels.copy(),
                                      segmented, found)
        self._start_tracks(keypoints, tracks)
        return result

    # -- tracks --------------------------------------------------------------------------------
    def _advance(self, keypoints: StereoKeypoints, right: np.ndarray
                 ) -> tuple[_Tracks | None, tuple[np.ndarray, np.ndarray]]:
        """The live tracks placed in the new frame with their stereo observation there, and the
        correspondences (previous points, new pixels) rows aligned with them."""
        none = (np.zeros((0, 3)), np.zeros((0, 2)))
        if self._tracks is None or self._keypoints is None:
            return None, none
        previous = self._tracks
        record = StereoKeypoints(pixels=previous.pixels, points_camera=previous.points,
                                 descriptors=previous.descriptors, intrinsics=self.intrinsics,
                                 T_left_camera=keypoints.T_left_camera, image=self._keypoints.image)
        matched = match_frames(record, keypoints, self.config.frontend)
        rows = matched.index_prev
        tracks = previous.take(rows)
        tracks.pixels = matched.pixels_curr
        stereo_ok, right_u, points = self._stereo(keypoints.image, right, tracks.pixels, previous.right_u[rows],
                                                  previous.pixels[rows, 0])
        points_prev, pixels_curr = matched.points_prev[stereo_ok], matched.pixels_curr[stereo_ok]
        tracks = tracks.take(np.flatnonzero(stereo_ok))
        tracks.right_u, tracks.points = right_u[stereo_ok], points[stereo_ok]
        return tracks, (points_prev, pixels_curr)

    def _stereo(self, left: np.ndarray, right: np.ndarray, pixels: np.ndarray, right_u_prev: np.ndarray,
                left_u_prev: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Each tracked pixel's match in the rectified right image: Lucas-Kanade from the
        previous frame's disparity, checked by tracking back and by the row.

        Returns:
            (N,) ok, (N,) right u as the tracker takes it, (N, 3) triangulated points.
        """
        n = len(pixels)
        if n == 0:
            return np.zeros(0, bool), np.zeros(0), np.zeros((0, 3))
        side = 2 * self.config.frontend.patch_radius + 1
        start = pixels.astype(np.float32)
        # In the right image's own pixels: u_r = right_u - (cx1 - cx2).
        guess = np.column_stack([pixels[:, 0] - (left_u_prev - right_u_prev) - self._cx_offset,
                                 pixels[:, 1]]).astype(np.float32)
        forward, status, _ = cv2.calcOpticalFlowPyrLK(left, right, start, guess, winSize=(side, side), maxLevel=1,
                                                      flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
        back, status_back, _ = cv2.calcOpticalFlowPyrLK(right, left, forward, start.copy(), winSize=(side, side),
                                                        maxLevel=1, flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
        forward = forward.astype(np.float64)
        right_u = forward[:, 0] + self._cx_offset
        disparity = pixels[:, 0] - right_u
        f = self.K[0, 0]
        ok = ((status.ravel() == 1) & (status_back.ravel() == 1) & (disparity > 0.5)
              & (np.linalg.norm(back - start, axis=1) <= self.config.stereo_backtrack_px)
              & (np.abs(forward[:, 1] - pixels[:, 1]) <= self.config.stereo_row_px))
        z = np.where(ok, f * self.rectifier.baseline / np.where(ok, disparity, 1.0), np.nan)
        near, far = self.config.frontend.depth_range
        ok &= (z >= near) & (z <= far)
        points = np.column_stack([(pixels[:, 0] - self.K[0, 2]) * z / f, (pixels[:, 1] - self.K[1, 2]) * z / f, z])
        return ok, right_u, points

    def _start_tracks(self, keypoints: StereoKeypoints, tracks: _Tracks | None) -> None:
        """New tracks from the triangulated keypoints away from the live tracks; keeps the frame."""
        has = np.flatnonzero(keypoints.has_point)
        if tracks is not None and len(tracks.ids):
            distance, _ = cKDTree(tracks.pixels).query(keypoints.pixels[has])
            has = has[distance > self.config.new_track_px]
        points = keypoints.points_camera[has]
        pixels = keypoints.pixels[has]
        new = _Tracks(np.array([next(self._ids) for _ in has], dtype=np.int64), pixels,
                      pixels[:, 0] - self.K[0, 0] * self.rectifier.baseline / points[:, 2], points,
                      keypoints.descriptors[has], np.full(len(has), -1, np.int64))
        self._descriptors.update(zip(new.ids.tolist(), new.descriptors))
        self._tracks = new if tracks is None else _Tracks.concat(tracks, new)
        self._keypoints = keypoints

    # -- bodies --------------------------------------------------------------------------------
    def _adopt(self, labels: np.ndarray, motions: list[np.ndarray], tracks: _Tracks,
               tracked: dict[int, np.ndarray]) -> dict[int, np.ndarray]:
        """Joins the segmentation's bodies to the tracked ones: a segmented body most of whose
        points belong to a tracked body is that body (its unlabelled points join it), any other
        is a new body. Tracked bodies keep their own motion and points, found or not.

        Returns:
            body id -> T_curr_prev.
        """
        named = dict(tracked)
        for index, motion in enumerate(motions):
            members = labels == index
            previous = tracks.labels[members]
            previous = previous[previous >= 0]
            if len(previous):
                values, counts = np.unique(previous, return_counts=True)
                body_id = int(values[np.argmax(counts)])
            if len(previous) and counts.max() >= 0.5 * members.sum() and not self.bodies[body_id].lost:
                named.setdefault(body_id, motion)
            else:
                body_id = self._waiting_body(tracks.points[members], set(named))
                named[body_id] = motion
            tracks.labels[members & (tracks.labels < 0)] = body_id
        return named

    def _waiting_body(self, points: np.ndarray, taken: set[int]) -> int:
        """The waiting (hidden) body whose predicted pose puts its landmarks where ``points`` are,
        its pose set to the prediction of the previous frame; else a new body id."""
        k = self._index
        for body_id, body in self.bodies.items():
            if body.lost or body_id in taken or body.last_seen >= k - 1 or not body.tracker.landmarks:
                continue
            landmarks = np.array(list(body.tracker.landmarks.values()))
            distance, _ = cKDTree(landmarks).query(apply(invert(body.predicted(k)), points))
            if np.median(distance) <= self.config.relink_distance:
                body.T_camera_object, body.last_seen = body.predicted(k - 1), k - 1
                body.relinked = True
                return body_id
        return next(self._body_ids)

    def _track_motions(self, correspondences: tuple[np.ndarray, np.ndarray], tracks: _Tracks) -> dict[int, np.ndarray]:
        """Each tracked body's motion from its own correspondences (PnP RANSAC + LM refinement)."""
        points, pixels = correspondences
        motions: dict[int, np.ndarray] = {}
        inlier_px = self.config.segmentation.inlier_px
        for body_id, body in self.bodies.items():
            rows = np.flatnonzero(tracks.labels == body_id)
            if body.lost or len(rows) < self.config.min_pnp_points:
                continue
            found, rvec, tvec, inliers = cv2.solvePnPRansac(points[rows], pixels[rows], self.K, None,
                                                            reprojectionError=inlier_px, iterationsCount=100,
                                                            flags=cv2.SOLVEPNP_SQPNP)
            if not found or inliers is None or len(inliers) < self.config.min_pnp_points:
                continue
            inliers = rows[inliers.ravel()]
            rvec, tvec = cv2.solvePnPRefineLM(points[inliers], pixels[inliers], self.K, None, rvec, tvec)
            motions[body_id] = make_T(cv2.Rodrigues(rvec)[0], tvec.ravel())
        return motions

    def _label(self, correspondences: tuple[np.ndarray, np.ndarray], tracks: _Tracks,
               motions: dict[int, np.ndarray]) -> None:
        """A track keeps its body while that body's motion explains it; an unlabelled track
        joins the body that explains it best (within ``inlier_px``)."""
        points, pixels = correspondences
        if not motions:
            tracks.labels[:] = -1
            return
        ids = np.array(list(motions))
        residual = np.stack([_reprojection_error(self.K, motions[b], points, pixels) for b in ids], axis=1)
        inlier = residual <= self.config.segmentation.inlier_px
        order = np.argsort(ids)
        at = order[np.minimum(np.searchsorted(ids, tracks.labels, sorter=order), len(ids) - 1)]
        own = np.where(ids[at] == tracks.labels, at, -1)  # each track's column in ids, -1 none
        keeps = (own >= 0) & inlier[np.arange(len(own)), np.maximum(own, 0)]
        best = np.argmin(residual, axis=1)
        joins = (tracks.labels < 0) & inlier[np.arange(len(best)), best]
        labels = np.full(len(own), -1, np.int64)
        labels[keeps] = tracks.labels[keeps]
        labels[joins] = ids[best[joins]]
        tracks.labels = labels

    def _update_bodies(self, k: int, tracks: _Tracks, motions: dict[int, np.ndarray], image: np.ndarray
                       ) -> dict[int, np.ndarray]:
        """Each body's tracker takes its tracks' stereo observations of frame k (new bodies also
        frame k-1's, which defines their frame); ``image``: frame k's rectified left image."""
        poses: dict[int, np.ndarray] = {}
        previous = self._tracks
        assert previous is not None and self._keypoints is not None
        image_previous = self._keypoints.image
        for body_id, motion in motions.items():
            rows = np.flatnonzero(tracks.labels == body_id)
            body = self.bodies.get(body_id)
            before = previous.take(np.flatnonzero(np.isin(previous.ids, tracks.ids[rows])))
            try:
                if body is None:
                    body = _Body(BodyTracker(self.intrinsics, self.rectifier.baseline, self.config.tracker), np.eye(4),
                                 k - 1, segmented_points=len(rows))
                    self._observe(body, k - 1, before, np.eye(4), image_previous)
                    self.bodies[body_id] = body
                elif body.relinked:
                    body.relinked = False
                    self._observe(body, k - 1, before, body.T_camera_object, image_previous)
                poses[body_id] = self._observe(body, k, tracks.take(rows), motion @ body.T_camera_object, image)
                body.last_seen = k
            except InputError:  # too few stereo observations: the body is not tracked in this frame
                tracks.labels[rows] = -1
        for body in self.bodies.values():
            body.lost |= k - body.last_seen > self.config.max_unseen_frames
        return poses

    def _observe(self, body: _Body, k: int, tracks: _Tracks, T_init: np.ndarray, image: np.ndarray) -> np.ndarray:
        """The body's tracker takes a share of its tracks (at most about ``ba_points``); the
        model takes all of them. A track is in the share when the fractional part of its id
        times the golden ratio is below the share: a fixed, spread choice, so a landmark stays in
        while the share changes a little from frame to frame. Their descriptors (the loop
        closure's) are of the frame's ``image``: a track followed for 100 degrees of the turn no
        longer looks like the keypoint that started it, and with such descriptors no loop closed."""
        share = min(1.0, self.config.ba_points / max(len(tracks.ids), 1))
        chosen = tracks.take(np.flatnonzero((tracks.ids * _GOLDEN) % 1.0 < share))
        right = np.column_stack([chosen.right_u, chosen.pixels[:, 1]])

        def describe() -> np.ndarray:  # for a keyframe only
            descriptors, described = describe_at(image, chosen.pixels, self.config.frontend)
            descriptors[~described] = chosen.descriptors[~described]
            return descriptors

        body.T_camera_object = body.tracker.add_frame(k, chosen.ids, chosen.pixels, right, T_init, describe)
        body.clouds[k], body.cloud_ids[k] = tracks.points, tracks.ids
        return body.T_camera_object

    # -- results -------------------------------------------------------------------------------
    def poses(self, body_id: int) -> dict[int, np.ndarray]:
        """frame -> T_camera_object of a body after the trackers' last optimisation."""
        return self.bodies[body_id].tracker.poses()

    def model(self, body_id: int) -> np.ndarray:
        """The body's fused model (its frame: the camera at its first frame, as the tracker's)."""
        body = self.bodies[body_id]
        poses = body.tracker.poses()
        frames = sorted(body.clouds)
        return fuse_model([body.clouds[f] for f in frames], [poses[f] for f in frames], self.config.model)

    def landmarks(self, body_id: int) -> tuple[np.ndarray, np.ndarray]:
        """Every track of the body (not only the tracker's share): its mean position in the body
        frame over the frames it was seen (the optimised poses) and its descriptor.

        Returns:
            (M, 3) points and (M, D) descriptors.
        """
        body = self.bodies[body_id]
        poses = body.tracker.poses()
        frames = sorted(body.clouds)
        ids = np.concatenate([body.cloud_ids[f] for f in frames])
        points = np.concatenate([apply(invert(poses[f]), body.clouds[f]) for f in frames])
        unique, inverse, counts = np.unique(ids, return_inverse=True, return_counts=True)
        sums = np.zeros((len(unique), 3))
        np.add.at(sums, inverse, points)
        return sums / counts[:, None], np.array([self._descriptors[int(i)] for i in unique])

    def clouds(self, body_id: int) -> dict[int, np.ndarray]:
        """frame -> the body's tracked points in that frame (camera frame): the segmented clouds."""
        return dict(self.bodies[body_id].clouds)


def _reprojection_error(K: np.ndarray, T: np.ndarray, points: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    moved = apply(T, points)
    error = np.full(len(points), np.inf)
    ahead = moved[:, 2] > 1e-6
    projected = moved[ahead, :2] / moved[ahead, 2:] @ K[:2, :2].T + K[:2, 2]
    error[ahead] = np.linalg.norm(projected - pixels[ahead], axis=1)
    return error


def measure_move(model_a: np.ndarray, model_b: np.ndarray, landmarks_a: tuple[np.ndarray, np.ndarray],
                 landmarks_b: tuple[np.ndarray, np.ndarray], ratio: float = 0.8, inlier_distance: float = 0.002,
                 seed: int = 0) -> np.ndarray:
    """The motion between two acquisitions of a body from their models, all in the camera frame.

    The start: the landmarks' descriptors matched (Hamming, ratio test) into 3-D-3-D pairs and
    a RANSAC rigid fit of them (Open3D); the surface texture tells apart the poses a symmetric
    shape cannot (an FPFH start turned a hexagonal prism by a sixth of a turn). Then
    ``measure_relative_pose``'s point-to-plane ICP of the models (Table 3's measurement).

    Args:
        model_a, model_b: (N, 3) models at the first and the second position.
        landmarks_a, landmarks_b: (points (M, 3), descriptors (M, D) uint8) of each.
        ratio: Lowe's ratio of the descriptor matches.
        inlier_distance: metres, RANSAC's inlier distance.
        seed: Open3D's RANSAC sampling.

    Returns:
        T (4, 4) with model_b ~ T model_a.

    Raises:
        InputError: fewer than 3 descriptor matches.
    """
    (points_a, descriptors_a), (points_b, descriptors_b) = landmarks_a, landmarks_b
    knn = cv2.BFMatcher(cv2.NORM_HAMMING).knnMatch(descriptors_b, descriptors_a, k=2)
    pairs = np.array([(m[0].queryIdx, m[0].trainIdx) for m in knn if len(m) == 2
                      and m[0].distance < ratio * m[1].distance], dtype=np.int32).reshape(-1, 2)
    if len(pairs) < 3:
        raise InputError("pose measurement", f"{len(pairs)} landmark matches between the acquisitions")
    registration = o3d.pipelines.registration
    o3d.utility.random.seed(seed)
    coarse = registration.registration_ransac_based_on_correspondence(
        o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points_b)),
        o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points_a)),
        o3d.utility.Vector2iVector(pairs), inlier_distance,
        registration.TransformationEstimationPointToPoint(False), 3, [],
        registration.RANSACConvergenceCriteria(100000, 0.999))
    return measure_relative_pose(model_a, model_b, invert(np.asarray(coarse.transformation)))
