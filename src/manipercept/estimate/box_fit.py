"""Box of an object resting on a horizontal support, from the points of its visible faces.

The minimal oriented box of a box's visible surface is ambiguous: the hull of two visible
faces (top and front) is a right-triangle prism, and a box tilted onto its hypotenuse has the
same volume as the true one, so the minimal box often comes out tilted with its center
several centimetres off (seed 000's centroids are 40-60 mm off in z). An object lying on a
table or riding on rails is upright: with gravity known from the robot's kinematics, one
axis is vertical, the yaw is the minimal-area rectangle of the points seen from above
(the top face gives the whole footprint), and percentiles trim flying pixels and noise.
"""

from __future__ import annotations

import cv2
import numpy as np

from manipercept.core.records import OrientedBox
from manipercept.core.se3 import basis_across

TRIM_PERCENT = 1.0  # per side: depth noise and flying pixels at the silhouette


def upright_box(points: np.ndarray, up: np.ndarray = np.array([0.0, 0.0, 1.0])) -> OrientedBox:
    """Gravity-aligned box around (N, 3) points given in a frame where ``up`` is vertical.

    Returns:
        Box with axes (footprint long side, footprint short side, up), extents trimmed by
        ``TRIM_PERCENT`` per side.
    """
    points = np.asarray(points, dtype=np.float64)
    up = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    e1, e2 = basis_across(up)
    plane = np.column_stack([points @ e1, points @ e2]).astype(np.float32)
    heights = points @ up
    # The yaw needs the footprint's outline, not every point: a regular subsample of 4000.
    _, _, angle_deg = cv2.minAreaRect(np.ascontiguousarray(plane[:: max(1, len(plane) // 4000)]))
    angle = np.radians(angle_deg)
    u = np.cos(angle) * e1 + np.sin(angle) * e2
    v = np.cross(up, u)
    lo, hi = np.percentile(np.column_stack([points @ u, points @ v, heights]), [TRIM_PERCENT, 100 - TRIM_PERCENT],
                           axis=0)
    extent = hi - lo
    if extent[1] > extent[0]:  # long side first
        u, v = v, -u
        lo, hi = np.percentile(np.column_stack([points @ u, points @ v, heights]),
                               [TRIM_PERCENT, 100 - TRIM_PERCENT], axis=0)
        extent = hi - lo
    R = np.column_stack([u, v, up])
    return OrientedBox(R @ ((lo + hi) / 2), extent, R)
