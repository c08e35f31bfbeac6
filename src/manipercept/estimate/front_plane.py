"""A cabinet front's plane and rectangle, and a handle's position on it (seed 002, Section 2.4).

The plane is a RANSAC fit on a subsample of the front's points (``core/planes.py``; Open3D's
``segment_plane`` by default, the faster here, see ``bench kitchen-fronts``), its normal
refined by least squares (PCA) on a subsample of the inliers and turned toward the camera.
The front's outline is the contour of its mask checked against that plane
(pixels off the plane dropped, on-plane pixels just outside added), intersected with the
plane (the back-projection fallback of Section 2.4 applied to every edge pixel, so the
outline does not need depth at the edges, where a depth camera drops it); its rectangle
(center, in-plane axes, sizes) is the outline's minimal-area rectangle, robust to stray
pixels by quantiles.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

import cv2
import numba
import numpy as np

from manipercept.core.camera import CameraIntrinsics
from manipercept.core.config import Range
from manipercept.core.planes import MIN_PLANE_DISTANCE_M, fit_plane_open3d, fit_plane_ransac, plane_tolerance


def cross3(a, b) -> np.ndarray:
    """The cross product of two 3-vectors: written out, ~20x faster than ``np.cross``'s general
    broadcasting (a front's estimation takes eight)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


@dataclass(frozen=True)
class FrontPlaneConfig:
    """Attributes:
    ransac: "open3d" (``segment_plane``: 2-3x faster on a few hundred points, ``bench
        kitchen-fronts``'s ``plane``) or "numpy" (``core/planes.fit_plane_ransac``: the same
        planes on every machine and thread count). Either is refined the same way after.
    sample_points: RANSAC scores its hypotheses on at most this many of the front's points.
    iterations: RANSAC hypotheses.
    distance_at_1m_m: inlier distance at 1 m (grows with depth squared, at least 4 mm).
    min_inlier_fraction: the plane must hold this share of the front's points.
    refine_points: the least-squares refinement uses at most this many inliers.
    outline_quantile: share of outline points allowed outside each edge of the rectangle
        (stray mask pixels, a handle's overhang).
    outline_grow_px: the front's region may reach this far beyond its mask, on the plane
        (a mask a few pixels too small); a flush neighbour beyond a gap too narrow to see can
        add as much.
    outline_distance_at_1m_m: a mask pixel belongs to the front's region within this distance
        of the plane at 1 m (grows with depth squared, at least 4 mm): tighter than the
        RANSAC tolerance, since the carcass around a front is only a panel's thickness
        behind it (20 doors at 0.8-1.6 m, masks -2 to +4 px: hinge axis error at most 7 mm
        here, 28 mm with the RANSAC tolerance and 3 px growth).
    outline_points: the rectangle is fit to about this many of the outline's pixels.
    """

    ransac: Literal["open3d", "numpy"] = "open3d"
    sample_points: Annotated[int, Range(16, 100_000)] = 400
    iterations: Annotated[int, Range(1, 10_000)] = 64
    distance_at_1m_m: Annotated[float, Range(0.0005, 0.1)] = 0.006
    min_inlier_fraction: Annotated[float, Range(0.05, 1.0)] = 0.4
    refine_points: Annotated[int, Range(16, 1_000_000)] = 3000
    outline_quantile: Annotated[float, Range(0.0, 0.2)] = 0.01
    outline_grow_px: Annotated[int, Range(0, 50)] = 2
    outline_distance_at_1m_m: Annotated[float, Range(0.0005, 0.1)] = 0.002
    outline_points: Annotated[int, Range(8, 100_000)] = 400


@dataclass(frozen=True)
class FrontPlane:
    """A front's plane in the camera frame.

    Attributes:
        point: (3,) inlier centroid.
        normal: (3,) unit normal toward the camera.
        inliers: how many of the front's points lie on it (estimated on a subsample).
    """

    point: np.ndarray
    normal: np.ndarray
    inliers: int

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance of (N, 3) points, positive on the camera's side."""
        return (points - self.point) @ self.normal

    def intersect_rays(self, pixels: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
        """(N, 3) points where the rays of (N, 2) pixels meet the plane (rays parallel to it give NaN)."""
        rays = np.column_stack([(pixels[:, 0] - intrinsics.cx) / intrinsics.fx,
                                (pixels[:, 1] - intrinsics.cy) / intrinsics.fy, np.ones(len(pixels))])
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = (self.point @ self.normal) / (rays @ self.normal)
        return rays * np.where(scale > 0, scale, np.nan)[:, None]


@dataclass(frozen=True)
class FrontRectangle:
    """A front's rectangle in its plane, camera frame.

    Attributes:
        center: (3,) on the plane.
        right, up: (3,) unit in-plane axes: ``up`` the one nearer the given up direction,
            ``right = up x normal`` (the viewer's right).
        width, height: full sides along ``right`` and ``up`` in metres.
    """

    center: np.ndarray
    right: np.ndarray
    up: np.ndarray
    width: float
    height: float

    def coordinates(self, points: np.ndarray) -> np.ndarray:
        """(N, 2) in-plane (right, up) coordinates of (N, 3) points from the center."""
        offset = np.asarray(points, dtype=np.float64) - self.center
        return np.column_stack([offset @ self.right, offset @ self.up])


def fit_front_plane(points: np.ndarray, config: FrontPlaneConfig, rng: np.random.Generator) -> FrontPlane | None:
    """The front's plane from its (N, 3) camera-frame points, or None when no plane holds enough of them."""
    sample = points if len(points) <= config.sample_points else points[rng.integers(0, len(points),
                                                                                    config.sample_points)]
    if config.ransac == "open3d":
        plane = fit_plane_open3d(sample, config.distance_at_1m_m, config.iterations, int(rng.integers(2**31)),
                                 config.min_inlier_fraction)
    else:
        plane = fit_plane_ransac(sample, config.distance_at_1m_m, config.iterations, rng, config.min_inlier_fraction)
    if plane is None:
        return None
    # The refinement (and the inlier share) on a subsample: classifying every point of a large
    # front costs more than the whole fit.
    refine = points if len(points) <= config.refine_points else points[
        rng.integers(0, len(points), config.refine_points)]
    on_plane = np.abs(refine @ plane[:3] + plane[3]) <= plane_tolerance(refine[:, 2], config.distance_at_1m_m)
    if on_plane.mean() < config.min_inlier_fraction:
        return None
    refine = refine[on_plane].astype(np.float64)
    center = refine.mean(axis=0)
    offsets = refine - center
    normal = np.linalg.eigh(offsets.T @ offsets)[1][:, 0]  # the 3x3 scatter's: faster than an (N, 3) SVD
    if normal @ center > 0:  # toward the camera at the origin
        normal = -normal
    return FrontPlane(center, normal, round(on_plane.mean() * len(points)))


def front_outline_pixels(point_map: np.ndarray, mask: np.ndarray | None, box: np.ndarray, plane: FrontPlane,
                         config: FrontPlaneConfig) -> np.ndarray:
    """(N, 2) pixels (u, v) of the front's outer contour: its mask checked against its plane.

    A detector's mask is ragged at the front's edge (a few pixels too large or too small), and
    each pixel there is millimetres at the front's edge. So the front's region is the pixels
    of the mask, grown by ``outline_grow_px``, that lie on the plane (within
    ``outline_distance_at_1m_m``); the carcass behind a too large mask and the background
    fall away, holes (the handle, dropouts) do not matter to the outer contour. Without a mask, the on-plane
    pixels of the box. Where fewer than ``min_inlier_fraction`` of the mask's pixels are on
    the plane (little depth), the mask as it is. The largest region's contour pixels are
    pixel centers on its edge (half a pixel inside).

    Returns:
        The contour, or the box's corners when no region is left.
    """
    height, width = point_map.shape[:2]
    grow = config.outline_grow_px
    extent = np.asarray(box, dtype=np.float64)
    if mask is not None:  # a mask may reach beyond its box (a jittered box): the window holds both
        x, y, w, h = cv2.boundingRect(mask.view(np.uint8))
        if w > 0 and h > 0:
            extent = np.array([min(extent[0], x), min(extent[1], y), max(extent[2], x + w), max(extent[3], y + h)])
    c0, r0 = max(int(np.floor(extent[0])) - grow - 1, 0), max(int(np.floor(extent[1])) - grow - 1, 0)
    c1, r1 = min(int(np.ceil(extent[2])) + grow + 1, width), min(int(np.ceil(extent[3])) + grow + 1, height)
    window = point_map[r0:r1, c0:c1]
    if mask is not None:
        allowed: np.ndarray = mask[r0:r1, c0:c1].view(np.uint8)
        if grow > 0:
            allowed = cv2.dilate(allowed, cv2.getStructuringElement(cv2.MORPH_RECT, (2 * grow + 1, 2 * grow + 1)))
    else:
        allowed = np.zeros(window.shape[:2], np.uint8)
        top, left = max(int(np.floor(box[1])) - r0, 0), max(int(np.floor(box[0])) - c0, 0)
        allowed[top:int(np.ceil(box[3])) - r0, left:int(np.ceil(box[2])) - c0] = 1
    region = _on_plane(window, allowed, plane.point, plane.normal, config.outline_distance_at_1m_m)
    if mask is not None and np.count_nonzero(region) < config.min_inlier_fraction * np.count_nonzero(mask):
        region = mask[r0:r1, c0:c1].view(np.uint8)  # too little depth to check the mask by
    contours, _ = cv2.findContours(region, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        x0, y0, x1, y1 = box
        return np.array([[x0 - 0.5, y0 - 0.5], [x1 - 0.5, y0 - 0.5], [x1 - 0.5, y1 - 0.5], [x0 - 0.5, y1 - 0.5]])
    outline = max(contours, key=cv2.contourArea).reshape(-1, 2)
    step = max(len(outline) // config.outline_points, 1)  # the rectangle's quantiles need no more
    return outline[::step].astype(np.float64) + [c0, r0]


@numba.njit(cache=True)
def _on_plane(window: np.ndarray, allowed: np.ndarray, point: np.ndarray, normal: np.ndarray,
              at_1m_m: float) -> np.ndarray:
    """(h, w) uint8: 1 where ``allowed`` and the point lies within the depth-scaled tolerance of
    the plane (0 without depth). Compiled: numpy's version of the same costs ~10x on a large front."""
    region = np.zeros(allowed.shape, np.uint8)
    for r in range(allowed.shape[0]):
        for c in range(allowed.shape[1]):
            z = window[r, c, 2]
            if allowed[r, c] and z == z:
                distance = abs((window[r, c, 0] - point[0]) * normal[0] + (window[r, c, 1] - point[1]) * normal[1]
                               + (z - point[2]) * normal[2])
                if distance <= max(at_1m_m * z * z, MIN_PLANE_DISTANCE_M):
                    region[r, c] = 1
    return region


def front_rectangle(plane: FrontPlane, outline_pixels: np.ndarray, intrinsics: CameraIntrinsics,
                    up_camera: np.ndarray, quantile: float, pad_px: float = 0.5) -> FrontRectangle | None:
    """The front's rectangle: its outline pixels on the plane, their minimal-area rectangle's axes,
    and sides from quantiles along them.

    Args:
        plane: the front's plane.
        outline_pixels: (N, 2) contour pixels (u, v) of the front.
        intrinsics: the camera.
        up_camera: (3,) the world's up (or the image's) in the camera frame: names ``up``.
        quantile: share of outline points allowed beyond each edge.
        pad_px: pixels added outside each edge (contour pixels are pixel centers inside the edge).

    Returns:
        The rectangle, or None when fewer than 3 outline pixels meet the plane in front of the camera.
    """
    points = plane.intersect_rays(outline_pixels, intrinsics)
    points = points[np.isfinite(points[:, 2])]
    if len(points) < 3:
        return None
    normal = plane.normal
    # Any in-plane basis for the 2-D fit; the rectangle's axes replace it.
    first = cross3(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])
    first /= np.linalg.norm(first)
    second = cross3(normal, first)
    flat = (points - plane.point) @ np.column_stack([first, second])
    (_, _), (_, _), angle = cv2.minAreaRect(flat.astype(np.float32))
    a = np.radians(angle)
    axis_a = np.cos(a) * first + np.sin(a) * second
    axis_b = cross3(normal, axis_a)
    up = axis_a if abs(axis_a @ up_camera) >= abs(axis_b @ up_camera) else axis_b
    if up @ up_camera < 0:
        up = -up
    right = cross3(up, normal)
    coords = (points - plane.point) @ np.column_stack([right, up])
    low, high = np.quantile(coords, [quantile, 1.0 - quantile], axis=0)
    # Half a pixel at the outline's depth, on each side.
    pad = pad_px * float(np.median(points[:, 2])) / intrinsics.fx
    low, high = low - pad, high + pad
    middle = (low + high) / 2
    center = plane.point + middle[0] * right + middle[1] * up
    center = center - plane.distance(center[None])[0] * normal
    return FrontRectangle(center, right, up, float(high[0] - low[0]), float(high[1] - low[1]))


@dataclass(frozen=True)
class HandleConfig:
    """Attributes:
    min_protrusion_m: handle points at least this far in front of (or behind, for a recessed
        grip) the front's plane are the handle's; fewer than ``min_points`` and the handle is
        placed at its box center on the plane.
    extent_quantile: share of the handle's points allowed beyond its extent on each side
        (along the bar and across it).
    outer_quantile: a bar's outer surface is this quantile of its points' protrusion (a
        higher one follows the depth noise out).
    min_points: fewer protruding points than this and the handle counts as flat or recessed.
    """

    min_protrusion_m: Annotated[float, Range(0.0, 0.2)] = 0.006
    extent_quantile: Annotated[float, Range(0.0, 0.3)] = 0.02
    outer_quantile: Annotated[float, Range(0.5, 1.0)] = 0.9
    min_points: Annotated[int, Range(1, 100_000)] = 8


@dataclass(frozen=True)
class HandleEstimate:
    """A handle on a front, camera frame.

    Attributes:
        position: (3,) the grasped part's center (a bar's axis midpoint).
        direction: (3,) unit in-plane long direction of the handle (the bar), or the front's
            ``up`` for a round knob.
        elongation: long over short in-plane extent of the handle's points (1 for a knob).
        protrusion: signed distance of the handle's surface from the plane (negative: recessed).
        num_points: points it used.
    """

    position: np.ndarray
    direction: np.ndarray
    elongation: float
    protrusion: float
    num_points: int


def estimate_handle(points: np.ndarray, box: np.ndarray, plane: FrontPlane, rectangle: FrontRectangle,
                    intrinsics: CameraIntrinsics, config: HandleConfig) -> HandleEstimate:
    """The handle's position and long direction from its detection's (N, 3) camera-frame points.

    A bar or knob stands out of the plane: its position is the middle of its in-plane extent,
    its outer surface set back by half the bar's thickness across (a cylinder's axis); a
    recessed grip sits behind the plane (position on the grip's median); a flat
    or unmeasured handle is its box center on the plane.
    """
    height = plane.distance(points) if len(points) else np.empty(0)
    standing = points[height >= config.min_protrusion_m]
    recessed = points[height <= -config.min_protrusion_m]
    if len(standing) >= config.min_points:
        chosen, chosen_height = standing, height[height >= config.min_protrusion_m]
    elif len(recessed) >= config.min_points:
        chosen, chosen_height = recessed, height[height <= -config.min_protrusion_m]
    else:
        center_px = np.array([[(box[0] + box[2]) / 2 - 0.5, (box[1] + box[3]) / 2 - 0.5]])
        position = plane.intersect_rays(center_px, intrinsics)[0]
        return HandleEstimate(position, rectangle.up, 1.0, 0.0, 0)
    return _handle_from(chosen, chosen_height, plane, rectangle, config)


def estimate_grip(pixels: np.ndarray, plane: FrontPlane, rectangle: FrontRectangle, intrinsics: CameraIntrinsics,
                  config: HandleConfig) -> HandleEstimate | None:
    """A grip seen in the image (a groove's dark pixels) from its (N, 2) pixels (column, row):
    their rays meet the front's plane, where the fingers reach into it; the middle of their
    extent, long direction and elongation as for a bar. None when fewer than
    ``config.min_points`` rays meet the plane."""
    points = plane.intersect_rays(np.asarray(pixels, dtype=np.float64), intrinsics)
    points = points[np.isfinite(points[:, 2])]
    if len(points) < config.min_points:
        return None
    return _handle_from(points, np.zeros(len(points)), plane, rectangle, config)


def _handle_from(chosen: np.ndarray, chosen_height: np.ndarray, plane: FrontPlane, rectangle: FrontRectangle,
                 config: HandleConfig) -> HandleEstimate:
    """The handle of its (N, 3) points and their heights over the plane (see :func:`estimate_handle`)."""
    flat = rectangle.coordinates(chosen)
    center_2d = np.median(flat, axis=0)
    long_2d = np.linalg.eigh((flat - center_2d).T @ (flat - center_2d))[1][:, 1]
    axes_2d = np.column_stack([long_2d, [-long_2d[1], long_2d[0]]])
    # Extents by quantiles: the middle of the range, not the median, which follows the
    # point density (ends and caps seen obliquely, posts).
    low, high = np.quantile(flat @ axes_2d, [config.extent_quantile, 1.0 - config.extent_quantile], axis=0)
    extent_long, extent_short = np.maximum(high - low, 1e-6)
    middle = axes_2d @ ((low + high) / 2)
    elongation = float(extent_long / extent_short)
    depth = float(np.median(chosen_height))
    if depth > 0:  # a bar's axis lies half its thickness across behind its outer surface
        outer = float(np.quantile(chosen_height, config.outer_quantile))
        depth = max(outer - extent_short / 2, config.min_protrusion_m / 2)
    direction = long_2d[0] * rectangle.right + long_2d[1] * rectangle.up
    on_plane = rectangle.center + middle[0] * rectangle.right + middle[1] * rectangle.up
    on_plane = on_plane - plane.distance(on_plane[None])[0] * plane.normal
    return HandleEstimate(on_plane + depth * plane.normal, direction / np.linalg.norm(direction), elongation,
                          float(np.median(chosen_height)), len(chosen))
