"""The rectified pair's geometry, written once: depth from disparity (seed 003's Eq. 5) and the
back-projection of a pixel at that depth (Eq. 9).

A rectified pair shares one pinhole (fx, fy, cx, cy); the right camera sits at +baseline along
the left camera's x axis, so a point at depth Z has disparity d = u_left - u_right = fx B / Z.
Points are in the rectified left camera frame (OpenCV axes, metres).
"""

from __future__ import annotations

import numpy as np

from manipercept.core.camera import CameraIntrinsics


def depth_from_disparity(disparity, fx: float, baseline: float):
    """Z = fx B / d (Eq. 5), metres: a float for a float, an array for an array of disparities.

    Args:
        disparity: pixels, positive.
        fx: focal length of the rectified pair, pixels.
        baseline: metres.
    """
    return fx * baseline / disparity


def disparity_from_depth(depth, fx: float, baseline: float):
    """d = fx B / Z, pixels: the disparity of a point at ``depth`` metres (the inverse of
    ``depth_from_disparity``)."""
    return fx * baseline / depth


def points_from_disparity(u, v, disparity, intrinsics: CameraIntrinsics, baseline: float) -> np.ndarray:
    """Points of pixels (u, v) of the rectified left image with disparity d: Z by Eq. 5, then
    X = Z (u - cx) / fx, Y = Z (v - cy) / fy (Eq. 9).

    Args:
        u, v, disparity: pixels, each a scalar or (N,) array.
        intrinsics: the rectified left camera.
        baseline: metres.

    Returns:
        (3,) float64 for scalars, (N, 3) float64 for arrays: the rectified left camera frame.
    """
    z = depth_from_disparity(disparity, intrinsics.fx, baseline)
    return np.stack([z * (u - intrinsics.cx) / intrinsics.fx, z * (v - intrinsics.cy) / intrinsics.fy, z], axis=-1)
