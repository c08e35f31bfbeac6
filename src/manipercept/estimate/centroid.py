"""Centroid of an object's points: the point mean, or the centre of the minimal oriented box.

Both see only the surfaces that face the sensor, so both are biased toward the camera; the
systems built on this add estimators that complete the unseen side.
"""

from __future__ import annotations

from collections.abc import Callable

import cv2
import numpy as np
import open3d as o3d

from manipercept.core.records import OrientedBox

CentroidEstimator = Callable[[np.ndarray], tuple[np.ndarray, OrientedBox | None]]


def minimal_obb(points: np.ndarray) -> OrientedBox:
    """Minimal-volume oriented bounding box of (N, 3) points.

    Open3D's search over convex-hull edges does the work; Qhull fails on flat input (a
    single visible face, common in depth images), so points thinner than ``FLAT_RATIO`` of
    their length get the minimal rectangle in their PCA plane (OpenCV) and zero thickness.
    """
    points = np.asarray(points, dtype=np.float64)
    centre = points.mean(axis=0)
    _, singular, axes = np.linalg.svd(points - centre, full_matrices=False)
    if len(points) < 4 or singular[2] < FLAT_RATIO * singular[0]:
        return _flat_obb(points, centre, axes)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    box = cloud.get_minimal_oriented_bounding_box(robust=True)
    return OrientedBox(np.asarray(box.center).copy(), np.asarray(box.extent).copy(), np.asarray(box.R).copy())


FLAT_RATIO = 1e-3


def _flat_obb(points: np.ndarray, centre: np.ndarray, axes: np.ndarray) -> OrientedBox:
    in_plane = ((points - centre) @ axes[:2].T).astype(np.float32)
    (cu, cv), (width, height), angle_deg = cv2.minAreaRect(in_plane)
    angle = np.deg2rad(angle_deg)
    u = np.cos(angle) * axes[0] + np.sin(angle) * axes[1]
    v = -np.sin(angle) * axes[0] + np.cos(angle) * axes[1]
    R = np.column_stack([u, v, np.cross(u, v)])
    offset = (points - centre) @ axes[2]
    thickness = float(offset.max() - offset.min()) if len(points) else 0.0
    center = centre + cu * axes[0] + cv * axes[1] + 0.5 * (offset.max() + offset.min()) * axes[2]
    return OrientedBox(center, np.array([width, height, thickness]), R)


def mean_centroid(points: np.ndarray) -> tuple[np.ndarray, OrientedBox | None]:
    return points.mean(axis=0).astype(np.float64), None


def obb_centroid(points: np.ndarray) -> tuple[np.ndarray, OrientedBox | None]:
    box = minimal_obb(points)
    return box.center, box


CENTROID_METHODS: dict[str, CentroidEstimator] = {"mean": mean_centroid, "obb": obb_centroid}


def centroid_estimator(method: str) -> CentroidEstimator:
    """The estimator named in config: returns (centroid (3,), box or None) for (N, 3) points."""
    try:
        return CENTROID_METHODS[method]
    except KeyError:
        raise ValueError(f"unknown centroid method {method!r}; choose from {', '.join(CENTROID_METHODS)}") from None
