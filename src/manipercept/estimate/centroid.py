"""Centroid of an object's points: the point mean, or the centre of the minimal oriented box.

Both see only the surfaces that face the sensor, so both are biased toward the camera; the
systems built on this add estimators that complete the unseen side.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from manipercept.core.records import OrientedBox
from manipercept.estimate.obb import minimal_obb

CentroidEstimator = Callable[[np.ndarray], tuple[np.ndarray, OrientedBox | None]]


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
