"""SE(3) helpers on 4x4 float64 matrices named ``T_a_b`` (maps coordinates in frame b to frame a)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt


def make_T(R: npt.ArrayLike | None = None, t: npt.ArrayLike | None = None) -> np.ndarray:
    """Builds a 4x4 transform from a 3x3 rotation and a 3-vector translation."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if t is not None:
        T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def invert(T_a_b: np.ndarray) -> np.ndarray:
    """Returns T_b_a, using the rotation's transpose rather than a general inverse."""
    R = T_a_b[:3, :3]
    T_b_a = np.eye(4)
    T_b_a[:3, :3] = R.T
    T_b_a[:3, 3] = -R.T @ T_a_b[:3, 3]
    return T_b_a


def compose(*transforms: np.ndarray) -> np.ndarray:
    """compose(T_a_b, T_b_c, ...) = T_a_b @ T_b_c @ ...; chain names must meet in the middle."""
    T = np.eye(4)
    for step in transforms:
        T = T @ step
    return T


def apply(T_a_b: np.ndarray, points_b: npt.ArrayLike) -> np.ndarray:
    """Maps points (..., 3) given in frame b into frame a."""
    points_b = np.asarray(points_b, dtype=np.float64)
    return points_b @ T_a_b[:3, :3].T + T_a_b[:3, 3]


def rotation_angle(R: np.ndarray) -> float:
    """Angle in radians of a rotation matrix (geodesic distance to the identity)."""
    cos = (np.trace(R) - 1.0) / 2.0
    return float(np.arccos(np.clip(cos, -1.0, 1.0)))


def pose_error(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """(position distance in m, rotation angle in rad) between two poses of the same frame."""
    return float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3])), rotation_angle(T_a[:3, :3].T @ T_b[:3, :3])


def angle_between(u: npt.ArrayLike, v: npt.ArrayLike, undirected: bool = False) -> float:
    """Angle in radians between two directions; ``undirected`` treats v and -v as equal (axes)."""
    u = np.asarray(u, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    cos = float(np.dot(u, v) / (np.linalg.norm(u) * np.linalg.norm(v)))
    if undirected:
        cos = abs(cos)
    # arctan2 of |u x v| and u.v keeps precision for tiny angles, where arccos does not.
    sin = float(np.linalg.norm(np.cross(u / np.linalg.norm(u), v / np.linalg.norm(v))))
    return float(np.arctan2(sin, cos))


def basis_across(direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (u, v) across a unit ``direction``: (u, v, direction) is right-handed.

    u is ``direction`` x (the x axis, or the y axis when ``direction`` is near x), so the
    basis is the same for the same direction on every call.
    """
    u = np.cross(direction, [1.0, 0.0, 0.0] if abs(direction[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    return u, np.cross(direction, u)


def rotation_from_axis_angle(axis: npt.ArrayLike, angle: float) -> np.ndarray:
    """Rodrigues' formula for a unit (or non-unit) axis and an angle in radians."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def look_at(eye: npt.ArrayLike, target: npt.ArrayLike, up: npt.ArrayLike = (0.0, 0.0, 1.0)) -> np.ndarray:
    """T_world_camera of an OpenCV camera (z forward, y down) at ``eye`` looking at ``target``."""
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up))
    if np.linalg.norm(x) < 1e-9:  # looking along ``up``: any perpendicular will do
        x = np.cross(z, np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return make_T(np.column_stack([x, y, z]), eye)
