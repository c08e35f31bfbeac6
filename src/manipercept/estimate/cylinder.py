"""Centroid and axis of a cylinder (rod, bearing) from the points of its visible side.

A depth camera sees the half of a cylinder that faces it, so the point mean sits in front
of the axis. Pixels sample the visible half uniformly across the image, i.e. uniformly in
the lateral coordinate x = r sin(theta); then the mean depth offset from the axis is
E[sqrt(r^2 - x^2)] = pi r / 4 and the lateral spread is std(x) = r / sqrt(3). Both give the
axis without knowing the radius, at the cost of three 3x3 products per object.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from manipercept.core.records import OrientedBox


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


def fit_cylinder(points: np.ndarray, viewpoint: np.ndarray | None = None) -> CylinderEstimate:
    """Cylinder axis and centroid from (N, 3) visible-side points seen from ``viewpoint``.

    Args:
        points: (N, 3) points of one cylinder, N >= 3.
        viewpoint: (3,) camera centre in the points' frame (origin for camera-frame points).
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
    length = float(along.max() - along.min())
    box = OrientedBox(centroid, np.array([length, 2 * radius, 2 * radius]),
                      np.column_stack([axis, lateral, np.cross(axis, lateral)]))
    return CylinderEstimate(centroid, axis, radius, length, box)
