"""Centroid and axis of a cylinder (rod, bearing) from the points of its visible side.

A depth camera sees the half of a cylinder that faces it, so the point mean sits in front
of the axis. Pixels sample the visible half uniformly across the image, i.e. uniformly in
the lateral coordinate x = r sin(theta); then the mean depth offset from the axis is
E[sqrt(r^2 - x^2)] = pi r / 4 and the lateral spread is std(x) = r / sqrt(3). Both give the
axis without knowing the radius, at the cost of three 3x3 products per object.

That start is biased for long cylinders: perspective changes the viewing direction along
the cylinder, and with it which half is visible, which tilts the principal axis (5-10 mrad
for a 0.3 m rod seen from 0.4 m). A few Gauss-Newton steps on the distances of the points
to the cylinder surface remove the bias.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from manipercept.core.records import OrientedBox


REFINE_POINTS = 600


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


def fit_cylinder(points: np.ndarray, viewpoint: np.ndarray | None = None, iterations: int = 4) -> CylinderEstimate:
    """Cylinder axis and centroid from (N, 3) visible-side points seen from ``viewpoint``.

    Args:
        points: (N, 3) points of one cylinder, N >= 3.
        viewpoint: (3,) camera centre in the points' frame (origin for camera-frame points).
        iterations: Gauss-Newton steps of the surface fit after the moment estimate (0 = none).
    """
    points = np.asarray(points, dtype=np.float64)
    viewpoint = np.zeros(3) if viewpoint is None else np.asarray(viewpoint, dtype=np.float64)
    mean = points.mean(axis=0)
    centred = points - mean
    _, vectors = np.linalg.eigh(centred.T @ centred)
    axis = vectors[:, 2]
    toward_back = mean - viewpoint
    toward_back -= (toward_back @ axis) * axis  # viewing direction across the axis
    toward_back /= np.linalg.norm(toward_back)
    lateral = np.cross(axis, toward_back)
    radius = float(np.sqrt(3.0) * np.std(centred @ lateral))
    along = centred @ axis
    middle = 0.5 * (along.min() + along.max())
    centroid = mean + middle * axis + (np.pi / 4.0) * radius * toward_back
    if iterations > 0 and len(points) >= 20:
        # A regular subsample keeps the fit's cost flat; a few hundred points pin 5 unknowns.
        sample = points[:: max(1, len(points) // REFINE_POINTS)]
        centroid, axis, radius = _refine(sample, centroid, axis, radius, iterations)
        lateral = np.cross(axis, toward_back - (toward_back @ axis) * axis)
        lateral /= np.linalg.norm(lateral)
        along = (points - centroid) @ axis
        centroid = centroid + 0.5 * (along.min() + along.max()) * axis
        along = (points - centroid) @ axis
    length = float(along.max() - along.min())
    box = OrientedBox(centroid, np.array([length, 2 * radius, 2 * radius]),
                      np.column_stack([axis, lateral, np.cross(axis, lateral)]))
    return CylinderEstimate(centroid, axis, radius, length, box)


def _refine(points: np.ndarray, centre: np.ndarray, axis: np.ndarray, radius: float, iterations: int):
    """Gauss-Newton on r_i = |(p_i - c) x a| - radius over (tilt of a: 2, shift of c: 2, radius: 1)."""
    u = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    basis = np.stack([u, v])
    params = np.array([0.0, 0.0, 0.0, 0.0, radius])
    step = 1e-6
    probes = np.vstack([np.zeros(5), step * np.eye(5)])  # the point and its 5 forward differences

    def residuals(q: np.ndarray) -> np.ndarray:
        """(K, N) residuals for K parameter vectors at once (one numpy pass per iteration)."""
        a = axis + q[:, :2] @ basis
        a /= np.linalg.norm(a, axis=1, keepdims=True)
        offset = points[None] - (centre + q[:, 2:4] @ basis)[:, None]
        along = np.einsum("knj,kj->kn", offset, a)
        return np.sqrt(np.maximum(np.einsum("knj,knj->kn", offset, offset) - along**2, 0.0)) - q[:, 4:5]

    for _ in range(iterations):
        values = residuals(params + probes)
        r0 = values[0]
        # Masks bleed onto neighbouring surfaces: points off the surface by more than 2.5
        # robust sigmas (at least 1 mm) are outliers and leave the step.
        sigma = 1.4826 * np.median(np.abs(r0 - np.median(r0)))
        inliers = np.abs(r0) < max(2.5 * sigma, 1e-3)
        jacobian = ((values[1:] - r0) / step).T
        delta, *_ = np.linalg.lstsq(jacobian[inliers], -r0[inliers], rcond=None)
        params = params + delta
        if np.abs(delta[:4]).max() < 1e-7:
            break
    a = axis + params[:2] @ basis
    a /= np.linalg.norm(a)
    return centre + params[2:4] @ basis, a, float(abs(params[4]))
