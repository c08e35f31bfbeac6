"""Planar checkerboard images for camera calibration, rendered without PyBullet.

A plane seen by a pinhole camera is a homography, so each pixel's point on the board follows
from its undistorted ray. Rays are computed exactly, once per pixel and camera (undistortion is
iterative and costly), sent through the board homography, and the board coordinates are
interpolated bilinearly to the supersamples (the map is smooth at a one-pixel spacing: the
error is far below 1e-3 px). A texture whose texels tile the squares exactly gives each sample
its grey level; the samples are averaged back to pixels (area coverage: anti-aliasing), then
blurred and given sensor noise.

The board frame is ``BoardSpec``'s; the printed face is its -z side.
"""

from __future__ import annotations

import functools

import cv2
import numpy as np

from manipercept.calibrate.chessboard import BoardSpec
from manipercept.core.camera import UNDISTORT_CRITERIA, CameraIntrinsics
from manipercept.core.se3 import apply, invert, make_T, rotation_from_axis_angle

__all__ = ["BoardSpec", "random_board_poses", "render_board"]

# Texels per square: the squares' edges fall on texel edges; the white border's outer edge is
# rounded to 1/8 square, which no corner depends on.
TEXELS_PER_SQUARE = 8
STRIP_ROWS = 128


def render_board(
    intrinsics: CameraIntrinsics,
    T_camera_board: np.ndarray,
    board: BoardSpec,
    rng: np.random.Generator | None,
    supersample: int = 3,
    blur_sigma_px: float = 0.5,
    noise_sigma: float = 2.0,
    background: int = 90,
    black: int = 30,
    white: int = 220,
) -> np.ndarray:
    """Renders the board as the camera sees it.

    Args:
        intrinsics: the camera, lens distortion allowed.
        T_camera_board: (4, 4) pose of the board in the camera frame.
        board: the checkerboard.
        rng: source of the sensor noise; None renders without noise.
        supersample: samples per pixel along each axis.
        blur_sigma_px: Gaussian blur of the optics, pixels (0: none).
        noise_sigma: standard deviation of the additive Gaussian noise, grey levels.
        background: grey level where a ray misses the board or sees its back.
        black: grey level of the black squares.
        white: grey level of the white squares and the border.

    Returns:
        (H, W) uint8 grey image.
    """
    width, height, s = intrinsics.width, intrinsics.height, supersample
    image: np.ndarray = np.full((height, width), float(background), dtype=np.float32)
    R, t = T_camera_board[:3, :3], T_camera_board[:3, 3]
    camera_in_board = -R.T @ t
    if camera_in_board[2] < 0:  # the printed face is towards the camera
        texture, texel_from_board = _board_texture(board, black, white)
        # Rays (x, y, 1) meet the board where (X, Y, 1) ~ inv([r1 r2 t]) (x, y, 1); the third
        # coordinate is 1 / depth of the hit, so it is positive exactly in front of the camera.
        texel_from_ray = texel_from_board @ np.linalg.inv(np.column_stack([R[:, 0], R[:, 1], t]))
        rays = _pixel_rays(*_intrinsics_key(intrinsics))
        hits = cv2.perspectiveTransform(rays, texel_from_ray)
        homogeneous = rays[..., 0] * texel_from_ray[2, 0] + rays[..., 1] * texel_from_ray[2, 1] + texel_from_ray[2, 2]
        hits[homogeneous <= 0] = -1.0e6  # behind the camera: outside the texture
        # In strips of rows: the samples of a whole 2048 x 2048 image would take 300 MB. Each
        # strip carries the map's row above and below it (the padding), so the interpolation
        # reads the same neighbours as over the whole map and never clamps at a border.
        for top in range(0, height, STRIP_ROWS):
            rows = min(STRIP_ROWS, height - top)
            samples = cv2.resize(hits[top:top + rows + 2], ((width + 2) * s, (rows + 2) * s),
                                 interpolation=cv2.INTER_LINEAR)[s:-s, s:-s]
            seen = cv2.remap(texture, samples, None, cv2.INTER_NEAREST,
                             borderMode=cv2.BORDER_CONSTANT, borderValue=float(background))
            image[top:top + rows] = cv2.resize(seen, (width, rows), interpolation=cv2.INTER_AREA)
    if blur_sigma_px > 0:
        image = cv2.GaussianBlur(image, (0, 0), blur_sigma_px)
    if rng is not None and noise_sigma > 0:
        image = image + noise_sigma * rng.standard_normal(image.shape, dtype=np.float32)
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


def random_board_poses(
    rng: np.random.Generator,
    count: int,
    intrinsics_left: CameraIntrinsics,
    intrinsics_right: CameraIntrinsics,
    T_left_right: np.ndarray,
    board: BoardSpec,
    distance_range: tuple[float, float] = (0.35, 0.8),
    max_tilt_rad: float = 0.7,
    margin_px: float = 10.0,
) -> list[np.ndarray]:
    """Board poses T_left_board in which the whole board is in view of both cameras.

    Each pose puts the board's center on the ray of a random left pixel at a random distance,
    rolls it by any angle and tilts it about a random in-plane axis; poses whose outline
    (border included) comes closer than ``margin_px`` to either image's edge are redrawn.

    Args:
        rng: random source.
        count: poses to draw.
        intrinsics_left: the left camera.
        intrinsics_right: the right camera.
        T_left_right: (4, 4) pose of the right camera in the left camera frame.
        board: the checkerboard.
        distance_range: distance of the board's center from the left camera, metres.
        max_tilt_rad: largest angle between the board's normal and the optical axis.
        margin_px: smallest distance of the outline from an image edge, pixels.

    Returns:
        ``count`` (4, 4) poses of the board in the left camera frame.

    Raises:
        ValueError: the board does not fit into both views at these distances.
    """
    T_right_left = invert(T_left_right)
    center_board = board.outline().mean(axis=0)
    z_axis = np.array([0.0, 0.0, 1.0])
    poses: list[np.ndarray] = []
    attempts = 0
    while len(poses) < count:
        if attempts == 200 * count:
            raise ValueError(f"found {len(poses)} of {count} board poses in view of both cameras in {attempts} "
                             "draws; bring the board closer to the lens or make it smaller")
        attempts += 1
        pixel = rng.uniform([0, 0], [intrinsics_left.width, intrinsics_left.height])
        ray = intrinsics_left.normalized_rays(pixel)[0]
        center_left = rng.uniform(*distance_range) * ray / np.linalg.norm(ray)
        roll = rotation_from_axis_angle(z_axis, rng.uniform(-np.pi, np.pi))
        azimuth = rng.uniform(0, 2 * np.pi)
        tilt_axis = np.array([np.cos(azimuth), np.sin(azimuth), 0.0])
        R = rotation_from_axis_angle(tilt_axis, rng.uniform(0, max_tilt_rad)) @ roll
        T_left_board = make_T(R, center_left - R @ center_board)
        if (_in_view(intrinsics_left, T_left_board, board, margin_px)
                and _in_view(intrinsics_right, T_right_left @ T_left_board, board, margin_px)):
            poses.append(T_left_board)
    return poses


def _in_view(intrinsics: CameraIntrinsics, T_camera_board: np.ndarray, board: BoardSpec, margin_px: float) -> bool:
    """Whether the whole board faces the camera, in front of it, at least ``margin_px`` inside the image."""
    outline_camera = apply(T_camera_board, board.outline())
    if np.any(outline_camera[:, 2] <= 0) or (-T_camera_board[:3, :3].T @ T_camera_board[:3, 3])[2] >= 0:
        return False
    # Points along the edges, not only the corners: distortion curves the edges.
    along = np.linspace(0.0, 1.0, 9)[:, None, None]
    edges = (outline_camera + along * (np.roll(outline_camera, -1, axis=0) - outline_camera)).reshape(-1, 3)
    pixels = intrinsics.project(edges)
    return bool(np.all(pixels >= margin_px) and np.all(pixels <= [intrinsics.width - 1 - margin_px,
                                                                    intrinsics.height - 1 - margin_px]))


def _board_texture(board: BoardSpec, black: int, white: int) -> tuple[np.ndarray, np.ndarray]:
    """(h, w) float32 texture of squares and border, and the 3x3 map board (X, Y, 1) -> texel."""
    n = TEXELS_PER_SQUARE
    border = round(board.margin_squares * n)
    column_of_texel = np.arange(board.columns * n) // n
    row_of_texel = np.arange(board.rows * n) // n
    squares = np.where((column_of_texel[None, :] + row_of_texel[:, None]) % 2 == 0, white, black)
    texture = np.pad(squares.astype(np.float32), border, constant_values=float(white))
    # Square (0, 0) spans [-square, 0) in X and Y; texel i covers [i - 0.5, i + 0.5) under
    # nearest-neighbour lookup, hence the half-texel shift.
    scale = n / board.square
    offset = border + n - 0.5
    texel_from_board = np.array([[scale, 0, offset], [0, scale, offset], [0, 0, 1]])
    return texture, texel_from_board


def _intrinsics_key(intrinsics: CameraIntrinsics) -> tuple:
    return (intrinsics.width, intrinsics.height, tuple(intrinsics.K.ravel()), tuple(intrinsics.distortion))


@functools.lru_cache(maxsize=2)  # a rig's two cameras; each map is 8 bytes a pixel
def _pixel_rays(width: int, height: int, K: tuple, distortion: tuple) -> np.ndarray:
    """(H + 2, W + 2, 2) float32 undistorted rays (x/z, y/z) of the pixels, one pixel of padding.

    CameraIntrinsics.normalized_rays in float32, without its (N, 3) float64 temporaries: a
    third of the time at 2048 x 2048.
    """
    K_matrix = np.reshape(K, (3, 3))
    u = np.arange(-1, width + 1, dtype=np.float32)
    v = np.arange(-1, height + 1, dtype=np.float32)
    if any(distortion):
        pixels = np.stack(np.meshgrid(u, v), axis=-1).reshape(-1, 1, 2)
        rays = cv2.undistortPoints(pixels, K_matrix, np.array(distortion), criteria=UNDISTORT_CRITERIA)
        return rays.reshape(height + 2, width + 2, 2)
    rays = np.empty((height + 2, width + 2, 2), dtype=np.float32)
    rays[..., 0] = ((u - K_matrix[0, 2]) / K_matrix[0, 0])[None, :]
    rays[..., 1] = ((v - K_matrix[1, 2]) / K_matrix[1, 1])[:, None]
    return rays
