"""Seed 003's Algorithm 1: an object's position from feature matches inside its detection box.

Steps (paper section 4.3.1): scale the box up; on grey rectified images detect blob (KAZE) and
corner (BRISK) keypoints in the box of the left image and in the same rows of the right image;
describe corners with FREAK (binary, Hamming) and blobs with KAZE (float, L2), as MATLAB's
``extractFeatures`` pairs them; ratio-test matching per descriptor; keep matches on the same
row ("zero gradient", |y_L - y_R| <= 1 px) with positive disparity; mean disparity -> Z = f B / d
(Eq. 5), X = Z x_L / f, Y = Z y_L / f (Eq. 9) at the mean matched left point.

Coordinates are the rectified left camera's (OpenCV axes, metres); x_right = x_left - d.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

import cv2
import numpy as np

from manipercept.core.camera import CameraIntrinsics
from manipercept.core.config import Range
from manipercept.stereo.geometry import points_from_disparity


@dataclass(frozen=True)
class FeatureConfig:
    """Algorithm 1's parameters.

    Attributes:
        box_scale: the detection box is scaled by this about its center before detecting.
        freak_max_ratio: ratio test of FREAK matches (the paper raised it to 0.7).
        kaze_max_ratio: ratio test of KAZE matches (MATLAB ``matchFeatures``' default 0.6).
        max_row_difference_px: largest |y_L - y_R| of a kept match.
        kaze_threshold: KAZE detector response threshold (OpenCV's default; MATLAB's 1e-4
            finds 1.2x the points in 1.3x the time and moves the estimate by about 1 mm).
        brisk_threshold: BRISK FAST threshold (OpenCV's default).
        context_px: image kept around a search window so that scale space and descriptor
            patterns near the window's edge see real pixels.
    """

    box_scale: Annotated[float, Range(0.1, 10.0)] = 1.2
    freak_max_ratio: Annotated[float, Range(0.0, 1.0)] = 0.7
    kaze_max_ratio: Annotated[float, Range(0.0, 1.0)] = 0.6
    max_row_difference_px: Annotated[float, Range(0.0, 100.0)] = 1.0
    kaze_threshold: Annotated[float, Range(0.0, 1.0)] = 0.001
    brisk_threshold: Annotated[int, Range(0, 255)] = 30
    context_px: Annotated[int, Range(0, 1000)] = 32


@dataclass(frozen=True)
class FeatureEstimate:
    """Algorithm 1's result for one box.

    Attributes:
        position: (3,) float64 metres in the rectified left camera frame, None without matches.
        disparity_mean: mean disparity of the kept matches, pixels (NaN without matches).
        disparity_range: (min, max) disparity of the kept matches, pixels (NaN without).
        matches: kept matches.
        keypoints: keypoints detected in the left box.
    """

    position: np.ndarray | None
    disparity_mean: float
    disparity_range: tuple[float, float]
    matches: int
    keypoints: int


@dataclass(frozen=True)
class _Features:
    """Keypoints of one image region, split by descriptor: (N, 2) pixel positions + descriptors."""

    corners_uv: np.ndarray
    corners: np.ndarray | None
    blobs_uv: np.ndarray
    blobs: np.ndarray | None

    @property
    def count(self) -> int:
        return len(self.corners_uv) + len(self.blobs_uv)

    def inside(self, window: tuple[int, int, int, int]) -> _Features:
        """The features whose pixel lies in ``window`` (x0, y0, x1, y1)."""
        keep_c, keep_b = (_in_window(uv, window) for uv in (self.corners_uv, self.blobs_uv))
        return _Features(self.corners_uv[keep_c], None if self.corners is None else self.corners[keep_c],
                         self.blobs_uv[keep_b], None if self.blobs is None else self.blobs[keep_b])


def scaled_box(box: np.ndarray, scale: float, width: int, height: int) -> tuple[int, int, int, int]:
    """Integer window (x0, y0, x1, y1) of ``box`` scaled about its center, clipped to the image."""
    center, half = (box[:2] + box[2:]) / 2.0, (box[2:] - box[:2]) * scale / 2.0
    x0, y0 = np.floor(center - half).astype(int)
    x1, y1 = np.ceil(center + half).astype(int)
    return max(x0, 0), max(y0, 0), min(x1, width), min(y1, height)


def feature_position(
    left_grey: np.ndarray,
    right_grey: np.ndarray,
    intrinsics: CameraIntrinsics,
    baseline: float,
    box: np.ndarray,
    max_disparity: float,
    config: FeatureConfig = FeatureConfig(),
) -> FeatureEstimate:
    """Algorithm 1 on the detection box only.

    Args:
        left_grey, right_grey: (H, W) uint8 rectified pair.
        intrinsics: rectified left camera.
        baseline: metres; the right camera sits at +baseline along x.
        box: (4,) detection box x0, y0, x1, y1 in left pixels.
        max_disparity: largest disparity expected, pixels: the right search window is the
            scaled box widened by it towards smaller x.
        config: the algorithm's parameters.
    """
    H, W = left_grey.shape
    window_left = scaled_box(box, config.box_scale, W, H)
    x0, y0, x1, y1 = window_left
    window_right = (max(x0 - int(np.ceil(max_disparity)), 0), y0, x1, y1)
    left = _detect_and_describe(left_grey, window_left, config)
    right = _detect_and_describe(right_grey, window_right, config)
    return _estimate(left, right, intrinsics, baseline, config)


def feature_position_full_image(
    left_grey: np.ndarray,
    right_grey: np.ndarray,
    intrinsics: CameraIntrinsics,
    baseline: float,
    box: np.ndarray,
    config: FeatureConfig = FeatureConfig(),
) -> FeatureEstimate:
    """Algorithm 1 as a whole-image pipeline (the benchmark's baseline): detect and describe on
    the full images, match the left features inside the scaled box against all right features.

    Arguments as ``feature_position``; no disparity bound is needed.
    """
    H, W = left_grey.shape
    full = (0, 0, W, H)
    left = _detect_and_describe(left_grey, full, config).inside(scaled_box(box, config.box_scale, W, H))
    right = _detect_and_describe(right_grey, full, config)
    return _estimate(left, right, intrinsics, baseline, config)


def _estimate(left: _Features, right: _Features, intrinsics: CameraIntrinsics, baseline: float,
              config: FeatureConfig) -> FeatureEstimate:
    """Steps 4-5: ratio-test matches per descriptor, same-row filter, Eqs. 5 and 9."""
    pairs = [_ratio_matches(left.corners, right.corners, cv2.NORM_HAMMING, config.freak_max_ratio),
             _ratio_matches(left.blobs, right.blobs, cv2.NORM_L2, config.kaze_max_ratio)]
    uv_left = np.concatenate([left.corners_uv[pairs[0][0]], left.blobs_uv[pairs[1][0]]])
    uv_right = np.concatenate([right.corners_uv[pairs[0][1]], right.blobs_uv[pairs[1][1]]])
    disparity = uv_left[:, 0] - uv_right[:, 0]
    keep = (np.abs(uv_left[:, 1] - uv_right[:, 1]) <= config.max_row_difference_px) & (disparity > 0)
    if not keep.any():
        return FeatureEstimate(None, float("nan"), (float("nan"), float("nan")), 0, left.count)
    disparity, uv_left = disparity[keep], uv_left[keep]
    d = float(disparity.mean())
    u, v = uv_left.mean(axis=0)
    position = points_from_disparity(u, v, d, intrinsics, baseline)
    return FeatureEstimate(position, d, (float(disparity.min()), float(disparity.max())), int(keep.sum()), left.count)


def _detect_and_describe(grey: np.ndarray, window: tuple[int, int, int, int], config: FeatureConfig) -> _Features:
    """KAZE blobs (KAZE descriptors) and BRISK corners (FREAK descriptors) inside ``window``.

    Detection runs on the window plus ``context_px`` of image around it (KAZE's scale space
    costs as much as the pixels it is given), then keeps the keypoints inside the window.
    """
    H, W = grey.shape
    x0, y0, x1, y1 = window
    c = config.context_px
    cx0, cy0 = max(x0 - c, 0), max(y0 - c, 0)
    crop = np.ascontiguousarray(grey[cy0:min(y1 + c, H), cx0:min(x1 + c, W)])
    xf = cv2.xfeatures2d
    blob_points, blobs = xf.KAZE.create(threshold=config.kaze_threshold).detectAndCompute(crop, None)
    corner_points = xf.BRISK.create(thresh=config.brisk_threshold).detect(crop, None)
    corner_points, corners = xf.FREAK.create().compute(crop, corner_points)
    offset = np.array([cx0, cy0], dtype=np.float64)
    return _Features(_uv(corner_points) + offset, corners, _uv(blob_points) + offset, blobs).inside(window)


def _ratio_matches(query: np.ndarray | None, train: np.ndarray | None, norm: int,
                   max_ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """(query indices, train indices) of nearest neighbours that pass Lowe's ratio test."""
    none = (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))
    if query is None or train is None or len(query) == 0 or len(train) < 2:
        return none
    knn = cv2.BFMatcher(norm).knnMatch(query, train, k=2)
    best = np.array([(m[0].queryIdx, m[0].trainIdx, m[0].distance, m[1].distance) for m in knn if len(m) == 2])
    if len(best) == 0:
        return none
    keep = best[:, 2] < max_ratio * best[:, 3]
    return best[keep, 0].astype(np.int64), best[keep, 1].astype(np.int64)


def _uv(keypoints) -> np.ndarray:
    return np.array([kp.pt for kp in keypoints], dtype=np.float64).reshape(-1, 2)


def _in_window(uv: np.ndarray, window: tuple[int, int, int, int]) -> np.ndarray:
    x0, y0, x1, y1 = window
    return (uv[:, 0] >= x0) & (uv[:, 0] < x1) & (uv[:, 1] >= y0) & (uv[:, 1] < y1)
