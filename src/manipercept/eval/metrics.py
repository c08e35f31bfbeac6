"""Accuracy measures with the papers' definitions, so figures compare point by point."""

from __future__ import annotations

import numpy as np

from manipercept.core.stats import summary


def per_axis_error(estimates: np.ndarray, truths: np.ndarray, axes: str = "xyz") -> dict[str, dict[str, float]]:
    """Signed error (estimate - truth) per axis, as the seed papers' tables give it.

    Args:
        estimates: (N, 3) estimated positions.
        truths: (N, 3) true positions, same frame and units.
    Returns:
        {"x": summary, "y": summary, "z": summary, "3d": summary of the Euclidean error}.
    """
    errors = np.asarray(estimates, dtype=np.float64) - np.asarray(truths, dtype=np.float64)
    result = {axis: summary(errors[:, i]) for i, axis in enumerate(axes)}
    result["3d"] = summary(np.linalg.norm(errors, axis=1))
    return result


def rmse(estimates: np.ndarray, truths: np.ndarray) -> float:
    """Root mean square of the Euclidean error over (N, D) rows."""
    errors = np.asarray(estimates, dtype=np.float64) - np.asarray(truths, dtype=np.float64)
    return float(np.sqrt(np.mean(np.sum(errors.reshape(len(errors), -1) ** 2, axis=1))))
