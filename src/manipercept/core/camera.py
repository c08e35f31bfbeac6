"""Pinhole camera with OpenCV distortion; depth image to organized point map and cloud.

Camera axes are OpenCV's: x right, y down, z forward. Pixel (u, v) = (column, row), with
integer coordinates at pixel centers.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)


@dataclass(frozen=True)
class CameraIntrinsics:
    """Intrinsics of one camera.

    Attributes:
        K: (3, 3) float64 camera matrix.
        width: image width in pixels.
        height: image height in pixels.
        distortion: (5,) OpenCV coefficients k1, k2, p1, p2, k3; zeros for an ideal pinhole.
    """

    K: np.ndarray
    width: int
    height: int
    distortion: np.ndarray = field(default_factory=lambda: np.zeros(5))

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=np.float64)
        if K.shape != (3, 3):
            raise ValueError(f"K must be 3x3, got {K.shape}")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "distortion", np.asarray(self.distortion, dtype=np.float64).ravel())

    @classmethod
    def from_fov(cls, width: int, height: int, fov_y_rad: float) -> CameraIntrinsics:
        """Square pixels, principal point at the image center, vertical field of view."""
        f = height / (2.0 * np.tan(fov_y_rad / 2.0))
        K = np.array([[f, 0, (width - 1) / 2.0], [0, f, (height - 1) / 2.0], [0, 0, 1]])
        return cls(K, width, height)

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.distortion != 0))

    def project(self, points_camera: np.ndarray) -> np.ndarray:
        """Projects (N, 3) camera-frame points to (N, 2) pixels; points need z > 0."""
        points_camera = np.asarray(points_camera, dtype=np.float64).reshape(-1, 3)
        if self.has_distortion:
            pixels, _ = cv2.projectPoints(points_camera, np.zeros(3), np.zeros(3), self.K, self.distortion)
            return pixels.reshape(-1, 2)
        z = points_camera[:, 2]
        return np.column_stack(
            [self.fx * points_camera[:, 0] / z + self.cx, self.fy * points_camera[:, 1] / z + self.cy]
        )

    def backproject(self, pixels: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """Lifts (N, 2) pixels with depth z (N,) in metres to (N, 3) camera-frame points."""
        pixels = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
        depth = np.asarray(depth, dtype=np.float64).reshape(-1)
        rays = self.normalized_rays(pixels)
        return rays * depth[:, None]

    def normalized_rays(self, pixels: np.ndarray) -> np.ndarray:
        """(N, 3) rays (x/z, y/z, 1) through the pixels, with distortion removed."""
        pixels = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
        if self.has_distortion:
            # undistortPoints stops after 5 iterations, too few far from the center of wide lenses.
            xy = cv2.undistortPoints(pixels.reshape(-1, 1, 2), self.K, self.distortion,
                                     criteria=UNDISTORT_CRITERIA).reshape(-1, 2)
        else:
            xy = np.column_stack([(pixels[:, 0] - self.cx) / self.fx, (pixels[:, 1] - self.cy) / self.fy])
        return np.column_stack([xy, np.ones(len(xy))])

    def scaled(self, factor: float) -> CameraIntrinsics:
        """Intrinsics of the same camera with the image resized by ``factor``."""
        K = self.K.copy()
        K[0, 0] *= factor
        K[1, 1] *= factor
        # Pixel centers: u' + 0.5 = factor * (u + 0.5).
        K[0, 2] = factor * (K[0, 2] + 0.5) - 0.5
        K[1, 2] = factor * (K[1, 2] + 0.5) - 0.5
        return CameraIntrinsics(K, round(self.width * factor), round(self.height * factor), self.distortion)


def depth_to_point_map(depth: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
    """Organized (H, W, 3) float32 point map in the camera frame; NaN where depth is 0 or NaN.

    The depth image must already be undistorted (as sensor drivers deliver registered depth):
    the ray of each pixel is taken from the distortion-free part of the model.
    """
    if depth.shape != (intrinsics.height, intrinsics.width):
        raise ValueError(
            f"depth is {depth.shape[1]}x{depth.shape[0]}, intrinsics {intrinsics.width}x{intrinsics.height}"
        )
    z = depth.astype(np.float32, copy=True)
    z[~(z > 0)] = np.nan  # 0 and NaN both mean "no reading"
    u = (np.arange(intrinsics.width, dtype=np.float32) - np.float32(intrinsics.cx)) / np.float32(intrinsics.fx)
    v = (np.arange(intrinsics.height, dtype=np.float32) - np.float32(intrinsics.cy)) / np.float32(intrinsics.fy)
    points = np.empty((*depth.shape, 3), dtype=np.float32)
    points[..., 0] = z * u[None, :]
    points[..., 1] = z * v[:, None]
    points[..., 2] = z
    return points
