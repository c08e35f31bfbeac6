"""Centroid and axis of a cylinder (rod, bearing) from the points of its visible side.

A depth camera sees the half of a cylinder that faces it, so the point mean sits in front
of the axis. Pixels sample the visible half uniformly across the image, i.e. uniformly in
the lateral coordinate x = r sin(theta); then the mean depth offset from the axis is
E[sqrt(r^2 - x^2)] = pi r / 4 and the lateral spread is std(x) = r / sqrt(3). Both give the
axis without knowing the radius, at the cost of three 3x3 products per object.

A few Gauss-Newton steps on the distances of the points to the cylinder surface then refine
the axis, its position and the radius (the moment radius assumes the whole visible half).

The principal axis itself is nearly unbiased for a straight cylinder seen by a pinhole
camera: the camera's offset across the axis is the same at every point along it, so every
cross-section shows the same visible arc, sampled alike (3-7e-5 rad off on noiseless 0.3 m
rods, ``tests/test_estimate_cylinder.py``). The surface fit needs the cross-section's
curvature, which a thin rod barely shows: a 5 mm rod seen 3 mm either side of its ridge
bulges 0.9 mm, less than a Kinect-class sensor's 1.2 mm depth noise. Its radius then comes
out low (3.1 mm for 4.4 mm on rail-block seed 2) and trades against the tilt of the axis
toward the camera (2 mrad there). ``axis_source="moments"`` keeps the principal axis and
refines only the axis position and the radius: for long, thin parts (rods); short, thick ones
(bearings) keep the full fit, their principal moment need not run along the axis. The
principal axis is not free of bias on real masks either (rail-block seed 0: 1.3-4.4 mrad per
frame, docs/rail-block.md).

``axis_source="fused"`` combines the two axes by their covariances (each a (3, 3) matrix
across the axis): the surface fit's from its Gauss-Newton normal equations, (J^T J)^-1 times
the inliers' residual variance; the principal axis's from the scatter's eigenvalues,
lambda_j / (n (lambda_1 - lambda_j)) toward eigenvector j (the tilt of a line fitted to n
points spread lambda_j across and lambda_1 along it). A long rod seen over many points pins
its principal axis; a short stub or a frame whose curvature is well seen leans on the fit.

Given the sensor's noise (``core/sensor_noise.py: DepthNoiseModel``), each point's distance
to the surface is weighted by its inverse variance: a depth camera's error is mostly along
the viewing ray and grows with depth, so the far end of a receding rod and the points seen
head-on are noisier along the surface normal than the near end and the points near the
silhouette. ``noise=None`` keeps the equally weighted fit.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numba
import numpy as np

from manipercept.core.records import OrientedBox
from manipercept.core.sensor_noise import DepthNoiseModel

REFINE_POINTS = 400

AxisSource = Literal["surface", "moments", "fused"]
_AXIS_SOURCES: tuple[AxisSource, ...] = ("surface", "moments", "fused")  # index = the code _fit takes


@dataclass(frozen=True)
class CylinderEstimate:
    """Attributes:
    centroid: (3,) point on the axis, midway between the visible ends.
    axis: (3,) unit axis direction (sign arbitrary).
    radius: estimated from the lateral spread of the points.
    length: visible length along the axis.
    box: oriented box (axis first) around the cylinder.
    """

    centroid: np.ndarray
    axis: np.ndarray
    radius: float
    length: float
    box: OrientedBox


def fit_cylinder(points: np.ndarray, viewpoint: np.ndarray | None = None, iterations: int = 6,
                 noise: DepthNoiseModel | None = None, axis_source: AxisSource = "surface") -> CylinderEstimate:
    """Cylinder axis and centroid from (N, 3) visible-side points seen from ``viewpoint``.

    Args:
        points: (N, 3) points of one cylinder, N >= 3.
        viewpoint: (3,) camera center in the points' frame (origin for camera-frame points).
        iterations: Gauss-Newton steps of the surface fit after the moment estimate (0 = none).
        noise: the depth camera's noise; the surface fit weights each point by the inverse
            variance of its distance to the surface (:func:`whiten_by_ray_noise`). None:
            every point weighs the same.
        axis_source: the axis kept: "surface" (the surface fit's), "moments" (the points'
            principal axis; the surface fit moves only the axis's position and the radius: for
            long, thin cylinders) or "fused" (the two combined by their covariances, the fit
            then placing the axis and sizing the radius); see the module docstring.
    """
    if axis_source not in _AXIS_SOURCES:
        raise ValueError(f"unknown axis source {axis_source!r}; choose from {', '.join(_AXIS_SOURCES)}")
    points = np.ascontiguousarray(points, dtype=np.float64)
    # Contiguous inputs: one compiled signature of the kernel, not one per memory layout.
    viewpoint = np.zeros(3) if viewpoint is None else np.ascontiguousarray(viewpoint, dtype=np.float64)
    if noise is None:
        axial_variance = lateral_variance = np.empty(0)
    else:
        # The range stands for the depth: the points may be in any frame, and the two differ
        # by 1 - cos(angle off the optical axis), < 8 % inside a 45-degree field of view.
        depth = np.sqrt(((points - viewpoint) ** 2).sum(axis=1))
        axial_variance, lateral_variance = noise.axial_variance(depth), noise.lateral_variance(depth)
    centroid, rotation, radius, length = _fit(points, viewpoint, iterations, axial_variance, lateral_variance,
                                              _AXIS_SOURCES.index(axis_source))
    box = OrientedBox(centroid, np.array([length, 2 * radius, 2 * radius]), rotation)
    return CylinderEstimate(centroid, rotation[:, 0], radius, length, box)


@numba.njit(cache=True)
def _fit(points: np.ndarray, viewpoint: np.ndarray, iterations: int, axial_variance: np.ndarray,
         lateral_variance: np.ndarray, axis_source: int):
    """The whole fit in one compiled call: per-part Python overhead is most of its cost.
    Empty variance arrays: an equally weighted surface fit. ``axis_source``: the index of
    :data:`AxisSource`'s value in ``_AXIS_SOURCES`` (0 surface, 1 moments, 2 fused)."""
    centroid, axis, radius, lateral = _moment_estimate(points, viewpoint)
    if iterations > 0 and len(points) >= 20:
        # A regular subsample keeps the fit's cost flat; a few hundred points pin 5 unknowns.
        stride = -(-len(points) // REFINE_POINTS)  # at most REFINE_POINTS
        sample = np.ascontiguousarray(points[::stride])
        if len(axial_variance) > 0:
            axial_variance = np.ascontiguousarray(axial_variance[::stride])
            lateral_variance = np.ascontiguousarray(lateral_variance[::stride])
        principal = axis
        centroid, axis, radius, fit_covariance = _refine(sample, centroid, axis, radius, iterations, viewpoint,
                                                         axial_variance, lateral_variance, axis_source == 1)
        if axis_source == 2:
            axis = fuse_axes(axis, fit_covariance, principal, principal_axis_covariance(points))
            # The fit's position and radius belong to its own axis: placed again on the fused one.
            centroid, axis, radius, _ = _refine(sample, centroid, axis, radius, iterations, viewpoint,
                                                axial_variance, lateral_variance, True)
        lateral = lateral - (lateral @ axis) * axis
        lateral /= np.sqrt(lateral @ lateral)
    lo, hi = np.inf, -np.inf
    for i in range(len(points)):
        t = (points[i, 0] - centroid[0]) * axis[0] + (points[i, 1] - centroid[1]) * axis[1] \
            + (points[i, 2] - centroid[2]) * axis[2]
        lo, hi = min(lo, t), max(hi, t)
    rotation = np.empty((3, 3))  # box axes: the cylinder's axis first
    rotation[:, 0], rotation[:, 1], rotation[:, 2] = axis, lateral, np.cross(axis, lateral)
    return centroid + 0.5 * (lo + hi) * axis, rotation, radius, hi - lo  # midway between the visible ends


@numba.njit(cache=True)
def _mean_and_scatter(points: np.ndarray):
    """Mean (3,) and scatter matrix (3, 3) of (n, 3) ``points``, summed in scalar loops: no
    (n, 3) temporaries, which cost 4x the fit on a rod's few hundred points."""
    n = len(points)
    mean = np.zeros(3)
    for i in range(n):
        for j in range(3):
            mean[j] += points[i, j]
    mean /= n
    scatter = np.zeros((3, 3))
    for i in range(n):
        for j in range(3):
            for k in range(j, 3):
                scatter[j, k] += (points[i, j] - mean[j]) * (points[i, k] - mean[k])
    for j in range(3):
        for k in range(j):
            scatter[j, k] = scatter[k, j]
    return mean, scatter


@numba.njit(cache=True)
def _moment_estimate(points: np.ndarray, viewpoint: np.ndarray):
    """Axis from the principal moment, radius from the lateral spread, axis point behind the mean."""
    n = len(points)
    mean, scatter = _mean_and_scatter(points)
    _, vectors = np.linalg.eigh(scatter)
    axis = vectors[:, 2].copy()
    toward_back = mean - viewpoint
    toward_back -= (toward_back @ axis) * axis  # viewing direction across the axis
    toward_back /= np.sqrt(toward_back @ toward_back)
    lateral = np.cross(axis, toward_back)
    # The mean's lateral offset is zero, so the lateral variance is lateral' S lateral / n.
    radius = np.sqrt(3.0 * (lateral @ scatter @ lateral) / n)
    return mean + (np.pi / 4.0) * radius * toward_back, axis, radius, lateral


@numba.njit(cache=True)
def _refine(points: np.ndarray, center: np.ndarray, axis: np.ndarray, radius: float, iterations: int,
            viewpoint: np.ndarray, axial_variance: np.ndarray, lateral_variance: np.ndarray, hold_axis: bool):
    """Gauss-Newton on r_i = |(p_i - c) x a| - radius over (tilt of a: 2, shift of c: 2, radius: 1),
    each r_i weighted by its sensor noise when variances are given (empty: equal weights);
    ``hold_axis``: the tilt stays 0 (shift and radius only).

    Returns the axis point c (3,), axis a (3,), radius and the (3, 3) covariance of a (across
    it, in the points' frame) from the last normal equations: (J^T J)^-1 of the tilt times the
    inliers' residual variance (zero when the tilt is held or the fit had too few inliers).

    Analytic Jacobian, normal equations (5 x 5); numba because this runs for every rod and
    bearing of every frame (0.05 ms here against 1.7 ms for the same steps in numpy).
    """
    c = center.copy()
    a = axis.copy()
    n = len(points)
    residual = np.empty(n)
    jacobian = np.empty((n, 5))
    limit = np.inf
    for iteration in range(iterations):
        u, v = surface_residuals(points, c, a, radius, residual, jacobian)
        if len(axial_variance) > 0:
            whiten_by_ray_noise(points, c, a, viewpoint, axial_variance, lateral_variance, residual, jacobian)
        # Masks bleed onto neighbouring surfaces: points off the surface by more than 2.5
        # robust sigmas (at least 1 mm) are outliers and leave the step.
        if iteration == 0:
            sigma = 1.4826 * np.median(np.abs(residual - np.median(residual)))
        else:  # from the residuals inside the last limit: no selection, as robust once started
            sum_squares, inside = 0.0, 0
            for i in range(n):
                if abs(residual[i]) < limit:
                    sum_squares += residual[i] * residual[i]
                    inside += 1
            sigma = np.sqrt(sum_squares / max(inside, 1)) / 0.955  # a normal cut at 2.5 sigma keeps 0.955 of its RMS
        limit = max(2.5 * sigma, 1e-3)
        normal, gradient, count, _ = gated_normal_equations(residual, jacobian, limit)
        if count < 5:
            break
        if hold_axis:  # the tilt's rows and columns out of the 5 x 5 system: its step is 0
            normal[:2, :], normal[:, :2], gradient[:2] = 0.0, 0.0, 0.0
            normal[0, 0] = normal[1, 1] = 1.0
        c, a, radius, converged = surface_step(c, a, radius, u, v, np.linalg.solve(normal, gradient))
        if converged:
            break
    covariance = np.zeros((3, 3))
    if not hold_axis and iterations > 0:
        u, v = surface_residuals(points, c, a, radius, residual, jacobian)
        if len(axial_variance) > 0:
            whiten_by_ray_noise(points, c, a, viewpoint, axial_variance, lateral_variance, residual, jacobian)
        normal, _, count, sum_squares = gated_normal_equations(residual, jacobian, limit)
        if count > 5:
            tilt = np.linalg.inv(normal)[:2, :2] * (sum_squares / (count - 5))
            basis = np.empty((3, 2))
            basis[:, 0], basis[:, 1] = u, v
            covariance = basis @ tilt @ basis.T
    return c, a, radius, covariance


@numba.njit(cache=True)
def principal_axis_covariance(points: np.ndarray) -> np.ndarray:
    """(3, 3) covariance of the principal axis of (n, 3) ``points``, across it: toward each
    other eigenvector e_j of the scatter, lambda_j / (n (lambda_1 - lambda_j)), lambda_1 the
    largest eigenvalue (the first-order spread of a line's direction fitted to n points)."""
    n = len(points)
    _, scatter = _mean_and_scatter(points)
    values, vectors = np.linalg.eigh(scatter / n)
    covariance = np.zeros((3, 3))
    for j in range(2):
        spread = values[j] / (n * max(values[2] - values[j], 1e-300))
        covariance += spread * np.outer(vectors[:, j], vectors[:, j])
    return covariance


@numba.njit(cache=True)
def fuse_axes(first: np.ndarray, first_covariance: np.ndarray, second: np.ndarray,
              second_covariance: np.ndarray) -> np.ndarray:
    """The inverse-covariance weighted mean of two unit axes (3,) (sign arbitrary), each with a
    (3, 3) covariance across it; an axis whose covariance is singular across (zero: unknown)
    leaves the other unchanged. Returns a unit (3,) axis, ``second``'s sign."""
    if first @ second < 0.0:
        first = -first
    seed = np.array([1.0, 0.0, 0.0]) if abs(second[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(second, seed)
    u /= np.sqrt(u @ u)
    basis = np.empty((3, 2))  # across ``second``: the tangent plane both are expressed in
    basis[:, 0], basis[:, 1] = u, np.cross(second, u)
    first_2 = basis.T @ first_covariance @ basis
    second_2 = basis.T @ second_covariance @ basis
    if not (np.linalg.det(first_2) > 0.0 and np.linalg.det(second_2) > 0.0):
        return second.copy()
    first_information = np.linalg.inv(first_2)
    offset = np.linalg.solve(first_information + np.linalg.inv(second_2), first_information @ (basis.T @ first))
    fused = second + basis @ offset
    return fused / np.sqrt(fused @ fused)


@numba.njit(cache=True)
def surface_residuals(points: np.ndarray, c: np.ndarray, a: np.ndarray, radius: float, residual: np.ndarray,
                      jacobian: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Fills ``residual`` (n,) with |(p_i - c) x a| - radius and ``jacobian`` (n, 5) with its
    derivatives by (tilt of a toward u, toward v, shift of c along u, along v, radius); returns
    the basis (u, v) across the axis those parameters use. Shared by the pellet side fit."""
    seed = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(a, seed)
    u /= np.sqrt(u @ u)
    v = np.cross(a, u)
    for i in range(len(points)):  # scalar arithmetic: small-vector ops allocate and call BLAS in numba
        dx, dy, dz = points[i, 0] - c[0], points[i, 1] - c[1], points[i, 2] - c[2]
        along = dx * a[0] + dy * a[1] + dz * a[2]
        px, py, pz = dx - along * a[0], dy - along * a[1], dz - along * a[2]
        rho = max(np.sqrt(px * px + py * py + pz * pz), 1e-12)
        residual[i] = rho - radius
        jacobian[i, 0] = -along * (dx * u[0] + dy * u[1] + dz * u[2]) / rho  # tilt of the axis toward u
        jacobian[i, 1] = -along * (dx * v[0] + dy * v[1] + dz * v[2]) / rho
        jacobian[i, 2] = -(px * u[0] + py * u[1] + pz * u[2]) / rho  # shift of the axis along u
        jacobian[i, 3] = -(px * v[0] + py * v[1] + pz * v[2]) / rho
        jacobian[i, 4] = -1.0
    return u, v


@numba.njit(cache=True)
def whiten_by_ray_noise(points: np.ndarray, c: np.ndarray, a: np.ndarray, viewpoint: np.ndarray,
                        axial_variance: np.ndarray, lateral_variance: np.ndarray, residual: np.ndarray,
                        jacobian: np.ndarray) -> None:
    """Divides each row of :func:`surface_residuals`' ``residual`` (n,) and ``jacobian`` (n, 5) by
    its noise's standard deviation along the surface normal, relative to the median one (so
    the residuals keep their metric scale and the fit's gates their meaning).

    A point's error is e = eps d + l: eps (variance ``axial_variance``) along its unit viewing
    ray d, l across it (``lateral_variance`` per direction). Its distance to the surface moves
    by n . e to first order (n the outward normal), of variance
    axial (n . d)^2 + lateral |n - (n . d) d|^2 = axial cos^2 + lateral (1 - cos^2):
    the axial error counts fully where the surface is seen head-on, not at the silhouette.
    """
    n = len(points)
    variance = np.empty(n)
    for i in range(n):
        dx, dy, dz = points[i, 0] - c[0], points[i, 1] - c[1], points[i, 2] - c[2]
        along = dx * a[0] + dy * a[1] + dz * a[2]
        nx, ny, nz = dx - along * a[0], dy - along * a[1], dz - along * a[2]  # radial: the normal
        rx, ry, rz = points[i, 0] - viewpoint[0], points[i, 1] - viewpoint[1], points[i, 2] - viewpoint[2]
        norms = max(np.sqrt((nx * nx + ny * ny + nz * nz) * (rx * rx + ry * ry + rz * rz)), 1e-300)
        cos = (nx * rx + ny * ry + nz * rz) / norms
        variance[i] = axial_variance[i] * cos * cos + lateral_variance[i] * (1.0 - cos * cos)
    reference = np.median(variance)
    if not reference > 0.0:  # a noiseless model: nothing to weight by
        return
    for i in range(n):
        # At most 10x the median point's weight: a model without lateral noise would give the
        # silhouette's points (cos -> 0) an unbounded one.
        scale = np.sqrt(reference / max(variance[i], 1e-2 * reference))
        residual[i] *= scale
        for j in range(5):
            jacobian[i, j] *= scale


@numba.njit(cache=True)
def gated_normal_equations(residual: np.ndarray, jacobian: np.ndarray, limit: float):
    """(J^T J (5, 5), -J^T r (5,), inlier count, inliers' sum of squares) over the rows with
    |r| < ``limit``; summed in the loop: boolean-indexed copies and BLAS calls on (n, 5)
    arrays cost more than the arithmetic at this size. The lower triangle is filled on return."""
    normal = 1e-12 * np.eye(5)
    gradient = np.zeros(5)
    count, sum_squares = 0, 0.0
    for i in range(len(residual)):
        if abs(residual[i]) < limit:
            count += 1
            sum_squares += residual[i] * residual[i]
            for j in range(5):
                gradient[j] -= jacobian[i, j] * residual[i]
                for k in range(j, 5):
                    normal[j, k] += jacobian[i, j] * jacobian[i, k]
    for j in range(5):
        for k in range(j):
            normal[j, k] = normal[k, j]
    return normal, gradient, count, sum_squares


@numba.njit(cache=True)
def surface_step(c: np.ndarray, a: np.ndarray, radius: float, u: np.ndarray, v: np.ndarray, delta: np.ndarray):
    """Applies a Gauss-Newton step of :func:`surface_residuals`' parameters; the last value
    says it moved less than 1 um / 1 urad."""
    a = a + delta[0] * u + delta[1] * v
    a /= np.sqrt(a @ a)
    c = c + delta[2] * u + delta[3] * v
    converged = max(abs(delta[0]), abs(delta[1]), abs(delta[2]), abs(delta[3])) < 1e-6
    return c, a, abs(radius + delta[4]), converged
