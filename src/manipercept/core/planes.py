"""Support planes and depth steps on organized point maps, shared by detect/ and segment/.

A plane is a (4,) array ``n . p + d = 0`` in the camera frame with the unit normal ``n``
toward the camera (``d > 0``). Tolerances grow with depth squared, as a depth camera's
axial noise does; they are given at 1 m.
"""

from __future__ import annotations

import numba
import numpy as np

MIN_PLANE_DISTANCE_M = 0.004
"""Inlier distances never drop below this, however near the surface."""


@numba.vectorize(["float32(float32, float64)", "float64(float64, float64)"], cache=True)
def plane_tolerance(z, at_1m_m):  # a ufunc: numba kernels call it per pixel
    """Inlier distance (metres) at depths ``z``: ``at_1m_m`` x depth squared, at least 4 mm (NaN without depth)."""
    tolerance = at_1m_m * z * z
    return tolerance if tolerance >= MIN_PLANE_DISTANCE_M or tolerance != tolerance else MIN_PLANE_DISTANCE_M


def toward_camera(plane: np.ndarray) -> np.ndarray:
    """The plane with a unit normal on the camera's side (n . 0 + d > 0)."""
    plane = np.asarray(plane, dtype=np.float64) / np.linalg.norm(plane[:3])
    return -plane if plane[3] < 0 else plane


def fit_plane_open3d(points: np.ndarray, distance_at_1m_m: float, iterations: int, seed: int,
                     min_inlier_fraction: float) -> np.ndarray | None:
    """RANSAC plane by Open3D's ``segment_plane`` (seeded), or None when none dominates.

    The inlier distance is the one at the points' median depth. Open3D runs its hypotheses on
    several threads, so the chosen plane can differ between runs.

    Args:
        points: (N, 3) camera-frame points.
        distance_at_1m_m: inlier distance at 1 m (:func:`plane_tolerance`).
        iterations: hypotheses.
        seed: Open3D's global random seed.
        min_inlier_fraction: the best plane must hold this share of the points.
    """
    if len(points) < 3:
        return None
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
    o3d.utility.random.seed(seed)
    distance = float(plane_tolerance(np.median(points[:, 2]), distance_at_1m_m))
    plane, inliers = cloud.segment_plane(distance, 3, iterations)
    if len(inliers) < max(min_inlier_fraction * len(points), 3):
        return None
    return toward_camera(plane)


def fit_plane_ransac(points: np.ndarray, distance_at_1m_m: float, iterations: int, rng: np.random.Generator,
                     min_inlier_fraction: float) -> np.ndarray | None:
    """RANSAC plane in numpy, reproducible from ``rng``, or None when none dominates.

    Every hypothesis (three points drawn with replacement) is scored at once on all ``points`` with each
    point's own depth-scaled tolerance; the best is refined by least squares (SVD) on its
    inliers. Pass a subsample: the cost is ``iterations x len(points)``.

    Args:
        points: (N, 3) camera-frame points.
        distance_at_1m_m: inlier distance at 1 m (:func:`plane_tolerance`).
        iterations: hypotheses.
        rng: the draws of the hypotheses.
        min_inlier_fraction: the best plane must hold this share of the points.
    """
    if len(points) < 3:
        return None
    points = points.astype(np.float64)
    triples = points[rng.integers(0, len(points), (iterations, 3))]  # repeated points: no plane, scored 0
    normals = np.cross(triples[:, 1] - triples[:, 0], triples[:, 2] - triples[:, 0])
    length = np.linalg.norm(normals, axis=1)
    normals /= np.where(length > 0, length, 1.0)[:, None]
    offsets = -np.einsum("ij,ij->i", normals, triples[:, 0])
    tolerance = plane_tolerance(points[:, 2], distance_at_1m_m)
    inlier_counts = (np.abs(points @ normals.T + offsets) <= tolerance[:, None]).sum(axis=0)
    inlier_counts[length == 0] = 0  # collinear or repeated points
    best = int(np.argmax(inlier_counts))
    if inlier_counts[best] < max(min_inlier_fraction * len(points), 3):
        return None
    inliers = points[np.abs(points @ normals[best] + offsets[best]) <= tolerance]
    center = inliers.mean(axis=0)
    normal = np.linalg.svd(inliers - center, full_matrices=False)[2][2]
    return toward_camera(np.append(normal, -normal @ center))


def far_side_of_depth_steps(z: np.ndarray, step_at_1m_m: float, power: int) -> np.ndarray:
    """(H, W) bool: pixels that are the farther side of a depth step with a 4-neighbour.

    A step is a depth difference above ``step_at_1m_m * near**power`` (``near`` the nearer
    depth of the pair): power 1 for a step relative to depth, 2 for one that grows as a depth
    camera's noise does. The farther side is dropped, which also drops flying pixels.
    """
    far = np.zeros(z.shape, dtype=bool)
    for axis in (0, 1):
        a = z[:-1, :] if axis == 0 else z[:, :-1]
        b = z[1:, :] if axis == 0 else z[:, 1:]
        with np.errstate(invalid="ignore"):
            jump = np.abs(a - b) > step_at_1m_m * np.fmin(a, b) ** power
        a_far, b_far = jump & (a > b), jump & (b > a)
        if axis == 0:
            far[:-1, :] |= a_far
            far[1:, :] |= b_far
        else:
            far[:, :-1] |= a_far
            far[:, 1:] |= b_far
    return far
