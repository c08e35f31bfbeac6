"""Normals, curvature and region growing on an unorganised cloud (seed 004, Algorithm 1, steps 1-3).

The laser scan of a bin is a 2.5-D cloud without image structure, so neighbourhoods are the
k nearest points: SciPy's KD-tree, one thread (22k points, k = 16: ~50 ms, as fast as
Open3D's tensor k-NN search; a numba voxel-grid search we tried took 95-210 ms). Each
point's normal and curvature come from the PCA of its neighbourhood: the normal is the
eigenvector of the smallest eigenvalue and the curvature its share of the eigenvalue sum
(Rusu's surface variation, 0 on a plane, 1/3 for isotropic scatter). Normals are turned
toward the sensor, so neighbouring normals compare by their signed angle.

Region growing follows Rusu's thesis [14] as PCL implements it: seeds in order of rising
curvature; a neighbour within ``max_neighbour_distance`` whose normal is within
``max_normal_angle`` of the current point's joins the region, and keeps the growth going
only if its own curvature is below ``max_seed_curvature``. Points on the rim between a
pellet's top and side, or in the crease between two pellets, have high curvature and stop
the growth, so the two faces become two patches.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

import numba
import numpy as np
from scipy.spatial import cKDTree

from manipercept.core.config import Range


@dataclass(frozen=True)
class RegionGrowingConfig:
    """Attributes:
    normal_neighbours: k of the PCA neighbourhood (the point itself included).
    max_neighbour_distance: metres; farther neighbours are not grown into (gaps split patches).
    max_normal_angle: radians between the normals of neighbouring points of one patch.
    max_seed_curvature: surface variation above which a point joins a patch but grows no further.
    min_patch_points: smaller patches are dropped.
    """

    normal_neighbours: Annotated[int, Range(3, 1000)] = 16
    max_neighbour_distance: Annotated[float, Range(0.0, 1.0)] = 0.0018
    max_normal_angle: Annotated[float, Range(0.0, 3.1416)] = float(np.radians(12.0))
    max_seed_curvature: Annotated[float, Range(0.0, 1.0)] = 0.04
    min_patch_points: Annotated[int, Range(1, 10**7)] = 25


@dataclass(frozen=True)
class SurfaceNormals:
    """Per-point differential geometry of a cloud.

    Attributes:
        normals: (N, 3) unit normals in the cloud's frame, turned toward the sensor.
        curvature: (N,) surface variation lambda_min / (lambda_0 + lambda_1 + lambda_2).
        neighbours: (N, k) int32 indices of the k nearest points, the point itself first.
        distances: (N, k) metres to those neighbours.
    """

    normals: np.ndarray
    curvature: np.ndarray
    neighbours: np.ndarray
    distances: np.ndarray


def estimate_normals(points: np.ndarray, neighbours: int = 16,
                     toward: np.ndarray = np.array([0.0, 0.0, 1.0])) -> SurfaceNormals:
    """Normals and curvature from the PCA of each point's k nearest neighbours.

    Args:
        points: (N, 3) points, N >= ``neighbours``.
        neighbours: k, the point itself included.
        toward: (3,) direction toward the sensor in the points' frame: normals get a
            non-negative component along it (a top-down scanner: world +z).

    Returns:
        The normals, curvature and the neighbourhood graph (reused by region growing).
    """
    points = np.ascontiguousarray(points, dtype=np.float64)
    distances, indices = cKDTree(points).query(points, neighbours, workers=1)
    indices = np.ascontiguousarray(indices, dtype=np.int32)
    normals, curvature = _pca_normals(points, indices, np.asarray(toward, dtype=np.float64))
    return SurfaceNormals(normals, curvature, indices, distances)


def grow_regions(surface: SurfaceNormals, config: RegionGrowingConfig = RegionGrowingConfig()) -> list[np.ndarray]:
    """Splits the cloud into smooth patches.

    Args:
        surface: normals, curvature and neighbourhoods of the cloud.
        config: growth thresholds.

    Returns:
        One int64 array of point indices per patch of at least ``min_patch_points`` points,
        in the order their seeds were taken (smoothest seed first). Points of no patch are
        in none.
    """
    order = np.argsort(surface.curvature, kind="stable")
    labels = np.full(len(surface.curvature), -1, dtype=np.int64)
    count = _grow(surface.neighbours, surface.distances, surface.normals, surface.curvature, order,
                  config.max_neighbour_distance, np.cos(config.max_normal_angle), config.max_seed_curvature, labels)
    sizes = np.bincount(labels[labels >= 0], minlength=count)
    by_label = np.argsort(labels, kind="stable")[np.count_nonzero(labels < 0):]
    patches = np.split(by_label, np.cumsum(sizes)[:-1]) if count else []
    return [patch for patch in patches if len(patch) >= config.min_patch_points]


@numba.njit(cache=True)
def _pca_normals(points: np.ndarray, neighbours: np.ndarray, toward: np.ndarray):
    """Closed-form smallest eigenpair of each 3x3 neighbourhood covariance.

    The trigonometric eigenvalues of a symmetric 3x3 matrix and a cross product for the
    eigenvector cost ~0.2 us a point; a LAPACK ``eigh`` per point in numba ~1.7 us, numpy's
    batched ``eigh`` on (N, 3, 3) ~2.7 us (15-22k points, k = 16, one core).
    """
    n, k = neighbours.shape
    normals = np.empty((n, 3))
    curvature = np.empty(n)
    for i in range(n):
        mx = my = mz = 0.0
        for b in range(k):
            j = neighbours[i, b]
            mx += points[j, 0]
            my += points[j, 1]
            mz += points[j, 2]
        mx /= k
        my /= k
        mz /= k
        xx = xy = xz = yy = yz = zz = 0.0
        for b in range(k):
            j = neighbours[i, b]
            dx, dy, dz = points[j, 0] - mx, points[j, 1] - my, points[j, 2] - mz
            xx += dx * dx
            xy += dx * dy
            xz += dx * dz
            yy += dy * dy
            yz += dy * dz
            zz += dz * dz
        trace = xx + yy + zz
        smallest = _smallest_eigenvalue(xx, xy, xz, yy, yz, zz)
        nx, ny, nz = _null_vector(xx - smallest, xy, xz, yy - smallest, yz, zz - smallest)
        if nx * toward[0] + ny * toward[1] + nz * toward[2] < 0.0:
            nx, ny, nz = -nx, -ny, -nz
        normals[i, 0], normals[i, 1], normals[i, 2] = nx, ny, nz
        curvature[i] = smallest / trace if trace > 0.0 else 0.0
    return normals, curvature


@numba.njit(cache=True)
def _smallest_eigenvalue(xx: float, xy: float, xz: float, yy: float, yz: float, zz: float) -> float:
    """Smallest eigenvalue of a symmetric 3x3 matrix (Smith's trigonometric solution)."""
    off = xy * xy + xz * xz + yz * yz
    q = (xx + yy + zz) / 3.0
    p2 = (xx - q) ** 2 + (yy - q) ** 2 + (zz - q) ** 2 + 2.0 * off
    if p2 <= 1e-300:
        return q
    p = np.sqrt(p2 / 6.0)
    a, b, c = (xx - q) / p, (yy - q) / p, (zz - q) / p
    d, e, f = xy / p, xz / p, yz / p
    half_det = 0.5 * (a * (b * c - f * f) - d * (d * c - f * e) + e * (d * f - b * e))
    phi = np.arccos(min(1.0, max(-1.0, half_det))) / 3.0
    return q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)


@numba.njit(cache=True)
def _null_vector(xx: float, xy: float, xz: float, yy: float, yz: float, zz: float):
    """Unit vector most orthogonal to the rows of a (near-)singular symmetric matrix.

    The largest of the three row cross products is the best conditioned; a matrix of rank
    below 2 (all points on a line or in one spot) gives +z, which the curvature flags.
    """
    ax, ay, az = xy * yz - xz * yy, xz * xy - xx * yz, xx * yy - xy * xy  # row 0 x row 1
    bx, by, bz = xy * zz - xz * yz, xz * xz - xx * zz, xx * yz - xy * xz  # row 0 x row 2
    cx, cy, cz = yy * zz - yz * yz, yz * xz - xy * zz, xy * yz - yy * xz  # row 1 x row 2
    na, nb, nc = ax * ax + ay * ay + az * az, bx * bx + by * by + bz * bz, cx * cx + cy * cy + cz * cz
    if na >= nb and na >= nc and na > 0.0:
        s = 1.0 / np.sqrt(na)
        return ax * s, ay * s, az * s
    if nb >= nc and nb > 0.0:
        s = 1.0 / np.sqrt(nb)
        return bx * s, by * s, bz * s
    if nc > 0.0:
        s = 1.0 / np.sqrt(nc)
        return cx * s, cy * s, cz * s
    return 0.0, 0.0, 1.0


@numba.njit(cache=True)
def _grow(neighbours: np.ndarray, distances: np.ndarray, normals: np.ndarray, curvature: np.ndarray,
          order: np.ndarray, max_distance: float, min_cos: float, max_seed_curvature: float,
          labels: np.ndarray) -> int:
    """Labels points in place with their patch number; returns the number of patches."""
    n, k = neighbours.shape
    stack = np.empty(n, dtype=np.int64)
    count = 0
    for seed in order:
        if labels[seed] >= 0:
            continue
        if curvature[seed] > max_seed_curvature:
            break  # seeds come in rising curvature: no smooth seed is left
        labels[seed] = count
        stack[0] = seed
        top = 1
        while top > 0:
            top -= 1
            i = stack[top]
            for b in range(1, k):
                j = neighbours[i, b]
                if labels[j] >= 0 or distances[i, b] > max_distance:
                    continue
                cosine = normals[i, 0] * normals[j, 0] + normals[i, 1] * normals[j, 1] + normals[i, 2] * normals[j, 2]
                if cosine < min_cos:
                    continue
                labels[j] = count
                if curvature[j] <= max_seed_curvature:
                    stack[top] = j
                    top += 1
        count += 1
    return count
