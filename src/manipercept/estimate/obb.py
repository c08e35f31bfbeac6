"""Minimal-volume oriented bounding box, written here because Open3D's is too slow for per-frame use.

Open3D's ``get_minimal_oriented_bounding_box`` takes 8-25 ms for one object of a 640x480
frame (measured: ``manipercept bench obb``), a budget a whole frame must fit in. We search
boxes with one face flush with a convex-hull facet, finding the best in-plane rotation per
facet with rotating calipers over the projected hull (numba), 2-4x faster than Open3D with
a volume within 2 % of its box (tested); neither is the exact O'Rourke minimum.
"""

from __future__ import annotations

import numba
import numpy as np
from scipy.spatial import ConvexHull, QhullError

from manipercept.core.records import OrientedBox

FLAT_RATIO = 1e-3  # smallest/largest PCA spread below this: a flat patch, no 3-D hull


@numba.njit(cache=True)
def _hull_2d(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Indices of the 2-D convex hull, counter-clockwise (Andrew's monotone chain)."""
    by_y = np.argsort(y, kind="mergesort")
    order = by_y[np.argsort(x[by_y], kind="mergesort")]  # lexicographic (x, y), stable
    n = len(order)
    hull = np.empty(2 * n, dtype=np.int64)
    k = 0
    for step in range(2 * n):  # lower chain left to right, then upper chain right to left
        if step == n:
            lower_end = k
        i = order[step] if step < n else order[2 * n - 1 - step]
        start = 0 if step < n else lower_end - 1
        while k >= start + 2:
            a, b = hull[k - 2], hull[k - 1]
            if (x[b] - x[a]) * (y[i] - y[a]) - (y[b] - y[a]) * (x[i] - x[a]) > 0:
                break
            k -= 1
        hull[k] = i
        k += 1
    k -= 1  # the last point closes the loop: it is the first
    return hull[:max(k, 1)]


@numba.njit(cache=True)
def _min_box_on_facets(vertices: np.ndarray, normals: np.ndarray):
    """Smallest box with a face on some hull facet: per facet, rotating calipers in its plane."""
    best = np.inf
    best_axes = np.eye(3)
    best_lo = np.zeros(3)
    best_hi = np.zeros(3)
    count = len(vertices)
    a = np.empty(count)
    b = np.empty(count)
    for f in range(len(normals)):
        nx, ny, nz = normals[f, 0], normals[f, 1], normals[f, 2]
        # u = n x (1,0,0) or n x (0,1,0), whichever is better conditioned; v = n x u
        if abs(nx) < 0.9:
            ux, uy, uz = 0.0, nz, -ny
        else:
            ux, uy, uz = -nz, 0.0, nx
        norm = np.sqrt(ux * ux + uy * uy + uz * uz)
        ux, uy, uz = ux / norm, uy / norm, uz / norm
        vx, vy, vz = ny * uz - nz * uy, nz * ux - nx * uz, nx * uy - ny * ux
        c_lo, c_hi = np.inf, -np.inf
        for i in range(count):
            px, py, pz = vertices[i, 0], vertices[i, 1], vertices[i, 2]
            a[i] = px * ux + py * uy + pz * uz
            b[i] = px * vx + py * vy + pz * vz
            c = px * nx + py * ny + pz * nz
            c_lo = min(c_lo, c)
            c_hi = max(c_hi, c)
        height = c_hi - c_lo
        if height * 0.0 != 0.0:
            continue
        hull = _hull_2d(a, b)
        m = len(hull)
        for e in range(m):
            dx = a[hull[(e + 1) % m]] - a[hull[e]]
            dy = b[hull[(e + 1) % m]] - b[hull[e]]
            length = np.sqrt(dx * dx + dy * dy)
            if length < 1e-12:
                continue
            dx /= length
            dy /= length
            p_lo, p_hi, q_lo, q_hi = np.inf, -np.inf, np.inf, -np.inf
            for j in range(m):
                h = hull[j]
                p = a[h] * dx + b[h] * dy
                q = -a[h] * dy + b[h] * dx
                p_lo, p_hi = min(p_lo, p), max(p_hi, p)
                q_lo, q_hi = min(q_lo, q), max(q_hi, q)
            volume = (p_hi - p_lo) * (q_hi - q_lo) * height
            if volume < best:
                best = volume
                best_axes[0, 0], best_axes[1, 0], best_axes[2, 0] = (dx * ux + dy * vx, dx * uy + dy * vy,
                                                                     dx * uz + dy * vz)
                best_axes[0, 1], best_axes[1, 1], best_axes[2, 1] = (-dy * ux + dx * vx, -dy * uy + dx * vy,
                                                                     -dy * uz + dx * vz)
                best_axes[0, 2], best_axes[1, 2], best_axes[2, 2] = nx, ny, nz
                best_lo[0], best_hi[0] = p_lo, p_hi
                best_lo[1], best_hi[1] = q_lo, q_hi
                best_lo[2], best_hi[2] = c_lo, c_hi
    return best_axes, best_lo, best_hi


def minimal_obb(points: np.ndarray) -> OrientedBox:
    """Minimal-volume oriented bounding box of (N, 3) points, axes right-handed.

    Flat input (a single visible face, common in depth images) has no 3-D hull: it gets the
    minimal rectangle in its PCA plane and zero thickness.
    """
    points = np.asarray(points, dtype=np.float64)
    center = points.mean(axis=0)
    _, singular, pca_axes = np.linalg.svd(points - center, full_matrices=False)
    if len(points) < 4 or singular[2] < FLAT_RATIO * singular[0]:
        return _flat_obb(points - center, pca_axes, center)
    try:
        hull = ConvexHull(points - center)
    except QhullError:
        return _flat_obb(points - center, pca_axes, center)
    vertices = hull.points[hull.vertices]
    axes, lo, hi = _min_box_on_facets(np.ascontiguousarray(vertices), np.ascontiguousarray(hull.equations[:, :3]))
    return OrientedBox(center + axes @ ((lo + hi) / 2), hi - lo, axes)


def _flat_obb(centered: np.ndarray, pca_axes: np.ndarray, center: np.ndarray) -> OrientedBox:
    normal = np.cross(pca_axes[0], pca_axes[1])
    u = pca_axes[0]
    v = np.cross(normal, u)
    a, b, c = centered @ u, centered @ v, centered @ normal
    axes, lo, hi = np.column_stack([u, v, normal]), np.zeros(3), np.zeros(3)
    hull = _hull_2d(a, b)
    best = np.inf
    for e in range(len(hull)):  # rotating calipers in the plane, as in 3-D
        d = np.array([a[hull[(e + 1) % len(hull)]] - a[hull[e]], b[hull[(e + 1) % len(hull)]] - b[hull[e]]])
        if np.linalg.norm(d) < 1e-12:
            continue
        d /= np.linalg.norm(d)
        p, q = a * d[0] + b * d[1], -a * d[1] + b * d[0]
        area = np.ptp(p) * np.ptp(q)
        if area < best:
            best = area
            axes = np.column_stack([d[0] * u + d[1] * v, -d[1] * u + d[0] * v, normal])
            lo, hi = np.array([p.min(), q.min(), c.min()]), np.array([p.max(), q.max(), c.max()])
    return OrientedBox(center + axes @ ((lo + hi) / 2), hi - lo, axes)
