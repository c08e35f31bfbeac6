"""Accuracy measures with the papers' definitions, so figures compare point by point."""

from __future__ import annotations

import numpy as np

from manipercept.core.se3 import invert, rotation_angle


def summary(values) -> dict[str, float]:
    """mean / std / min / max / median / p95 of a sample (NaN-free); empty gives NaNs."""
    values = np.asarray(values, dtype=np.float64).ravel()
    if values.size == 0:
        return dict.fromkeys(("mean", "std", "min", "max", "median", "p95"), float("nan"))
    return {
        "mean": float(values.mean()),
        "std": float(values.std()),
        "min": float(values.min()),
        "max": float(values.max()),
        "median": float(np.median(values)),
        "p95": float(np.percentile(values, 95)),
    }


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


def angle_between(u: np.ndarray, v: np.ndarray, undirected: bool = False) -> float:
    """Angle in radians between two directions; ``undirected`` treats v and -v as equal (axes)."""
    u = np.asarray(u, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    cos = float(np.dot(u, v) / (np.linalg.norm(u) * np.linalg.norm(v)))
    if undirected:
        cos = abs(cos)
    # arctan2 of |u x v| and u.v keeps precision for tiny angles, where arccos does not.
    sin = float(np.linalg.norm(np.cross(u / np.linalg.norm(u), v / np.linalg.norm(v))))
    return float(np.arctan2(sin, cos))


def pose_error(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """(translation error in mm, rotation error in degrees) between two poses of one frame."""
    delta = invert(T_true) @ T_est
    return float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]) * 1000.0), float(np.degrees(rotation_angle(delta[:3, :3])))
