"""Sparse stereo front end of seed 001: triangulated keypoints and 2D-3D correspondences.

A frame: rectify the pair (``stereo/rectify.Rectifier``), detect ORB or AKAZE keypoints on the
rectified left image where it shows something (the background is removed, black), keep the
strongest in each ``grid_px`` cell so they spread over every body, match them to the right
image's keypoints by descriptor within the epipolar row and the disparity range of the depth
range, refine each match to sub-pixel by normalised cross-correlation of patches along the row
(the paper's "image block correlation"), and triangulate. Two frames: match the descriptors of
frame k-1's triangulated keypoints to frame k's keypoints (nearest neighbour) and keep the
matches Grid-based Motion Statistics accepts (``cv2.xfeatures2d.matchGMS``, the paper's [35]),
then place every triangulated previous keypoint by block correlation (Lucas-Kanade patch
tracking, started from the nearest GMS match's displacement, checked by tracking back): 3-D
points of frame k-1 with their pixels in frame k, what the segmentation samples PnP from.

"Camera" here is the rectified left camera: points, pixels and ``intrinsics`` agree with each
other; ``T_left_camera`` takes its coordinates into the original left camera frame.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Annotated, Literal

import cv2
import numpy as np
from scipy.spatial import cKDTree

from manipercept.core.config import Range, require_order
from manipercept.core.records import Correspondences, StereoFrame, StereoKeypoints
from manipercept.stereo.dense import to_grey
from manipercept.stereo.geometry import disparity_from_depth, points_from_disparity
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
    depth_range: (near, far) metres the matched points may lie in (the disparity search range;
        the turntable scene's objects lie within 0.28-0.5 m).
    unique_margin: the best half-resolution correlation along the row must beat every other
        (3 half-resolution pixels or more away) by this much.
    patch_radius: half side of the correlation patch, pixels.
    search_px: the full-resolution correlation searches this far either side of the
        half-resolution match.
    min_ncc: the least correlation of an accepted stereo match.
    gms_threshold: GMS's threshold factor (higher keeps fewer, surer matches).
    refine_px: a point whose patch tracking ends farther than this from where the nearest
        GMS match's displacement put it is dropped.
    seed_radius_px: a point takes the displacement of the nearest GMS match within this.
    backtrack_px: tracking the point back must return within this of where it started.
    unseeded_levels: pyramid levels of a second Lucas-Kanade, from the point's own pixel, for
        the points the seeded one lost (0: none); checked by tracking back only.
    """

    detector: Literal["orb", "akaze"] = "orb"
    max_features: Annotated[int, Range(10, 200000)] = 8000
    fast_threshold: Annotated[int, Range(1, 255)] = 8
    akaze_threshold: Annotated[float, Range(1e-6, 1.0)] = 2e-4
    grid_px: Annotated[int, Range(1, 256)] = 5
    min_intensity: Annotated[int, Range(0, 255)] = 4
    depth_range: Annotated[tuple[float, float], Range(0.01, 100.0)] = (0.28, 0.5)
    unique_margin: Annotated[float, Range(0.0, 2.0)] = 0.1
    patch_radius: Annotated[int, Range(1, 20)] = 5
    search_px: Annotated[int, Range(1, 20)] = 2
    min_ncc: Annotated[float, Range(-1.0, 1.0)] = 0.7
    gms_threshold: Annotated[float, Range(0.0, 100.0)] = 6.0
    refine_px: Annotated[float, Range(0.0, 100.0)] = 3.0
    seed_radius_px: Annotated[float, Range(0.0, 10000.0)] = 40.0
    backtrack_px: Annotated[float, Range(0.0, 100.0)] = 0.5
    unseeded_levels: Annotated[int, Range(0, 6)] = 3

    def __post_init__(self) -> None:
        require_order(self, "depth_range")


def _detector(config: KeypointFrontendConfig) -> cv2.Feature2D:
    if config.detector == "akaze":
        return cv2.xfeatures2d.AKAZE.create(threshold=config.akaze_threshold)
    return cv2.ORB.create(nfeatures=config.max_features, fastThreshold=config.fast_threshold, edgeThreshold=31,
                          patchSize=31)


def _foreground(grey: np.ndarray, config: KeypointFrontendConfig) -> np.ndarray:
    """uint8 mask where keypoints may sit: lit pixels with a whole patch of lit pixels around."""
    lit = (grey >= config.min_intensity).astype(np.uint8)
    side = 2 * (config.patch_radius + config.search_px) + 1
    return cv2.erode(lit, np.ones((side, side), np.uint8))


def _grid_strongest(keypoints: Sequence[cv2.KeyPoint], grid_px: int) -> list[cv2.KeyPoint]:
    """The strongest keypoint of each grid cell."""
    if not keypoints:
        return []
    uv = np.array([k.pt for k in keypoints])
    response = np.array([k.response for k in keypoints])
    cells = (uv[:, 1] // grid_px).astype(np.int64) * 100000 + (uv[:, 0] // grid_px).astype(np.int64)
    order = np.argsort(-response, kind="stable")
    _, first = np.unique(cells[order], return_index=True)
    return [keypoints[i] for i in order[first]]


def _describe(grey: np.ndarray, mask: np.ndarray, config: KeypointFrontendConfig) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) pixels and (N, D) descriptors of the grid's strongest keypoints inside ``mask``."""
    detector = _detector(config)
    keypoints: Sequence[cv2.KeyPoint] = _grid_strongest(detector.detect(grey, mask), config.grid_px)
    keypoints, descriptors = detector.compute(grey, keypoints)
    if descriptors is None or not keypoints:
        return np.zeros((0, 2)), np.zeros((0, 32), np.uint8)
    return np.array([k.pt for k in keypoints], dtype=np.float64), descriptors


def describe_at(image: np.ndarray, pixels: np.ndarray, config: KeypointFrontendConfig = KeypointFrontendConfig()
                ) -> tuple[np.ndarray, np.ndarray]:
    """The detector's descriptors of patches at given pixels, upright (angle 0), so that a point
    tracked for many frames can be described as it looks now.

    Returns:
        (N, D) uint8 descriptors (zeros where none) and (N,) bool: described (the detector
        leaves out patches at the image border).
    """
    detector = _detector(config)
    side = 31.0
    given = [cv2.KeyPoint(float(u), float(v), side, 0.0, 0.0, 0, i) for i, (u, v) in enumerate(pixels)]
    kept, descriptors = detector.compute(image, given)
    ok = np.zeros(len(pixels), bool)
    out = np.zeros((len(pixels), detector.descriptorSize()), np.uint8)
    if descriptors is not None and kept:
        rows = np.array([k.class_id for k in kept])
        ok[rows], out[rows] = True, descriptors
    return out, ok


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
    f, cx1, cx2 = float(P1[0, 0]), float(P1[0, 2]), float(P2[0, 2])
    baseline = rectifier.baseline
    foreground = _foreground(left, config)
    uv_left, descriptors = _describe(left, foreground, config)
    pixels = np.round(uv_left).astype(np.int64)
    points = np.full((len(pixels), 3), np.nan)
    intrinsics = rectifier.intrinsics
    record = StereoKeypoints(pixels=pixels.astype(np.float64), points_camera=points, descriptors=descriptors,
                             intrinsics=intrinsics, T_left_camera=rectifier.T_left_rectleft.copy(),
                             image=left)
    if len(pixels) == 0:
        return record

    # Integer disparity: the best normalised correlation along the row, within the disparity
    # range of the depth range, searched at half resolution (8x fewer operations) and confirmed
    # at full resolution below. The toed-in pair's image disparities u_l - u_r = d + cx1 - cx2
    # run from negative to positive. One matchTemplate per keypoint: a loop over keypoints, not
    # pixels (~30 us each).
    near, far = config.depth_range
    radius, half = config.patch_radius, max(config.patch_radius // 2, 2)
    height, width = left.shape
    left_half, right_half = cv2.pyrDown(left), cv2.pyrDown(right)
    half_height, half_width = left_half.shape
    d_far, d_near = disparity_from_depth(far, f, baseline), disparity_from_depth(near, f, baseline)
    lowest, highest = (d_far + cx1 - cx2) / 2.0, (d_near + cx1 - cx2) / 2.0
    u_l, v = pixels[:, 0], pixels[:, 1]
    u_h, v_h = (u_l + 1) // 2, (v + 1) // 2
    u_r0 = np.full(len(pixels), -1, np.int64)
    for i in np.flatnonzero((v_h >= half) & (v_h < half_height - half) & (u_h >= half) & (u_h < half_width - half)):
        lo = max(int(np.floor(u_h[i] - highest)), half)
        hi = min(int(np.ceil(u_h[i] - lowest)), half_width - half - 1)
        if hi - lo < 2:
            continue
        strip = right_half[v_h[i] - half:v_h[i] + half + 1, lo - half:hi + half + 1]
        template = left_half[v_h[i] - half:v_h[i] + half + 1, u_h[i] - half:u_h[i] + half + 1]
        scores = cv2.matchTemplate(strip, template, cv2.TM_CCOEFF_NORMED)[0]
        best = int(np.argmax(scores))
        peak = float(scores[best])
        scores[max(best - 2, 0):best + 3] = -1.0
        if scores.max() < peak - config.unique_margin:
            u_r0[i] = 2 * (lo + best) + (u_l[i] - 2 * u_h[i])
    q = np.flatnonzero(u_r0 >= 0)
    u_l, v, u_r0 = u_l[q], v[q], u_r0[q]

    # Sub-pixel disparity: a parabola through the correlations at the best shift and its neighbours.
    search = config.search_px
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
    keep &= (d >= d_far) & (d <= d_near)
    q, u_l, v, d = q[keep], u_l[keep], v[keep], d[keep]
    points[q] = points_from_disparity(u_l, v, d, intrinsics, baseline)
    return record


def match_frames(previous: StereoKeypoints, current: StereoKeypoints,
                 config: KeypointFrontendConfig = KeypointFrontendConfig()) -> Correspondences:
    """2D-3D correspondences: frame k-1's triangulated keypoints with their pixels in frame k.

    GMS gives the motion field: nearest-neighbour descriptor matches of all previous keypoints
    to all current ones, those GMS accepts. Block correlation then places every triangulated
    previous keypoint: its patch tracked into the current image (pyramidal Lucas-Kanade) from
    the displacement of the nearest GMS match, kept when tracking back returns within
    ``backtrack_px`` and it moved at most ``refine_px`` from that start. A point this loses (no
    GMS match near it, or only another body's) is tracked again through ``unseeded_levels``
    pyramid levels from its own pixel, kept when tracking back returns. ``index_curr`` names
    the current keypoint a GMS match landed on, -1 for a point placed by tracking alone.
    """
    empty = Correspondences(np.zeros((0, 3)), np.zeros((0, 2)), np.zeros(0, np.int64), np.zeros(0, np.int64))
    if not previous.has_point.any() or len(current.pixels) == 0:
        return empty
    matches = cv2.BFMatcher(cv2.NORM_HAMMING).match(previous.descriptors, current.descriptors)
    size = (previous.image.shape[1], previous.image.shape[0])
    # The stubs want a sequence of points; an (N, 2) float32 array is what OpenCV takes.
    kept = cv2.xfeatures2d.matchGMS(size, size,
                                    cv2.KeyPoint.convert(previous.pixels.astype(np.float32)),  # type: ignore[call-overload]
                                    cv2.KeyPoint.convert(current.pixels.astype(np.float32)),  # type: ignore[call-overload]
                                    matches,
                                    withRotation=False, withScale=False, thresholdFactor=config.gms_threshold)
    index_previous = np.flatnonzero(previous.has_point)
    start = previous.pixels[index_previous]
    index_current = np.full(len(index_previous), -1, np.int64)
    forward, keep = start.copy(), np.zeros(len(start), bool)
    if kept:
        seed_previous = np.array([m.queryIdx for m in kept], dtype=np.int64)
        seed_current = np.array([m.trainIdx for m in kept], dtype=np.int64)
        flow = current.pixels[seed_current] - previous.pixels[seed_previous]
        distance, nearest = cKDTree(previous.pixels[seed_previous]).query(start)
        seeded = np.flatnonzero(distance <= config.seed_radius_px)
        guess = start[seeded] + flow[nearest[seeded]]
        lookup = dict(zip(seed_previous.tolist(), seed_current.tolist()))
        index_current[seeded] = [lookup.get(index, -1) for index in index_previous[seeded].tolist()]
        placed, found = _track(previous.image, current.image, start[seeded], guess, 1, config)
        found &= np.linalg.norm(placed - guess, axis=1) <= config.refine_px
        forward[seeded], keep[seeded] = placed, found
    lost = np.flatnonzero(~keep)
    index_current[lost] = -1
    if config.unseeded_levels and len(lost):
        # A body that no GMS match lands on (the thin tool moving 10-20 px a frame: its points'
        # nearest match is the workpiece's) is followed by the image pyramid alone.
        placed, found = _track(previous.image, current.image, start[lost], start[lost], config.unseeded_levels,
                               config)
        forward[lost[found]], keep[lost[found]] = placed[found], True
    index_previous = index_previous[keep]
    return Correspondences(points_prev=previous.points_camera[index_previous], pixels_curr=forward[keep],
                           index_prev=index_previous, index_curr=index_current[keep])


def _track(previous: np.ndarray, current: np.ndarray, start: np.ndarray, guess: np.ndarray, levels: int,
           config: KeypointFrontendConfig) -> tuple[np.ndarray, np.ndarray]:
    """Pyramidal Lucas-Kanade of the patches at ``start`` from ``guess``, checked by tracking
    back: (N, 2) placed pixels and (N,) ok."""
    side = 2 * config.patch_radius + 1
    first = start.astype(np.float32)
    forward, status, _ = cv2.calcOpticalFlowPyrLK(previous, current, first, guess.astype(np.float32),
                                                  winSize=(side, side), maxLevel=levels,
                                                  flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
    back, status_back, _ = cv2.calcOpticalFlowPyrLK(current, previous, forward, first.copy(), winSize=(side, side),
                                                    maxLevel=levels, flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
    ok = ((status.ravel() == 1) & (status_back.ravel() == 1)
          & (np.linalg.norm(back - first, axis=1) <= config.backtrack_px))
    return forward.astype(np.float64), ok
