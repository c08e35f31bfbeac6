"""Sparse stereo front end of seed 001: triangulated keypoints and 2D-3D correspondences.

A frame: rectify the pair (``stereo/rectify.Rectifier``), detect ORB or AKAZE keypoints on the
rectified left image where it shows something (the background is removed, black), keep the
strongest in each ``grid_px`` cell so they spread over every body, match them to the right
image's keypoints by descriptor within the epipolar row and the disparity range of the depth
range, refine each match to sub-pixel by normalised cross-correlation of patches along the row
(the paper's "image block correlation"), and triangulate. Two frames: match the descriptors of
frame k-1's triangulated keypoints to frame k's keypoints (nearest neighbour) and keep the
matches Grid-based Motion Statistics accepts (``cv2.xfeatures2d.matchGMS``, the paper's [35]):
3-D points of frame k-1 with their pixels in frame k, what the segmentation samples PnP from.

"Camera" here is the rectified left camera: points, pixels and ``intrinsics`` agree with each
other; ``T_left_camera`` takes its coordinates into the original left camera frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

import cv2
import numpy as np

from manipercept.core.config import Range, require_order
from manipercept.core.records import Correspondences, StereoFrame, StereoKeypoints
from manipercept.stereo.dense import to_grey
from manipercept.stereo.rectify import Rectifier


@dataclass(frozen=True)
class KeypointFrontendConfig:
    """Attributes:
    detector: "orb" or "akaze".
    max_features: keypoints the detector may return per image before the grid thins them.
    fast_threshold: ORB's FAST threshold (low: the dot-textured surfaces have soft corners).
    akaze_threshold: AKAZE's detector response threshold.
    grid_px: keep the strongest keypoint of each grid cell of this side.
    min_intensity: pixels darker than this are background (removed) and get no keypoints.
    row_tolerance_px: a right keypoint's row may differ from the left's by this much.
    depth_range: (near, far) metres the matched points may lie in (the disparity search range).
    max_hamming: largest descriptor distance of a stereo match (bits; AKAZE's are 486 bits).
    ratio: Lowe's ratio of the best to the second-best stereo candidate.
    patch_radius: half side of the correlation patch, pixels.
    search_px: the correlation searches this far either side of the descriptor match.
    min_ncc: the least correlation of an accepted stereo match.
    gms_threshold: GMS's threshold factor (higher keeps fewer, surer matches).
    """

    detector: Literal["orb", "akaze"] = "orb"
    max_features: Annotated[int, Range(10, 200000)] = 8000
    fast_threshold: Annotated[int, Range(1, 255)] = 8
    akaze_threshold: Annotated[float, Range(1e-6, 1.0)] = 2e-4
    grid_px: Annotated[int, Range(1, 256)] = 5
    min_intensity: Annotated[int, Range(0, 255)] = 4
    row_tolerance_px: Annotated[float, Range(0.0, 20.0)] = 2.0
    depth_range: Annotated[tuple[float, float], Range(0.01, 100.0)] = (0.15, 1.0)
    max_hamming: Annotated[int, Range(0, 512)] = 80
    ratio: Annotated[float, Range(0.0, 1.0)] = 0.9
    patch_radius: Annotated[int, Range(1, 20)] = 5
    search_px: Annotated[int, Range(1, 20)] = 3
    min_ncc: Annotated[float, Range(-1.0, 1.0)] = 0.7
    gms_threshold: Annotated[float, Range(0.0, 100.0)] = 6.0

    def __post_init__(self) -> None:
        require_order(self, "depth_range")


def _detector(config: KeypointFrontendConfig) -> cv2.Feature2D:
    if config.detector == "akaze":
        return cv2.AKAZE_create(threshold=config.akaze_threshold)
    return cv2.ORB_create(nfeatures=config.max_features, fastThreshold=config.fast_threshold, edgeThreshold=15,
                          patchSize=15)


def _foreground(grey: np.ndarray, config: KeypointFrontendConfig) -> np.ndarray:
    """uint8 mask where keypoints may sit: lit pixels with a whole patch of lit pixels around."""
    lit = (grey >= config.min_intensity).astype(np.uint8)
    side = 2 * (config.patch_radius + config.search_px) + 1
    return cv2.erode(lit, np.ones((side, side), np.uint8))


def _grid_strongest(keypoints, grid_px: int) -> list:
    """The strongest keypoint of each grid cell."""
    if not keypoints:
        return []
    uv = np.array([k.pt for k in keypoints])
    response = np.array([k.response for k in keypoints])
    cells = (uv[:, 1] // grid_px).astype(np.int64) * 100000 + (uv[:, 0] // grid_px).astype(np.int64)
    order = np.argsort(-response, kind="stable")
    _, first = np.unique(cells[order], return_index=True)
    return [keypoints[i] for i in order[first]]


def _describe(grey: np.ndarray, mask: np.ndarray, config: KeypointFrontendConfig, grid: bool):
    detector = _detector(config)
    keypoints = detector.detect(grey, mask)
    if grid:
        keypoints = _grid_strongest(list(keypoints), config.grid_px)
    keypoints, descriptors = detector.compute(grey, keypoints)
    if descriptors is None or not keypoints:
        return np.zeros((0, 2)), np.zeros((0, 32), np.uint8)
    return np.array([k.pt for k in keypoints], dtype=np.float64), descriptors


def _patches(image: np.ndarray, u: np.ndarray, v: np.ndarray, radius: int) -> np.ndarray:
    """(N, P) float32 square patches centred on integer pixels (u, v), zero-mean, unit-norm."""
    offsets = np.arange(-radius, radius + 1)
    rows = v[:, None, None] + offsets[None, :, None]
    cols = u[:, None, None] + offsets[None, None, :]
    patches = image[rows, cols].reshape(len(u), -1).astype(np.float32)
    patches -= patches.mean(axis=1, keepdims=True)
    patches /= np.maximum(np.linalg.norm(patches, axis=1, keepdims=True), 1e-6)
    return patches


def stereo_keypoints(frame: StereoFrame, rectifier: Rectifier,
                     config: KeypointFrontendConfig = KeypointFrontendConfig()) -> StereoKeypoints:
    """Keypoints of the rectified left image, triangulated where the right image matches.

    Args:
        frame: the raw pair (grey or RGB).
        rectifier: the rig's rectification.
        config: detector, grid, stereo matching.

    Returns:
        Every kept left keypoint (pixel at the rectified left image's integer pixel) with its
        descriptor; ``points_camera`` NaN where no stereo match was accepted.

    Raises:
        InputError: the images do not have the calibration's size.
    """
    left, right = rectifier.rectify(to_grey(frame.left), to_grey(frame.right))
    P1, P2 = rectifier.calibration.P1, rectifier.calibration.P2
    f, cx1, cy1, cx2 = float(P1[0, 0]), float(P1[0, 2]), float(P1[1, 2]), float(P2[0, 2])
    baseline = rectifier.baseline
    uv_left, descriptors = _describe(left, _foreground(left, config), config, grid=True)
    uv_right, descriptors_right = _describe(right, _foreground(right, config), config, grid=False)
    pixels = np.round(uv_left).astype(np.int64)
    points = np.full((len(pixels), 3), np.nan)
    intrinsics = rectifier.intrinsics
    record = StereoKeypoints(pixels=pixels.astype(np.float64), points_camera=points, descriptors=descriptors,
                             intrinsics=intrinsics, T_left_camera=rectifier.T_left_rectleft.copy(),
                             image_size=(left.shape[1], left.shape[0]))
    if len(pixels) == 0 or len(uv_right) < 2:
        return record

    # Candidates: within the row, and at a disparity the depth range allows; d = (u_l - cx1) - (u_r - cx2).
    near, far = config.depth_range
    disparity = (uv_left[:, 0, None] - cx1) - (uv_right[None, :, 0] - cx2)
    allowed = ((np.abs(uv_left[:, 1, None] - uv_right[None, :, 1]) <= config.row_tolerance_px)
               & (disparity >= f * baseline / far) & (disparity <= f * baseline / near))
    matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
    pairs = matcher.knnMatch(descriptors, descriptors_right, k=2, mask=allowed.astype(np.uint8))
    query, train = [], []
    for candidates in pairs:
        if not candidates or candidates[0].distance > config.max_hamming:
            continue
        if len(candidates) == 2 and candidates[0].distance > config.ratio * candidates[1].distance:
            continue
        query.append(candidates[0].queryIdx)
        train.append(candidates[0].trainIdx)
    if not query:
        return record
    q, t = np.array(query), np.array(train)

    # Sub-pixel disparity: correlation of the left patch with right patches along the row.
    u_l, v = pixels[q, 0], pixels[q, 1]
    u_r0 = np.round(uv_right[t, 0]).astype(np.int64)
    radius, search = config.patch_radius, config.search_px
    height, width = left.shape
    inside = ((v - radius >= 0) & (v + radius < height) & (u_l - radius >= 0) & (u_l + radius < width)
              & (u_r0 - radius - search - 1 >= 0) & (u_r0 + radius + search + 1 < width))
    q, u_l, v, u_r0 = q[inside], u_l[inside], v[inside], u_r0[inside]
    reference = _patches(left, u_l, v, radius)
    shifts = np.arange(-search - 1, search + 2)
    scores = np.stack([np.einsum("np,np->n", reference, _patches(right, u_r0 + s, v, radius)) for s in shifts], axis=1)
    best = np.argmax(scores[:, 1:-1], axis=1) + 1
    rows = np.arange(len(q))
    s_minus, s_best, s_plus = scores[rows, best - 1], scores[rows, best], scores[rows, best + 1]
    curvature = s_minus - 2 * s_best + s_plus
    offset = np.where(curvature < 0, 0.5 * (s_minus - s_plus) / np.where(curvature < 0, curvature, -1.0), 0.0)
    keep = (s_best >= config.min_ncc) & (np.abs(offset) <= 0.5)
    u_r = u_r0 + shifts[best] + offset
    d = (u_l - cx1) - (u_r - cx2)
    keep &= (d >= f * baseline / far) & (d <= f * baseline / near)
    q, u_l, v, d = q[keep], u_l[keep], v[keep], d[keep]
    z = f * baseline / d
    points[q] = np.column_stack([(u_l - cx1) * z / f, (v - cy1) * z / f, z])
    return record


def match_frames(previous: StereoKeypoints, current: StereoKeypoints,
                 config: KeypointFrontendConfig = KeypointFrontendConfig()) -> Correspondences:
    """2D-3D correspondences: frame k-1's triangulated keypoints with their pixels in frame k.

    Nearest-neighbour descriptor matches from the previous frame's keypoints that have a 3-D
    point to all of the current frame's keypoints, filtered by GMS.
    """
    with_point = np.flatnonzero(previous.has_point)
    empty = Correspondences(np.zeros((0, 3)), np.zeros((0, 2)), np.zeros(0, np.int64), np.zeros(0, np.int64))
    if len(with_point) == 0 or len(current.pixels) == 0:
        return empty
    norm = cv2.NORM_HAMMING
    matches = cv2.BFMatcher(norm).match(previous.descriptors[with_point], current.descriptors)
    keypoints_previous = cv2.KeyPoint.convert(previous.pixels[with_point].astype(np.float32))
    keypoints_current = cv2.KeyPoint.convert(current.pixels.astype(np.float32))
    kept = cv2.xfeatures2d.matchGMS(previous.image_size, current.image_size, keypoints_previous, keypoints_current,
                                    matches, withRotation=False, withScale=False,
                                    thresholdFactor=config.gms_threshold)
    if not kept:
        return empty
    index_previous = with_point[np.array([m.queryIdx for m in kept])]
    index_current = np.array([m.trainIdx for m in kept])
    return Correspondences(points_prev=previous.points_camera[index_previous],
                           pixels_curr=current.pixels[index_current],
                           index_prev=index_previous, index_curr=index_current)

