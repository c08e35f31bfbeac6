"""Loop-closure detection after a full turn of the turntable (seed 001, Sec. 2.2).

When a body has turned about a full revolution since an early keyframe, the surface seen
then comes back into view under new track ids. The current keyframe's descriptors are
matched to those of the early keyframes (Hamming distance, Lowe's ratio test), and a match
is accepted only if ``cv2.solvePnPRansac`` finds a pose of the early keyframe's landmarks
(object frame) that projects them onto the current keyframe's pixels. The accepted pairs
become the loop factors of the global bundle adjustment.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Annotated

import cv2
import numpy as np

from manipercept.core.config import Range
from manipercept.core.se3 import make_T


@dataclass(frozen=True)
class LoopClosureConfig:
    """Loop-closure settings.

    Attributes:
        min_rotation: radians; an early keyframe is a candidate only once the body has turned
            this much since it (the accumulated rotation of the per-frame motions), and one
            loop is closed per this much turning.
        ratio: Lowe's ratio test on the two nearest Hamming distances.
        min_matches: descriptor matches a candidate needs before the geometric check.
        min_inliers: solvePnPRansac inliers that accept a loop.
        reprojection_error: pixels, solvePnPRansac's inlier threshold.
        candidates: early keyframes verified geometrically, those with most matches first.
    """

    min_rotation: Annotated[float, Range(0.0, 4.0 * math.pi)] = math.radians(320.0)
    ratio: Annotated[float, Range(0.1, 1.0)] = 0.8
    min_matches: Annotated[int, Range(4, 10**6)] = 20
    min_inliers: Annotated[int, Range(4, 10**6)] = 15
    reprojection_error: Annotated[float, Range(0.1, 50.0)] = 2.0
    candidates: Annotated[int, Range(1, 100)] = 3


@dataclass(frozen=True)
class KeyframeDescriptors:
    """What loop detection keeps of a keyframe.

    Attributes:
        frame_index: the keyframe's frame.
        landmark_ids: (N,) int64 ids of the landmarks it observed.
        descriptors: (N, D) uint8 binary descriptors (ORB, AKAZE) of those observations.
        accumulated_rotation: radians the body had turned when the keyframe was taken.
    """

    frame_index: int
    landmark_ids: np.ndarray
    descriptors: np.ndarray
    accumulated_rotation: float


@dataclass(frozen=True)
class LoopMatch:
    """A verified loop between the current keyframe and an early one.

    Attributes:
        frame_index: the current keyframe.
        matched_frame_index: the early keyframe.
        observations: (M,) indices into the current keyframe's observations (PnP inliers).
        matched_landmark_ids: (M,) the early landmarks those observations see again.
        T_camera_object: the PnP pose of the body in the current camera.
    """

    frame_index: int
    matched_frame_index: int
    observations: np.ndarray
    matched_landmark_ids: np.ndarray
    T_camera_object: np.ndarray


def find_loop(
    current: KeyframeDescriptors,
    pixels_left: np.ndarray,
    keyframes: Sequence[KeyframeDescriptors],
    landmarks_object: Mapping[int, np.ndarray],
    K: np.ndarray,
    config: LoopClosureConfig,
) -> LoopMatch | None:
    """The best verified loop of the current keyframe with the early keyframes, if any.

    Args:
        current: the current keyframe's ids, descriptors and accumulated rotation.
        pixels_left: (N, 2) left-image pixels of the current keyframe's observations.
        keyframes: the earlier keyframes.
        landmarks_object: landmark id -> (3,) position in the object frame.
        K: (3, 3) left camera matrix (rectified, no distortion).
        config: thresholds.

    Returns:
        The match with most PnP inliers among the candidates, or None.
    """
    turned = current.accumulated_rotation
    candidates = [kf for kf in keyframes if turned - kf.accumulated_rotation >= config.min_rotation]
    if not candidates or len(current.descriptors) < 2:
        return None
    matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
    scored = []
    for keyframe in candidates:
        pairs = _ratio_matches(matcher, current.descriptors, keyframe.descriptors, config.ratio)
        if len(pairs) >= config.min_matches:
            scored.append((len(pairs), keyframe, pairs))
    scored.sort(key=lambda item: -item[0])
    best: LoopMatch | None = None
    for _, keyframe, pairs in scored[: config.candidates]:
        match = _verify(current, pixels_left, keyframe, pairs, landmarks_object, K, config)
        if match is not None and (best is None or len(match.observations) > len(best.observations)):
            best = match
    return best


def _ratio_matches(matcher: cv2.BFMatcher, query: np.ndarray, train: np.ndarray, ratio: float) -> np.ndarray:
    """(M, 2) [query, train] index pairs that pass the ratio test."""
    if len(train) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    knn = matcher.knnMatch(np.ascontiguousarray(query), np.ascontiguousarray(train), k=2)
    pairs = [(m[0].queryIdx, m[0].trainIdx) for m in knn if len(m) == 2 and m[0].distance < ratio * m[1].distance]
    return np.asarray(pairs, dtype=np.int64).reshape(-1, 2)


def _verify(
    current: KeyframeDescriptors,
    pixels_left: np.ndarray,
    keyframe: KeyframeDescriptors,
    pairs: np.ndarray,
    landmarks_object: Mapping[int, np.ndarray],
    K: np.ndarray,
    config: LoopClosureConfig,
) -> LoopMatch | None:
    ids = keyframe.landmark_ids[pairs[:, 1]]
    known = np.array([int(i) in landmarks_object for i in ids], dtype=bool)
    pairs, ids = pairs[known], ids[known]
    if len(pairs) < config.min_matches:
        return None
    points = np.array([landmarks_object[int(i)] for i in ids], dtype=np.float64)
    found, rvec, tvec, inliers = cv2.solvePnPRansac(
        points, pixels_left[pairs[:, 0]].astype(np.float64), K, None,
        reprojectionError=config.reprojection_error, iterationsCount=200, flags=cv2.SOLVEPNP_EPNP,
    )
    if not found or inliers is None or len(inliers) < config.min_inliers:
        return None
    inliers = inliers.ravel()
    return LoopMatch(
        frame_index=current.frame_index,
        matched_frame_index=keyframe.frame_index,
        observations=pairs[inliers, 0],
        matched_landmark_ids=ids[inliers],
        T_camera_object=make_T(cv2.Rodrigues(rvec)[0], tvec.ravel()),
    )
