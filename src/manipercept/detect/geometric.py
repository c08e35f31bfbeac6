"""Class-agnostic objects standing on a support, from depth alone (no training; issue 15).

On the frame's organized point map (``docs/detectors.md`` has the figures):

1. the support: the dominant plane (a table, a belt, a floor) by RANSAC on a seeded sample
   of pixels with depth, or the highest large plane parallel to it (a table seen from above
   shows more floor than table); its largest connected piece in the image;
2. what stands on it: pixels higher above the plane than its inlier distance;
3. surfaces: 4-connected components of those pixels (``cv2.connectedComponents``), broken at
   depth steps (the farther pixel of a jump) and at concave folds, where two surfaces meet
   in a valley: a box against a taller box, an object against its support. Convex folds (a
   box's top and side) keep an object whole. Fold pixels then go to the neighbouring surface,
   one ring per pass, so masks reach the fold's middle;
4. objects: surfaces with enough points, rising at least ``min_height_m`` and at most
   ``max_height_m`` above the support, whose foot lies on it (inside the convex hull of the
   support in the plane): walls and shelves behind a table are not on it. A surface that does
   not reach down to the support joins the object framing it (``_join_pieces``).

Normals (for the folds) are cross products of central differences ``normal_offset_px``
pixels apart, on every second row and column, box-filtered; a pixel is on a concave fold
where the normals ``normal_offset_px`` to either side (along a row or a column) differ by
more than ``normal_break_deg`` and turn toward each other: ``(n_a - n_b) . (p_a - p_b) < 0``
(they turn apart across a convex fold).

Choices measured on the tabletop frames (2-core shared machine): the plane fit is numpy
(``core.planes.fit_plane_ransac``, reproducible from its seed), 0.55-0.6 ms a frame against
0.67-1.3 ms for Open3D's threaded ``segment_plane`` on the same 1000 points (``bench
geometric``, two runs); the per-pixel
steps are numba kernels: in vectorised numpy at full resolution normals, folds and steps
took ~120 ms a frame.

A frame whose depth has no reading, or no plane holding ``plane_min_inlier_fraction`` of its
sample, gives no detections. A frame without a depth image, or one whose depth does not
match its intrinsics, is an ``InputError``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

import cv2
import numba
import numpy as np

from manipercept.core.camera import depth_to_point_map
from manipercept.core.config import PIXEL_COUNT, SEED, Range, require_order
from manipercept.core.planes import fit_plane_ransac, plane_tolerance
from manipercept.core.records import Detection, RGBDFrame
from manipercept.errors import InputError

LABEL = "object"
NONE, SUPPORT, SURFACE, FOLD, STEP = 0, 1, 2, 3, 4  # pixel classes (pixel_classes)
PLANE_DRAWS = 4
"""Pixels drawn per sample point of the plane fit (those with depth are kept)."""
NORMAL_SMOOTHING_PX = 3
"""Side of the box filter over the normals (of every second row and column)."""
SUPPORT_HULL_STRIDE = 4
"""Every 4th support pixel of every second row and column spans the support's hull."""
PARALLEL_DEG = 10.0
"""A plane this close to parallel to the dominant one can be the support above it."""
PIECE_INSIDE_FRACTION = 0.9
PIECE_BOX_MARGIN = 0.1
PIECE_DEPTH_MARGIN_M = 0.02
PIECE_MAX_SHARE = 0.1
"""How a piece that does not reach the support joins the object framing it (``_join_pieces``)."""


@dataclass(frozen=True)
class GeometricConfig:
    """Attributes:
    plane_distance_m: support-plane inlier distance at 1 m (metres); it grows with depth
        squared (floor 4 mm). Points farther above the plane than this stand on it.
    plane_iterations: RANSAC hypotheses.
    plane_sample_points: valid points the hypotheses are scored on (a fixed-seed subsample).
    plane_min_inlier_fraction: the plane must hold this share of the sample, or the frame
        has no support (and no detections).
    support_min_fraction: a plane parallel to the dominant one and above it is the support
        when it holds this share of the sample (a table above the floor).
    depth_break_m: a depth step between neighbouring pixels above this (metres) at 1 m,
        times depth squared, breaks a surface.
    normal_offset_px: half span of the differences a normal is computed from, and the
        distance to either side at which normals are compared for a fold.
    normal_break_deg: normals this far apart across a concave fold break a surface.
    reclaim_px: fold pixels join the neighbouring surface within this many 4-neighbour steps.
    min_object_points: surfaces with fewer points are noise.
    min_height_m: an object rises at least this far above the support.
    max_height_m: an object rises at most this far above the support (walls, shelves and
        people do not).
    grounded_m: a surface whose lowest point is at most this high stands on the support;
        one higher up is a piece of the object that frames it, if one does.
    seed: RANSAC's seed (the same frame always gives the same detections).
    """

    plane_distance_m: Annotated[float, Range(1e-4, 0.2)] = 0.008
    plane_iterations: Annotated[int, Range(1, 100_000)] = 100
    plane_sample_points: Annotated[int, Range(3, PIXEL_COUNT.maximum)] = 1000
    plane_min_inlier_fraction: Annotated[float, Range(0.0, 1.0)] = 0.2
    support_min_fraction: Annotated[float, Range(0.0, 1.0)] = 0.1
    depth_break_m: Annotated[float, Range(1e-4, 1.0)] = 0.02
    normal_offset_px: Annotated[int, Range(1, 64)] = 3
    normal_break_deg: Annotated[float, Range(0.0, 180.0)] = 35.0
    reclaim_px: Annotated[int, Range(0, 256)] = 6
    min_object_points: Annotated[int, PIXEL_COUNT] = 150
    min_height_m: Annotated[float, Range(0.0, 10.0)] = 0.015
    max_height_m: Annotated[float, Range(0.0, 10.0)] = 0.5
    grounded_m: Annotated[float, Range(0.0, 10.0)] = 0.03
    seed: Annotated[int, SEED] = 0

    def __post_init__(self) -> None:
        require_order(self, ("min_height_m", "max_height_m"))


class GeometricDetector:
    """Objects on the dominant support plane of an RGB-D frame, each labelled ``object``."""

    def __init__(self, config: GeometricConfig = GeometricConfig()):
        self.config = config

    def detect(self, frame: RGBDFrame) -> list[Detection]:
        """Box, mask and score 1 of each object standing on the frame's support.

        Args:
            frame: an RGB-D frame (depth needed).

        Returns:
            Detections in the order of their top-left-most pixel (raster order); empty when
            the frame has no support plane.

        Raises:
            InputError: the frame has no depth image, or its size is not the intrinsics'.
        """
        config = self.config
        if frame.depth is None:
            raise InputError(frame.name or "frame", "the geometric detector needs a depth image")
        if frame.depth.shape != (frame.intrinsics.height, frame.intrinsics.width):
            raise InputError(frame.name or "frame", f"depth is {frame.depth.shape[1]}x{frame.depth.shape[0]}, "
                                                    f"intrinsics {frame.intrinsics.width}x{frame.intrinsics.height}")
        point_map = depth_to_point_map(frame.depth, frame.intrinsics)

        # 1. The support: the highest large plane parallel to the dominant one (a table above
        #    the floor it stands on).
        plane = support_plane(point_map, config)
        if plane is None:
            return []

        # 2.-3. Every pixel: on the support, or above it on a surface, a concave fold or the far
        #       side of a depth step. The support's largest piece in the image is the support.
        codes = pixel_classes(point_map, plane, config)
        support = _largest_piece(codes[::2, ::2] == SUPPORT)  # every second row and column outline it
        count, labels = cv2.connectedComponents((codes == SURFACE).view(np.uint8), connectivity=4)
        labels = reclaim_folds(labels, codes == FOLD, config.reclaim_px)

        # 4. Objects: surfaces of an object's size and height, their foot on the support;
        #    one that does not reach down to the support joins the object that frames it.
        sizes, top, bottom, mean, boxes, depths = _label_stats(labels, point_map, plane, count)
        candidates = np.flatnonzero((sizes >= config.min_object_points) & (top >= config.min_height_m)
                                    & (top <= config.max_height_m))
        feet = mean[candidates] - (mean[candidates] @ plane[:3] + plane[3])[:, None] * plane[:3]
        candidates = candidates[_inside_support(point_map[::2, ::2][support][::SUPPORT_HULL_STRIDE], plane, feet)]
        owner = _join_pieces(candidates, bottom <= config.grounded_m, sizes, mean[:, 2], boxes, depths)
        detections = []
        for label in np.unique(owner[candidates]):
            members = np.flatnonzero(owner == label)
            (c0, r0), (c1, r1) = boxes[members, :2].min(axis=0), boxes[members, 2:].max(axis=0)
            mask = np.zeros(labels.shape, dtype=bool)
            mask[r0:r1, c0:c1] = np.isin(labels[r0:r1, c0:c1], members)
            detections.append(Detection(np.array([c0, r0, c1, r1], dtype=np.float64), LABEL, 1.0, mask))
        return detections


def _join_pieces(candidates: np.ndarray, grounded: np.ndarray, sizes: np.ndarray, mean_z: np.ndarray,
                 boxes: np.ndarray, depths: np.ndarray) -> np.ndarray:
    """(labels,) the object label of each surface label, 0 for none.

    A candidate that does not reach down to the support (a bottle's handle cut off at its
    hole, 6 % of the bottle's pixels; a stereo smear above a mug's rim, 1 %) joins the largest
    grounded candidate at least ``1 / PIECE_MAX_SHARE`` times its size whose box
    (widened by ``PIECE_BOX_MARGIN`` of its size on each side, Algorithm 2's expanded box of
    seed 000) holds ``PIECE_INSIDE_FRACTION`` of its box and whose depth range, widened by
    ``PIECE_DEPTH_MARGIN_M``, holds its mean depth; otherwise it is an object of its own (a
    can stacked on a tin; a small object stacked on a much larger one joins it).
    """
    owner = np.zeros(len(sizes), dtype=np.int64)
    owner[candidates] = candidates
    hosts = candidates[grounded[candidates]]
    hosts = hosts[np.argsort(-(boxes[hosts, 2] - boxes[hosts, 0]) * (boxes[hosts, 3] - boxes[hosts, 1]), kind="stable")]
    for piece in candidates[~grounded[candidates]]:
        c0, r0, c1, r1 = boxes[piece]
        margin = PIECE_BOX_MARGIN * (boxes[hosts, 2:] - boxes[hosts, :2])
        h0, h1 = boxes[hosts, :2] - margin, boxes[hosts, 2:] + margin
        overlap = (np.clip(np.minimum(h1[:, 0], c1) - np.maximum(h0[:, 0], c0), 0, None)
                   * np.clip(np.minimum(h1[:, 1], r1) - np.maximum(h0[:, 1], r0), 0, None))
        framed = (overlap >= PIECE_INSIDE_FRACTION * (c1 - c0) * (r1 - r0)) \
            & (PIECE_MAX_SHARE * sizes[hosts] >= sizes[piece]) \
            & (depths[hosts, 0] - PIECE_DEPTH_MARGIN_M <= mean_z[piece]) \
            & (mean_z[piece] <= depths[hosts, 1] + PIECE_DEPTH_MARGIN_M)
        if framed.any():
            owner[piece] = hosts[np.argmax(framed)]
    return owner


def support_plane(point_map: np.ndarray, config: GeometricConfig) -> np.ndarray | None:
    """The support among the planes of an (H, W, 3) point map, or None when none dominates.

    The dominant plane of up to ``plane_sample_points`` points with depth (drawn among
    ``PLANE_DRAWS`` times as many pixels: fewer where most pixels have none) first; then,
    while the points above it hold another plane parallel to it (within ``PARALLEL_DEG``)
    with ``support_min_fraction`` of the sample, that one: a table seen from above shows less
    table than floor.
    """
    rng = np.random.default_rng(config.seed)
    points = point_map.reshape(-1, 3)
    draws = points[rng.integers(0, len(points), PLANE_DRAWS * config.plane_sample_points)]
    sample = draws[np.isfinite(draws[:, 2])][:config.plane_sample_points]
    plane = fit_plane_ransac(sample, config.plane_distance_m, config.plane_iterations, rng,
                             config.plane_min_inlier_fraction)
    while plane is not None:
        rest = sample[sample @ plane[:3] + plane[3] > 2 * plane_tolerance(sample[:, 2], config.plane_distance_m)]
        if len(rest) < config.support_min_fraction * len(sample):
            break
        higher = fit_plane_ransac(rest, config.plane_distance_m, config.plane_iterations, rng,
                                  config.support_min_fraction * len(sample) / len(rest))
        if higher is None or higher[:3] @ plane[:3] < np.cos(np.radians(PARALLEL_DEG)):
            break
        plane, sample = higher, rest
    return plane


def _largest_piece(mask: np.ndarray) -> np.ndarray:
    """The largest 8-connected component of a bool mask."""
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask.view(np.uint8), connectivity=8)
    if count < 2:
        return mask
    return labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))


def pixel_classes(point_map: np.ndarray, plane: np.ndarray, config: GeometricConfig) -> np.ndarray:
    """(H, W) uint8 class of every pixel: NONE, SUPPORT, SURFACE, FOLD or STEP.

    Normals are those of every second row and column (a quarter of the work; the fold bands
    they mark are closed by the reclaim anyway), smoothed over ``NORMAL_SMOOTHING_PX`` (a box
    filter) before they are compared: raw normals from differences 3 px apart tilt by 20-30
    degrees under Kinect-class noise at 1 m, enough to mark folds all over a flat table.
    """
    normals = _normal_map(point_map[::2, ::2], max(1, round(config.normal_offset_px / 2)))
    normals = cv2.blur(normals, (NORMAL_SMOOTHING_PX, NORMAL_SMOOTHING_PX))
    return _classify(point_map, normals, plane, config.plane_distance_m, config.normal_offset_px,
                     np.cos(np.radians(config.normal_break_deg)), config.depth_break_m)


@numba.njit(cache=True)
def _normal_map(points: np.ndarray, k: int) -> np.ndarray:
    """(H, W, 3) float32 unit normals toward the camera from central differences k px apart;
    zero where a neighbour lacks depth and on the border k px wide."""
    height, width = points.shape[:2]
    normals = np.zeros((height, width, 3), dtype=np.float32)
    for r in range(k, height - k):
        for c in range(k, width - k):
            ux = points[r, c + k, 0] - points[r, c - k, 0]
            uy = points[r, c + k, 1] - points[r, c - k, 1]
            uz = points[r, c + k, 2] - points[r, c - k, 2]
            vx = points[r + k, c, 0] - points[r - k, c, 0]
            vy = points[r + k, c, 1] - points[r - k, c, 1]
            vz = points[r + k, c, 2] - points[r - k, c, 2]
            # v x u points toward the camera for a surface facing it (u along x, v along y).
            nx = vy * uz - vz * uy
            ny = vz * ux - vx * uz
            nz = vx * uy - vy * ux
            length = np.sqrt(nx * nx + ny * ny + nz * nz)
            if length > 0:  # False for NaN
                normals[r, c, 0] = nx / length
                normals[r, c, 1] = ny / length
                normals[r, c, 2] = nz / length
    return normals


@numba.njit(cache=True, inline="always")
def _farther(z: float, neighbour: float, step_at_1m: float) -> bool:
    """The pixel at depth z is the far side of a step to its neighbour (False for NaN)."""
    return neighbour < z and z - neighbour > step_at_1m * neighbour * neighbour


@numba.njit(cache=True, inline="always")
def _concave(points: np.ndarray, normals: np.ndarray, ra: int, ca: int, rb: int, cb: int, cos_break: float) -> bool:
    """Normals at a and b differ by more than the break angle and turn toward each other."""
    ax, ay, az = normals[ra // 2, ca // 2, 0], normals[ra // 2, ca // 2, 1], normals[ra // 2, ca // 2, 2]
    bx, by, bz = normals[rb // 2, cb // 2, 0], normals[rb // 2, cb // 2, 1], normals[rb // 2, cb // 2, 2]
    la = np.sqrt(ax * ax + ay * ay + az * az)
    lb = np.sqrt(bx * bx + by * by + bz * bz)
    if la == 0 or lb == 0:
        return False
    ax, ay, az, bx, by, bz = ax / la, ay / la, az / la, bx / lb, by / lb, bz / lb
    turn = ((ax - bx) * (points[ra, ca, 0] - points[rb, cb, 0]) + (ay - by) * (points[ra, ca, 1] - points[rb, cb, 1])
            + (az - bz) * (points[ra, ca, 2] - points[rb, cb, 2]))
    return ax * bx + ay * by + az * bz < cos_break and turn < 0  # False for NaN points


@numba.njit(cache=True)
def _label_stats(labels: np.ndarray, points: np.ndarray, plane: np.ndarray, count: int):
    """Per label (count rows): pixels, greatest and least height above the plane, mean point
    (3), box (c0, r0, c1, r1; exclusive ends) and depth range (near, far)."""
    sizes = np.zeros(count, dtype=np.int64)
    top = np.full(count, -np.inf)
    bottom = np.full(count, np.inf)
    mean = np.zeros((count, 3))
    boxes = np.zeros((count, 4), dtype=np.int64)
    boxes[:, 0], boxes[:, 1] = labels.shape[1], labels.shape[0]
    depths = np.zeros((count, 2))
    depths[:, 0], depths[:, 1] = np.inf, -np.inf
    rows, cols = labels.shape
    for r in range(rows):
        for c in range(cols):
            label = labels[r, c]
            if label > 0:
                above = plane[0] * points[r, c, 0] + plane[1] * points[r, c, 1] + plane[2] * points[r, c, 2] + plane[3]
                sizes[label] += 1
                top[label] = max(top[label], above)
                bottom[label] = min(bottom[label], above)
                for i in range(3):
                    mean[label, i] += points[r, c, i]
                boxes[label, 0], boxes[label, 1] = min(boxes[label, 0], c), min(boxes[label, 1], r)
                boxes[label, 2], boxes[label, 3] = max(boxes[label, 2], c + 1), max(boxes[label, 3], r + 1)
                depths[label, 0] = min(depths[label, 0], points[r, c, 2])
                depths[label, 1] = max(depths[label, 1], points[r, c, 2])
    for label in range(count):
        if sizes[label]:
            mean[label] /= sizes[label]
    return sizes, top, bottom, mean, boxes, depths


@numba.njit(cache=True)
def _classify(points: np.ndarray, normals: np.ndarray, plane: np.ndarray, plane_distance_m: float, k: int,
              cos_break: float, step_at_1m: float) -> np.ndarray:
    """(H, W) uint8: SUPPORT within the inlier distance of the plane; above it, STEP on the far side
    of a depth step to a 4-neighbour, else FOLD where the normals k px to either side (along
    the row or the column) turn toward each other by more than the break angle, else SURFACE;
    NONE below the plane and without depth."""
    height, width = points.shape[:2]
    codes = np.zeros((height, width), dtype=np.uint8)
    for r in range(height):
        for c in range(width):
            z = points[r, c, 2]
            above = plane[0] * points[r, c, 0] + plane[1] * points[r, c, 1] + plane[2] * z + plane[3]
            tolerance = plane_tolerance(z, plane_distance_m)
            if abs(above) <= tolerance:
                codes[r, c] = SUPPORT
            elif not above > tolerance:  # below, or no depth
                continue
            elif (r > 0 and _farther(z, points[r - 1, c, 2], step_at_1m)) \
                    or (r + 1 < height and _farther(z, points[r + 1, c, 2], step_at_1m)) \
                    or (c > 0 and _farther(z, points[r, c - 1, 2], step_at_1m)) \
                    or (c + 1 < width and _farther(z, points[r, c + 1, 2], step_at_1m)):
                codes[r, c] = STEP
            elif k <= r < height - k and k <= c < width - k and (
                    _concave(points, normals, r, c - k, r, c + k, cos_break)
                    or _concave(points, normals, r - k, c, r + k, c, cos_break)):
                codes[r, c] = FOLD
            else:
                codes[r, c] = SURFACE
    return codes


@numba.njit(cache=True)
def reclaim_folds(labels: np.ndarray, folds: np.ndarray, reach_px: int) -> np.ndarray:
    """Labels grown into the fold pixels, one 4-neighbour ring per pass, ``reach_px`` passes.

    A fold pixel takes the label its first labelled 4-neighbour (up, down, left, right) had
    after the previous pass, so a fold band between two surfaces splits down its middle.
    """
    rows, cols = labels.shape
    labels = labels.copy()
    flat = labels.ravel()
    pending = np.flatnonzero(folds.ravel() & (flat == 0))
    for _ in range(reach_px):
        taken = np.zeros(len(pending), dtype=labels.dtype)
        for i in range(len(pending)):
            r, c = pending[i] // cols, pending[i] % cols
            if r > 0 and labels[r - 1, c]:
                taken[i] = labels[r - 1, c]
            elif r + 1 < rows and labels[r + 1, c]:
                taken[i] = labels[r + 1, c]
            elif c > 0 and labels[r, c - 1]:
                taken[i] = labels[r, c - 1]
            elif c + 1 < cols and labels[r, c + 1]:
                taken[i] = labels[r, c + 1]
        for i in range(len(pending)):
            flat[pending[i]] = taken[i]
        pending = pending[taken == 0]
        if not len(pending) or len(pending) == len(taken):
            break
    return labels


def _inside_support(support_points: np.ndarray, plane: np.ndarray, feet: np.ndarray) -> np.ndarray:
    """(len(feet),) bool: the points lie inside the convex hull of the support's points, in the plane."""
    u = np.cross(plane[:3], [1.0, 0.0, 0.0] if abs(plane[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(plane[:3], u)
    basis = np.stack([u, v], axis=1)
    hull = cv2.convexHull((support_points @ basis).astype(np.float32))
    inside = np.zeros(len(feet), dtype=bool)
    for i, foot in enumerate(feet @ basis):
        if np.all(np.isfinite(foot)):
            inside[i] = cv2.pointPolygonTest(hull, (float(foot[0]), float(foot[1])), False) >= 0
    return inside
