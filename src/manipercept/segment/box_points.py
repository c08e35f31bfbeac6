"""An object's points from its box alone (no mask), on real clutter.

A box drawn around an object also frames what is not the object: its support (table,
floor), what lies behind it (walls, the far room, seen past the silhouette) and neighbours
that share the box. Per box, on the organized point map of the box and a ring around it:

1. the support: a plane fitted by RANSAC to the ring's points (the ring holds the support
   and the background, not the object); its inliers inside the box are dropped;
2. surfaces: 4-connected components of what is left, broken at depth discontinuities (the
   farther pixel of a jump is dropped, which also drops flying pixels at the silhouette);
3. the object: among the components the box frames (mostly inside it: what extends well past
   the box is background or a neighbour), the largest one that reaches the box's central
   region; smaller framed pieces at the object's own depth join it (a hole or a dark patch
   in the depth splits a surface).

The plane fit is ``core.planes.fit_plane_ransac`` (numpy) on 1000 of the ring's points drawn
from ``seed``: reproducible, where Open3D's ``segment_plane`` draws its hypotheses on several
threads and could pick another plane from run to run. Measured on a 10k-point ring with 100
hypotheses (median of 20, load average 6-8): Open3D on every point 11.4 ms, numpy on 1000
points 0.6 ms, on 2000 points 2.2-12 ms (its (2000 x 100) products wait on BLAS threads);
tabletop's box-only figures were unchanged (4 episodes, seed 0: 12.66 mm median both ways).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

import cv2
import numpy as np

from manipercept.core.config import PIXEL_COUNT, SEED, Range
from manipercept.core.planes import far_side_of_depth_steps, fit_plane_ransac, plane_tolerance


@dataclass(frozen=True)
class BoxPointsConfig:
    """Attributes:
    ring_fraction: width of the ring around the box, as a fraction of the box's larger side.
    ring_min_px: the ring is at least this wide (pixels).
    plane_distance_m: RANSAC inlier distance of the support plane at 1 m; it grows with
        depth squared, as a depth camera's axial noise does (floor 4 mm).
    plane_iterations: RANSAC hypotheses.
    plane_min_inlier_fraction: the best plane must hold this share of the ring's points, or
        no support is removed.
    depth_jump_rel: a depth step between neighbouring pixels above this fraction of the
        depth breaks a surface.
    center_fraction: the central region is this fraction of the box's width and height.
    min_framed_fraction: a component is framed by the box when at least this share of its
        pixels (box + ring) lies inside the box.
    join_depth_margin_m: a framed piece joins the object when its median depth lies within
        the object's depth range widened by this.
    min_component_px: components smaller than this are noise.
    plane_sample_points: the plane is fitted on at most this many of the ring's points, drawn at random.
    seed: the draws of the sample and of RANSAC's hypotheses (the same box, the same points).
    """

    ring_fraction: Annotated[float, Range(0.0, 2.0)] = 0.15
    ring_min_px: Annotated[int, Range(1, 1000)] = 8
    plane_distance_m: Annotated[float, Range(0.0, 1.0)] = 0.008
    plane_iterations: Annotated[int, Range(1, 100000)] = 100
    plane_min_inlier_fraction: Annotated[float, Range(0.0, 1.0)] = 0.3
    plane_sample_points: Annotated[int, PIXEL_COUNT] = 1000
    depth_jump_rel: Annotated[float, Range(0.0, 10.0)] = 0.03
    center_fraction: Annotated[float, Range(0.01, 1.0)] = 0.5
    min_framed_fraction: Annotated[float, Range(0.0, 1.0)] = 0.6
    join_depth_margin_m: Annotated[float, Range(0.0, 1.0)] = 0.02
    min_component_px: Annotated[int, PIXEL_COUNT] = 20
    seed: Annotated[int, SEED] = 0


@dataclass(frozen=True)
class BoxPoints:
    """The object's pixels and points in one box.

    Attributes:
        points: (N, 3) float32 camera-frame points of the object (N = 0 when none is found).
        mask: (h, w) bool object pixels inside ``window``.
        window: (c0, r0, c1, r1) pixels of the box and its ring that ``mask`` covers.
        plane: (4,) support plane n . p + d = 0 in the camera frame (n toward the camera),
            or None when the ring held no dominant plane.
    """

    points: np.ndarray
    mask: np.ndarray
    window: tuple[int, int, int, int]
    plane: np.ndarray | None


def box_object_points(point_map: np.ndarray, box: tuple[int, int, int, int],
                      config: BoxPointsConfig = BoxPointsConfig()) -> BoxPoints:
    """The object a box frames, apart from its support, the background and its neighbours.

    Args:
        point_map: (H, W, 3) float32 camera-frame points, NaN without depth.
        box: (c0, r0, c1, r1) integer pixels of the box inside the image (``box_pixels``).
        config: ring, plane, discontinuity and selection settings.

    Returns:
        The object's points and mask (empty when no surface is framed by the box).
    """
    height, width = point_map.shape[:2]
    c0, r0, c1, r1 = box
    ring = max(config.ring_min_px, int(round(config.ring_fraction * max(c1 - c0, r1 - r0))))
    e0, f0, e1, f1 = max(c0 - ring, 0), max(r0 - ring, 0), min(c1 + ring, width), min(r1 + ring, height)
    window = point_map[f0:f1, e0:e1]
    z = window[..., 2]
    valid = np.isfinite(z)
    inside = np.zeros(z.shape, dtype=bool)
    inside[r0 - f0:r1 - f0, c0 - e0:c1 - e0] = True

    # 1. The support: a plane through the ring, its inliers dropped everywhere in the window.
    ring_points = window[valid & ~inside]
    rng = np.random.default_rng(config.seed)
    if len(ring_points) > config.plane_sample_points:
        ring_points = ring_points[rng.choice(len(ring_points), config.plane_sample_points, replace=False)]
    plane = fit_plane_ransac(ring_points, config.plane_distance_m, config.plane_iterations, rng,
                             config.plane_min_inlier_fraction)
    keep = valid.copy()
    if plane is not None:
        with np.errstate(invalid="ignore"):
            distance = window @ plane[:3] + plane[3]
            keep &= ~(np.abs(distance) <= plane_tolerance(z, config.plane_distance_m))

    # 2. Surfaces: components of what is left, broken at depth steps.
    keep &= ~far_side_of_depth_steps(z, config.depth_jump_rel, power=1)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(keep.view(np.uint8), connectivity=4)
    in_box = np.bincount(labels[inside], minlength=count)
    total = stats[:, cv2.CC_STAT_AREA]
    h, w = r1 - r0, c1 - c0
    ch, cw = max(1, int(h * config.center_fraction)), max(1, int(w * config.center_fraction))
    center = np.zeros(z.shape, dtype=bool)
    center[r0 - f0 + (h - ch) // 2:r0 - f0 + (h + ch) // 2, c0 - e0 + (w - cw) // 2:c0 - e0 + (w + cw) // 2] = True
    in_center = np.bincount(labels[center], minlength=count)
    in_box[0] = in_center[0] = 0  # label 0: what was dropped

    # 3. The object: the largest framed surface reaching the center, else the largest framed
    #    one, else the one covering most of the center (nearest first on ties).
    framed = (in_box >= config.min_component_px) & (in_box >= config.min_framed_fraction * total)
    candidates = np.flatnonzero(framed & (in_center > 0))
    if not len(candidates):
        candidates = np.flatnonzero(framed)
    if len(candidates):
        chosen = int(candidates[np.argmax(in_box[candidates])])
    elif in_center.max() >= config.min_component_px:
        chosen = int(np.argmax(in_center))
    else:
        return BoxPoints(np.empty((0, 3), np.float32), np.zeros(z.shape, dtype=bool), (e0, f0, e1, f1), plane)
    mask = (labels == chosen) & inside
    lo, hi = np.percentile(z[mask], [2, 98])
    # Framed pieces at the object's own depth are the same object split by a hole in the depth.
    for label in np.flatnonzero(framed):
        if label != chosen:
            piece = (labels == label) & inside
            depth = float(np.median(z[piece]))
            if lo - config.join_depth_margin_m <= depth <= hi + config.join_depth_margin_m:
                mask |= piece
    return BoxPoints(window[mask], mask, (e0, f0, e1, f1), plane)
