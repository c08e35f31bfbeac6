"""Cabinet fronts and their handles among a frame's detections (seed 002).

A front detection is "front_translational" (a drawer) or "front_rotational" (a door or
flap); a "handle" detection belongs to the front whose box holds most of the handle's box
(ties: the smaller front, the one nested inside).
"""

from __future__ import annotations

from collections.abc import Callable

import cv2
import numpy as np

from manipercept.core.camera import CameraIntrinsics
from manipercept.core.planes import far_side_of_depth_steps, fit_plane_ransac, plane_tolerance
from manipercept.core.records import Detection
from manipercept.segment.detection_points import ObjectPointsConfig, SkipReason, box_pixels, object_points

FRONT_KINDS = {"front_translational": "prismatic", "front_rotational": "revolute"}
"""Front labels and the joint each stands for."""

HANDLE_LABEL = "handle"
LABELS = (*FRONT_KINDS, HANDLE_LABEL)


def front_points(point_map: np.ndarray, detection: Detection, config: ObjectPointsConfig,
                 max_points: int) -> tuple[np.ndarray, SkipReason | None]:
    """About ``max_points`` (N, 3) camera-frame points of a front, or none and the reason.

    With a mask: the eroded mask on a regular pixel grid (a front covers up to 10^5 pixels,
    of which the plane fit uses a few thousand, so the others are never gathered). Without
    one: ``segment/detection_points.object_points``, the front in its box.
    """
    height, width = point_map.shape[:2]
    if detection.mask is None or detection.mask.shape != (height, width):
        return object_points(point_map, detection, config)
    pixels = box_pixels(detection.box, height, width)
    if isinstance(pixels, SkipReason):
        return np.empty((0, 3), np.float32), pixels
    c0, r0, c1, r1 = pixels
    region: np.ndarray = detection.mask[r0:r1, c0:c1].view(np.uint8)
    if config.mask_erosion_px > 0:
        size = 2 * config.mask_erosion_px + 1
        region = cv2.erode(region, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size)))
    stride = max(int(np.sqrt(np.count_nonzero(region) / max_points)), 1)
    points = point_map[r0:r1:stride, c0:c1:stride][region[::stride, ::stride].astype(bool)]
    points = points[np.isfinite(points[:, 2])]
    if len(points) < config.min_points:
        return np.empty((0, 3), np.float32), SkipReason.TOO_FEW_POINTS
    return points, None


def _area(box: np.ndarray) -> float:
    return float(max(box[2] - box[0], 0.0) * max(box[3] - box[1], 0.0))


def box_overlap(inner: np.ndarray, outer: np.ndarray) -> float:
    """Share of ``inner``'s box area that lies inside ``outer``'s (0 for an empty box)."""
    corner_low, corner_high = np.maximum(inner[:2], outer[:2]), np.minimum(inner[2:], outer[2:])
    common = float(np.prod(np.clip(corner_high - corner_low, 0.0, None)))
    area = _area(inner)
    return common / area if area > 0 else 0.0


def front_extent(detection: Detection) -> np.ndarray:
    """(4,) the detection's box grown to hold its mask: a detector's box and mask disagree by a
    few pixels, and a handle by the front's edge (a door's bar 3.5 cm from it) lies outside a
    box that is too small."""
    if detection.mask is None:
        return detection.box
    x, y, w, h = cv2.boundingRect(detection.mask.view(np.uint8))
    if w == 0 or h == 0:
        return detection.box
    return np.concatenate([np.minimum(detection.box[:2], [x, y]), np.maximum(detection.box[2:], [x + w, y + h])])


def assign_handles(detections: list[Detection], min_overlap: float = 0.5) -> dict[int, list[int]]:
    """Front detection index -> its handle detection indices, best contained first.

    A handle joins the front whose extent (:func:`front_extent`: its box and mask) holds at
    least ``min_overlap`` of the handle's box, the most of it (ties: the smaller front); a
    handle no front holds is left out.
    """
    fronts = [i for i, d in enumerate(detections) if d.label in FRONT_KINDS]
    extents = {f: front_extent(detections[f]) for f in fronts}
    handles: dict[int, list[tuple[float, int]]] = {i: [] for i in fronts}
    for h, handle in enumerate(detections):
        if handle.label != HANDLE_LABEL or not fronts:
            continue
        overlaps = [(box_overlap(handle.box, extents[f]), -_area(extents[f]), f) for f in fronts]
        share, _, best = max(overlaps)
        if share >= min_overlap:
            handles[best].append((share, h))
    return {f: [h for _, h in sorted(found, key=lambda item: (-item[0], item[1]))] for f, found in handles.items()}



def _grow_rectangle(free: np.ndarray, start: list[int], min_free: float) -> list[int]:
    """[c0, r0, c1, r1] grown from ``start`` one line at a time on each side while the new
    line, over the current span, is at least ``min_free`` free (a front's cells)."""
    c0, r0, c1, r1 = start
    rows, cols = free.shape
    grown = True
    while grown:
        grown = False
        if c0 > 0 and free[r0:r1, c0 - 1].mean() >= min_free:
            c0, grown = c0 - 1, True
        if c1 < cols and free[r0:r1, c1].mean() >= min_free:
            c1, grown = c1 + 1, True
        if r0 > 0 and free[r0 - 1, c0:c1].mean() >= min_free:
            r0, grown = r0 - 1, True
        if r1 < rows and free[r1, c0:c1].mean() >= min_free:
            r1, grown = r1 + 1, True
    return [c0, r0, c1, r1]


def recover_front_mask(point_map: np.ndarray, handle_box: np.ndarray, taken: np.ndarray, K: np.ndarray,
                       up_camera: np.ndarray, rng: np.random.Generator, distance_at_1m_m: float = 0.004,
                       ring_px: int = 8, cell_m: float = 0.005, extent_m: float = 1.2,
                       min_free: float = 0.5, plane_hint: np.ndarray | None = None,
                       hint_m: float = 0.03) -> np.ndarray | None:
    """(H, W) bool mask of the front a handle sits on, from depth alone, or None.

    For a handle no front detection holds (the detector missed its front). The front's plane
    is the RANSAC plane of a ring of pixels around the handle's box. Its free pixels are those
    on that plane (``distance_at_1m_m``, depth-scaled as ``core/planes.plane_tolerance``) that
    are not the farther side of a depth step and not ``taken`` by another front's mask. A
    2-4 mm gap between flush fronts is too narrow for depth to separate them pixel by pixel,
    but a front is a rectangle: the free mask is warped onto the plane (a ``cell_m`` grid, the
    world's up as its vertical) and a rectangle is grown from the handle, a line at a time,
    while each new line is at least ``min_free`` free; it stops at a neighbour's mask, the
    carcass or the background behind an edge, and the image border. The mask is that
    rectangle's free pixels.

    Args:
        point_map: (H, W, 3) organised camera-frame points (NaN without depth).
        handle_box: (4,) the handle's box, pixels.
        taken: (H, W) bool pixels of other fronts.
        K: (3, 3) the camera matrix.
        up_camera: (3,) the world's up in the camera frame.
        rng: draws the RANSAC samples.
        distance_at_1m_m: a pixel lies on the plane within this distance at 1 m.
        ring_px: the ring's width around the handle's box.
        cell_m: the plane grid's cell.
        extent_m: the grid reaches this far from the handle each way (the largest front).
        min_free: share of a line's cells that must be free for the rectangle to take it.
        plane_hint: (4,) a plane (unit normal, offset) the front is known to lie near (a
            detected neighbour's, for a handle seen in depth): only ring points within
            ``hint_m`` of it seed the fit, so a carcass side seen past the front's edge beside a
            knob cannot take the ring.
        hint_m: see ``plane_hint``.
    """
    height, width = point_map.shape[:2]
    pixels = box_pixels(handle_box, height, width)
    if isinstance(pixels, SkipReason):
        return None
    c0, r0, c1, r1 = pixels
    ring = np.zeros((height, width), bool)
    ring[max(r0 - ring_px, 0):r1 + ring_px, max(c0 - ring_px, 0):c1 + ring_px] = True
    ring[max(r0 - 2, 0):r1 + 2, max(c0 - 2, 0):c1 + 2] = False
    z = point_map[..., 2]
    seed = point_map[ring & ~taken & np.isfinite(z)]
    if plane_hint is not None:
        seed = seed[np.abs(seed @ plane_hint[:3] + plane_hint[3]) <= hint_m]
    if len(seed) < 16:
        return None
    plane = fit_plane_ransac(seed, 0.006, 64, rng, 0.4)
    if plane is None:
        return None
    with np.errstate(invalid="ignore"):  # NaN pixels compare False
        free = np.abs(point_map @ plane[:3] + plane[3]) <= plane_tolerance(z, distance_at_1m_m)
    free &= ~taken & ~far_side_of_depth_steps(z, 0.01, 2)
    # The plane's grid: origin where the handle box's center ray meets the plane, axes right and up.
    normal = plane[:3]
    up = up_camera - (up_camera @ normal) * normal
    up /= np.linalg.norm(up)
    right = np.cross(up, normal)
    ray = np.linalg.solve(K, [(c0 + c1) / 2 - 0.5, (r0 + r1) / 2 - 0.5, 1.0])
    origin = ray * (-plane[3] / (normal @ ray))
    cells = int(round(extent_m / cell_m))
    # Grid cell (i, j) -> plane point origin + (i - cells) cell right - (j - cells) cell up -> pixel.
    grid_to_plane = np.array([[cell_m, 0.0, -cells * cell_m], [0.0, -cell_m, cells * cell_m], [0.0, 0.0, 1.0]])
    H = K @ np.column_stack([right, up, origin]) @ grid_to_plane
    grid = cv2.warpPerspective(free.view(np.uint8), H, (2 * cells + 1, 2 * cells + 1),
                               flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP).astype(bool)
    corners = np.array([[c0 - 0.5, r0 - 0.5, 1], [c1 - 0.5, r0 - 0.5, 1], [c1 - 0.5, r1 - 0.5, 1],
                        [c0 - 0.5, r1 - 0.5, 1]]) @ np.linalg.inv(H).T
    corners = corners[:, :2] / corners[:, 2:]
    margin = int(np.ceil(0.02 / cell_m))  # the handle's own cells stand out of the plane
    low, high = np.floor(corners.min(axis=0)) - margin, np.ceil(corners.max(axis=0)) + margin
    start = np.clip(np.concatenate([low, high]), 0, 2 * cells + 1).astype(int).tolist()
    g0, h0, g1, h1 = _grow_rectangle(grid, start, min_free)
    polygon = np.array([[g0, h0, 1], [g1, h0, 1], [g1, h1, 1], [g0, h1, 1]], float) - [0.5, 0.5, 0]
    projected = polygon @ H.T
    outline = np.rint(projected[:, :2] / projected[:, 2:]).astype(np.int32)
    region = np.zeros((height, width), np.uint8)
    cv2.fillPoly(region, [outline], 1)
    mask = region.view(bool) & free
    return mask if np.count_nonzero(mask) >= 16 else None


def proud_blobs(point_map: np.ndarray, plane_point: np.ndarray, plane_normal: np.ndarray,
                protrusion_m: tuple[float, float], taken: np.ndarray, fx: float, min_pixels: int,
                size_m: tuple[float, float] = (0.02, 0.35), max_width_m: float = 0.06, ring_px: int = 6,
                flush_m: float = 0.01) -> list[np.ndarray]:
    """Boxes (x0, y0, x1, y1) of handle-like blobs standing out of a plane outside ``taken``.

    The plane is a detected front's; a front beside it that the detector missed (and its
    handle with it) is mostly flush with it, its bar or knob ``protrusion_m`` in front. A blob
    is a connected set of such pixels of at least ``min_pixels``, its longer side in
    ``size_m`` and its shorter at most ``max_width_m`` at its depth, and at least half of a
    ``ring_px`` ring around its box within ``flush_m`` of the plane (a handle on a flush face,
    not a fragment of the floor or of a wall crossing the band).

    Args:
        point_map: (H, W, 3) organised camera-frame points.
        plane_point, plane_normal: (3,) the plane, its unit normal toward the camera.
        protrusion_m: (min, max) height in front of the plane.
        taken: (H, W) bool pixels left out (detected fronts and handles).
        fx: the focal length in pixels (sizes from pixels at the blob's depth).
        min_pixels: a smaller blob is noise.
        size_m, max_width_m: a handle's longer side range and its largest width.
        ring_px, flush_m: the ring around a blob and the distance from the plane it counts as flush.
    """
    with np.errstate(invalid="ignore"):  # NaN pixels compare False
        height = (point_map - plane_point.astype(np.float32)) @ plane_normal.astype(np.float32)
        band = (height >= protrusion_m[0]) & (height <= protrusion_m[1]) & ~taken
    count, labels, stats, _ = cv2.connectedComponentsWithStats(band.view(np.uint8), connectivity=8)
    boxes = []
    for label in np.flatnonzero(stats[1:, cv2.CC_STAT_AREA] >= min_pixels) + 1:  # a few blobs, not pixels
        x, y, w, h = stats[label, :4]
        depth = float(np.nanmedian(point_map[y:y + h, x:x + w, 2][labels[y:y + h, x:x + w] == label]))
        long_m, short_m = max(w, h) * depth / fx, min(w, h) * depth / fx
        if not (size_m[0] <= long_m <= size_m[1] and short_m <= max_width_m):
            continue
        if _on_a_flush_face(height, x, y, w, h, ring_px, flush_m):
            boxes.append(np.array([x, y, x + w, y + h], dtype=np.float64))
    return boxes


def _on_a_flush_face(height: np.ndarray, x: int, y: int, w: int, h: int, ring_px: int, flush_m: float) -> bool:
    """Whether most of a ``ring_px`` ring around the box (x, y, w, h) lies within ``flush_m`` of
    the plane (``height``: each pixel's distance from it): a handle sits on a face flush with
    the plane; a fragment of the floor or a wall crossing the plane does not."""
    rows, cols = height.shape
    y0, x0 = max(y - ring_px, 0), max(x - ring_px, 0)
    around = height[y0:min(y + h + ring_px, rows), x0:min(x + w + ring_px, cols)].copy()
    around[y - y0:y - y0 + h, x - x0:x - x0 + w] = np.nan
    with np.errstate(invalid="ignore"):
        flush = np.count_nonzero(np.abs(around) <= flush_m)
    return bool(flush >= 0.5 * np.count_nonzero(np.isfinite(around)))


def dark_blobs(color: np.ndarray, point_map: np.ndarray, plane_point: np.ndarray, plane_normal: np.ndarray,
               taken: np.ndarray, intrinsics: CameraIntrinsics, dark_ratio: float, min_pixels: int,
               size_m: tuple[float, float] = (0.04, 0.35), max_width_m: float = 0.05, window_px: int = 31,
               ring_px: int = 6, flush_m: float = 0.01) -> list[np.ndarray]:
    """Boxes (x0, y0, x1, y1) of grip-like blobs, dark on a plane's face, outside ``taken``.

    The grip counterpart of :func:`proud_blobs` (a front missed with its recessed grip): a
    pixel is dark at most ``dark_ratio`` of its surround's mean luma (a ``window_px`` box) and
    lies within ``flush_m`` of the plane or has no depth (dark surfaces lose it). A blob is a
    connected set of at least ``min_pixels`` such pixels, a slot: the longer side of its
    minimal-area rectangle in ``size_m``, the shorter at most ``max_width_m`` and half the
    longer, and most of a ``ring_px`` ring around it on the plane.

    Args:
        color: (H, W, 3) uint8 RGB registered to the depth.
        point_map: (H, W, 3) organised camera-frame points.
        plane_point, plane_normal: (3,) the plane, its unit normal toward the camera.
        taken: (H, W) bool pixels left out (detected fronts).
        intrinsics: the camera (sizes at the blob's depth on the plane).
        dark_ratio, min_pixels, size_m, max_width_m, window_px, ring_px, flush_m: see above.
    """
    luma = cv2.cvtColor(color, cv2.COLOR_RGB2GRAY)
    surround = cv2.blur(luma, (window_px, window_px))
    with np.errstate(invalid="ignore"):  # NaN pixels compare False
        height = (point_map - plane_point.astype(np.float32)) @ plane_normal.astype(np.float32)
        near = (np.abs(height) <= flush_m) | np.isnan(height)
    dark = (luma.astype(np.float32) <= dark_ratio * surround) & near & ~taken
    count, labels, stats, _ = cv2.connectedComponentsWithStats(dark.view(np.uint8), connectivity=8)
    boxes = []
    for label in np.flatnonzero(stats[1:, cv2.CC_STAT_AREA] >= min_pixels) + 1:  # a few blobs, not pixels
        x, y, w, h = stats[label, :4]
        rows, cols = np.nonzero(labels[y:y + h, x:x + w] == label)
        sides = cv2.minAreaRect(np.column_stack([cols, rows]).astype(np.float32))[1]
        long_px, short_px = max(sides), min(sides)
        # Its depth on the plane: the ray through its center (its own pixels may have none).
        ray = np.array([(x + w / 2 - 0.5 - intrinsics.cx) / intrinsics.fx,
                        (y + h / 2 - 0.5 - intrinsics.cy) / intrinsics.fy, 1.0])
        depth = float(plane_point @ plane_normal / (ray @ plane_normal))
        long_m, short_m = (long_px + 1) * depth / intrinsics.fx, (short_px + 1) * depth / intrinsics.fx
        if (size_m[0] <= long_m <= size_m[1] and short_m <= min(max_width_m, long_m / 2)
                and _on_a_flush_face(height, x, y, w, h, ring_px, flush_m)):
            boxes.append(np.array([x, y, x + w, y + h], dtype=np.float64))
    return boxes


def handle_blob(candidates: np.ndarray, metres_per_px: float, min_pixels: int,
                size_m: tuple[float, float] = (0.015, 0.35), max_width_m: float = 0.06, close_px: int = 1,
                accept: Callable[[np.ndarray], bool] | None = None) -> np.ndarray | None:
    """(h, w) bool: the largest connected blob of ``candidates`` with a handle's size, or None.

    The candidates (a front's pixels that stand out of it, or a grip's dark pixels) are closed
    by ``close_px`` first: depth dropouts along a bar's edges split its pixels into fragments,
    and the largest fragment alone puts the handle off its middle. A blob counts with at least
    ``min_pixels``, the longer side of its minimal-area rectangle in ``size_m`` and the shorter
    at most ``max_width_m`` (``metres_per_px`` at the front's depth): a single noisy pixel or
    a speck is no handle; ``accept`` (given the blob's mask) may refuse it further.
    """
    mask: np.ndarray = candidates.view(np.uint8)
    if close_px > 0:
        size = 2 * close_px + 1
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_RECT, (size, size)))
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    for label in 1 + np.argsort(-stats[1:, cv2.CC_STAT_AREA]):  # largest first; a few blobs, not pixels
        if stats[label, cv2.CC_STAT_AREA] < min_pixels:
            break
        x, y, w, h = stats[label, :4]
        if np.hypot(w, h) * metres_per_px < size_m[0]:
            continue  # even its box's diagonal is too short (most noise specks: no pixel work)
        local = labels[y:y + h, x:x + w] == label
        rows, cols = np.nonzero(local)
        # Its sides along and across itself: a bar seen at an angle runs diagonally in the image.
        sides = cv2.minAreaRect(np.column_stack([cols, rows]).astype(np.float32))[1]
        long_m, short_m = (max(sides) + 1.0) * metres_per_px, (min(sides) + 1.0) * metres_per_px  # to pixel edges
        if size_m[0] <= long_m <= size_m[1] and short_m <= max_width_m:
            blob = np.zeros(labels.shape, bool)
            blob[y:y + h, x:x + w] = local
            if accept is None or accept(blob):
                return blob
    return None
