"""A cube's centroid from the disparity of its region: top-face plane, square, half an edge down.

A stereo pair sees the cube's surface, whose mean lies up to half an edge in front of the
centroid. The top face is found as a plane in disparity space, d = a u + b v + c, which is
exact for a plane under a rectified pair and has pixel-uniform noise (a 3-D fit would weigh
far points' larger depth noise). Its pixels, lifted onto the plane, give the square's center,
edge and yaw; the centroid is half an edge behind the center along the normal.

Frames: pixels (u, v) of the rectified left image; points in the rectified left camera frame
(OpenCV axes, metres). Disparity d: x_right = x_left - d.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

import cv2
import numpy as np

from manipercept.core.camera import CameraIntrinsics
from manipercept.core.config import SEED, Range
from manipercept.stereo.dense import RegionDisparity, refine_disparity_plane
from manipercept.stereo.geometry import points_from_disparity


@dataclass(frozen=True)
class CubeConfig:
    """How the top face is found and measured.

    Attributes:
        known_edge: the cube's edge in metres when the workpiece is known; None measures it.
        inlier_px: largest disparity residual of a top-face pixel, pixels.
        ransac_hypotheses: plane hypotheses drawn (all scored at once).
        ransac_sample: at most this many pixels score the hypotheses.
        max_tilt_deg: a top face's normal is within this angle of the viewing ray.
        nearer_fraction: while this fraction of the region lies in front of the plane found,
            that plane is the belt (a box without a mask) and the search continues in front.
        refine_subpixel: refine the face's disparity plane by direct photometric alignment
            (``dense.refine_disparity_plane``) when the images are given.
        refine_inset_px: pixels next to the face's border that the refinement leaves out
            (their blocks straddle the edge).
        seed: seeds the hypothesis draws, so results repeat.
    """

    known_edge: Annotated[float | None, Range(0.001, 1.0)] = None
    inlier_px: Annotated[float, Range(0.01, 100.0)] = 0.6
    ransac_hypotheses: Annotated[int, Range(1, 100000)] = 128
    ransac_sample: Annotated[int, Range(3, 10000000)] = 4000
    max_tilt_deg: Annotated[float, Range(0.0, 90.0)] = 35.0
    nearer_fraction: Annotated[float, Range(0.0, 1.0)] = 0.15
    refine_subpixel: bool = True
    refine_inset_px: Annotated[int, Range(0, 100)] = 3
    seed: Annotated[int, SEED] = 0


@dataclass(frozen=True)
class CubeEstimate:
    """A cube's pose from its top face, in the rectified left camera frame.

    Attributes:
        centroid: (3,) float64 metres.
        top_normal: (3,) unit normal of the top face, pointing away from the camera (into the cube).
        top_center: (3,) center of the top face, metres.
        edge: edge length in metres (measured, or the configured one).
        yaw: in-plane angle of an edge from the camera's x axis projected into the plane,
            radians in [0, pi/2).
        inliers: top-face pixels used.
    """

    centroid: np.ndarray
    top_normal: np.ndarray
    top_center: np.ndarray
    edge: float
    yaw: float
    inliers: int


def region_pixels(region: RegionDisparity, mask: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(u, v, d) float64 arrays of the region's valid pixels (inside ``mask`` when given)."""
    valid = np.isfinite(region.disparity)
    if mask is not None:
        valid &= mask
    rows, cols = np.nonzero(valid)
    return cols + float(region.x0), rows + float(region.y0), region.disparity[rows, cols].astype(np.float64)


def mean_position(region: RegionDisparity, mask: np.ndarray | None, intrinsics: CameraIntrinsics,
                  baseline: float) -> np.ndarray | None:
    """The paper-style estimate: mean of the region's 3-D points (its visible surface), or None."""
    u, v, d = region_pixels(region, mask)
    if len(d) == 0:
        return None
    return points_from_disparity(u, v, d, intrinsics, baseline).mean(axis=0)


def fit_cube(region: RegionDisparity, mask: np.ndarray | None, intrinsics: CameraIntrinsics, baseline: float,
             config: CubeConfig = CubeConfig(),
             images: tuple[np.ndarray, np.ndarray] | None = None) -> CubeEstimate | None:
    """The cube's centroid from its region's disparity, or None when no top face is found.

    Args:
        region: disparity of the detection box (NaN invalid).
        mask: (h, w) bool object pixels on the region's grid, or None for the whole box.
        intrinsics: rectified left camera (fx, fy, cx, cy).
        baseline: metres.
        config: plane search, refinement and the known edge.
        images: the (H, W) uint8 grey rectified pair (left, right), for sub-pixel refinement.
    """
    u, v, d = region_pixels(region, mask)
    if len(d) < 3:
        return None
    plane, inliers = top_face_plane(u, v, d, intrinsics, config)
    if plane is None:
        return None
    face = _largest_blob(u[inliers], v[inliers], region)
    rows, cols = np.nonzero(face)
    if images is not None and config.refine_subpixel:
        inset = 2 * config.refine_inset_px + 1
        core_rows, core_cols = np.nonzero(cv2.erode(face, np.ones((inset, inset), np.uint8)))
        plane = refine_disparity_plane(*images, core_cols + float(region.x0), core_rows + float(region.y0), plane)
    u, v = cols + float(region.x0), rows + float(region.y0)
    normal, distance = plane_in_camera(plane, intrinsics, baseline)
    rays = np.column_stack([(u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy,
                            np.ones(len(u))])
    points = rays * (distance / (rays @ normal))[:, None]  # face pixels lifted onto the plane
    e1 = np.array([1.0, 0.0, 0.0]) - normal[0] * normal
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    in_plane = np.column_stack([points @ e1, points @ e2])
    (cx, cy), (width, height), angle_deg = cv2.minAreaRect(in_plane.astype(np.float32))
    top_center = cx * e1 + cy * e2 + distance * normal
    edge = config.known_edge if config.known_edge is not None else (width + height) / 2.0
    return CubeEstimate(top_center + 0.5 * edge * normal, normal, top_center, float(edge),
                        float(np.radians(angle_deg) % (np.pi / 2)), int(len(u)))


def top_face_plane(u: np.ndarray, v: np.ndarray, d: np.ndarray, intrinsics: CameraIntrinsics,
                   config: CubeConfig) -> tuple[np.ndarray | None, np.ndarray]:
    """RANSAC plane d = a u + b v + c of the nearest large camera-facing surface.

    Returns:
        ((3,) a, b, c or None, (N,) bool inliers).
    """
    rng = np.random.default_rng(config.seed)
    candidates = np.ones(len(d), dtype=bool)
    while True:
        index = np.flatnonzero(candidates)
        plane = _ransac_plane(u[index], v[index], d[index], intrinsics, config, rng)
        if plane is None:
            return None, np.zeros(len(d), dtype=bool)
        residual = d - (plane[0] * u + plane[1] * v + plane[2])
        in_front = candidates & (residual > 3.0 * config.inlier_px)  # larger disparity = nearer
        if in_front.sum() < config.nearer_fraction * len(d):
            break
        candidates = in_front
    inliers = np.abs(residual) <= config.inlier_px
    # Least squares on the inliers, then once more on the refined inlier set.
    for _ in range(2):
        A = np.column_stack([u[inliers], v[inliers], np.ones(int(inliers.sum()))])
        plane = np.linalg.lstsq(A, d[inliers], rcond=None)[0]
        inliers = np.abs(d - (plane[0] * u + plane[1] * v + plane[2])) <= config.inlier_px
    return plane, inliers


def plane_in_camera(plane: np.ndarray, intrinsics: CameraIntrinsics, baseline: float) -> tuple[np.ndarray, float]:
    """The disparity plane d = a u + b v + c as n . P = distance in the camera frame.

    Substituting u = fx X / Z + cx, v = fy Y / Z + cy, d = fx B / Z gives
    a fx X + b fy Y + (a cx + b cy + c) Z = fx B. The unit normal ``n`` points away from the
    camera (n . P > 0 on the plane); ``distance`` is the plane's distance from the camera center.
    """
    a, b, c = plane
    n = np.array([a * intrinsics.fx, b * intrinsics.fy, a * intrinsics.cx + b * intrinsics.cy + c])
    norm = float(np.linalg.norm(n))
    return n / norm, intrinsics.fx * baseline / norm


def _ransac_plane(u: np.ndarray, v: np.ndarray, d: np.ndarray, intrinsics: CameraIntrinsics, config: CubeConfig,
                  rng: np.random.Generator) -> np.ndarray | None:
    """Best camera-facing plane (a, b, c) of all hypotheses by inlier count; None if none faces."""
    if len(d) < 3:
        return None
    samples = rng.integers(0, len(d), size=(config.ransac_hypotheses, 3))
    A = np.stack([u[samples], v[samples], np.ones(samples.shape)], axis=-1)
    good = np.abs(np.linalg.det(A)) > 1e-6
    if not good.any():
        return None
    planes = np.linalg.solve(A[good], d[samples[good]][..., None])[..., 0]
    # Facing the camera: normal within max_tilt of the ray through the region's mean pixel.
    center_ray = np.array([(u.mean() - intrinsics.cx) / intrinsics.fx, (v.mean() - intrinsics.cy) / intrinsics.fy, 1.0])
    normals = np.column_stack([planes[:, 0] * intrinsics.fx, planes[:, 1] * intrinsics.fy,
                               planes[:, 0] * intrinsics.cx + planes[:, 1] * intrinsics.cy + planes[:, 2]])
    cosine = normals @ center_ray / (np.linalg.norm(normals, axis=1) * np.linalg.norm(center_ray))
    facing = cosine > np.cos(np.radians(config.max_tilt_deg))
    if not facing.any():
        return None
    planes = planes[facing]
    score_index = rng.choice(len(d), size=min(len(d), config.ransac_sample), replace=False)
    residual = d[score_index][None, :] - (planes[:, :1] * u[score_index] + planes[:, 1:2] * v[score_index]
                                          + planes[:, 2:3])
    return planes[np.argmax((np.abs(residual) <= config.inlier_px).sum(axis=1))]


def _largest_blob(u: np.ndarray, v: np.ndarray, region: RegionDisparity) -> np.ndarray:
    """(h, w) uint8 image of the largest 8-connected blob of the pixels after a 3x3 opening,
    which drops the isolated inliers that would stretch the face's rectangle."""
    image = np.zeros(region.disparity.shape, dtype=np.uint8)
    image[(v - region.y0).astype(np.int64), (u - region.x0).astype(np.int64)] = 1
    opened = cv2.morphologyEx(image, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    count, labels, stats, _ = cv2.connectedComponentsWithStats(opened, connectivity=8)
    if count < 2:
        return image
    return (labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))).astype(np.uint8)
