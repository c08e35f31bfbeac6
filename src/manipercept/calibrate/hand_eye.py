"""Flange-to-camera (eye-in-hand) calibration from checkerboard views taken by an arm (seed 004, II-A).

The paper calibrates the camera with Zhang's toolbox and then the flange-to-camera transform
with a closed-form hand-eye method. Here: the intrinsics from the views (or given), the board's
pose in each view by solvePnP, ``cv2.calibrateHandEye`` by each of three closed-form methods,
and the one whose transform best reprojects the board kept, with the board's pose in the base
frame averaged over the views (the laser calibration needs it).

Frames: base (the robot's), flange, camera (OpenCV axes), board (``BoardSpec``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from manipercept.calibrate.chessboard import CRITERIA, DISTORTION_MODELS, BoardSpec, find_corners
from manipercept.core.camera import CameraIntrinsics
from manipercept.core.se3 import invert, make_T
from manipercept.errors import InputError

# Three flange motions (four views) are the fewest that pin a hand-eye rotation down.
MIN_VIEWS = 4

# Tsai-Lenz and Park-Martin solve the rotation first, then the translation; Daniilidis both at
# once (dual quaternions). The one that reprojects the corners best is kept. On the test rig
# (3 seeds; exact flange poses, and with 0.2 or 0.5 mm / 0.02 or 0.05 deg of flange-pose error)
# the three land within 0.04 mm of one another, and the pick is at most 0.03 mm worse than the
# best.
#
# Not done: refining the transform and the board's base pose (and the intrinsics) jointly by
# least squares on the corners' reprojection error. With exact flange poses it helps (3 seeds:
# 0.06-0.23 mm -> 0.015-0.15 mm, 0.02-0.03 mm with the intrinsics), but with 0.2 mm / 0.02 deg
# of flange-pose error, as real arms have, it takes the error from 0.13-0.38 mm and 0.03 deg to
# 0.29-1.06 mm and 0.10-0.35 deg: the pixels then carry the arm's error as well, and fitting
# them spreads it into the transform.
HAND_EYE_METHODS = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "park": cv2.CALIB_HAND_EYE_PARK,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}

HandEyeView = tuple[str, np.ndarray, np.ndarray]
"""(name, grey or BGR image, (4, 4) T_base_flange of the arm when it took the image)."""


@dataclass(frozen=True)
class HandEyeCalibration:
    """A camera on the flange, calibrated.

    Attributes:
        intrinsics: the camera, estimated from the views or as given.
        T_flange_camera: (4, 4) camera pose in the flange frame.
        T_base_board: (4, 4) board pose in the base frame, estimated with it.
        method: the closed-form method kept, a key of ``HAND_EYE_METHODS``.
        method_residuals_px: mean reprojection error of each method's result, pixels: the
            board at its base pose averaged over the views, seen through each flange pose.
        reprojection_px: that error of the method kept.
        T_camera_board: (4, 4) board pose seen in each used view (solvePnP), by view name.
        rejected_views: (name, reason) of the views the calibration could not use.
    """

    intrinsics: CameraIntrinsics
    T_flange_camera: np.ndarray
    T_base_board: np.ndarray
    method: str
    method_residuals_px: dict[str, float]
    reprojection_px: float
    T_camera_board: dict[str, np.ndarray]
    rejected_views: list[tuple[str, str]]

    @property
    def used_views(self) -> list[str]:
        return list(self.T_camera_board)


def calibrate_hand_eye(
    views: Sequence[HandEyeView],
    board: BoardSpec,
    intrinsics: CameraIntrinsics | None = None,
    distortion: str = "k1k2",
) -> HandEyeCalibration:
    """Calibrates a flange camera from board images taken at known flange poses.

    Args:
        views: (name, image, T_base_flange) per view; the board fixed in the base frame.
        board: the checkerboard; one square count even and the other odd, so that its corner
            numbering is the same in every view.
        intrinsics: the camera's known intrinsics; None estimates them from the views
            (``cv2.calibrateCamera``, lens model ``distortion``).
        distortion: lens model of estimated intrinsics, a key of ``DISTORTION_MODELS``.

    Returns:
        The calibration; views where the board is not found are in ``rejected_views``.

    Raises:
        InputError: a symmetric board, an unknown lens model, or the board found in fewer than
            ``MIN_VIEWS`` views.
    """
    if board.columns % 2 == board.rows % 2:
        raise InputError("board", f"{board.columns}x{board.rows} squares look the same turned by half a turn, "
                         "so corner numbering may flip between views; use one even and one odd count")
    if distortion not in DISTORTION_MODELS:
        raise InputError("distortion", f"unknown model '{distortion}'; choose from {', '.join(DISTORTION_MODELS)}")
    names, corners, T_base_flange, rejected = [], [], [], []
    for name, image, T in views:
        found = find_corners(image, board)
        if found is None:
            rejected.append((name, "board not found"))
            continue
        names.append(name)
        corners.append(found.reshape(-1, 2).astype(np.float64))
        T_base_flange.append(np.asarray(T, dtype=np.float64))
    if len(names) < MIN_VIEWS:
        raise InputError("hand-eye views", f"board of {board.columns}x{board.rows} squares found in {len(names)} "
                         f"of {len(views)} views; need at least {MIN_VIEWS}")

    object_points = board.object_points().astype(np.float64)
    if intrinsics is None:
        height, width = views[0][1].shape[:2]
        _, K, dist, _, _ = cv2.calibrateCamera([object_points.astype(np.float32)] * len(names),
                                               [c.astype(np.float32) for c in corners], (width, height), None, None,
                                               flags=DISTORTION_MODELS[distortion], criteria=CRITERIA)
        intrinsics = CameraIntrinsics(K, width, height, dist.ravel())
    T_camera_board = [_board_pose(object_points, c, intrinsics) for c in corners]

    candidates = {}
    for method, flag in HAND_EYE_METHODS.items():
        R, t = cv2.calibrateHandEye([T[:3, :3] for T in T_base_flange], [T[:3, 3] for T in T_base_flange],
                                    [T[:3, :3] for T in T_camera_board], [T[:3, 3] for T in T_camera_board],
                                    method=flag)
        T_flange_camera = make_T(R, t)
        T_base_board = _mean_pose([Tf @ T_flange_camera @ Tc for Tf, Tc in zip(T_base_flange, T_camera_board)])
        errors = _reprojection_px(object_points, corners, T_base_flange, T_flange_camera, T_base_board, intrinsics)
        candidates[method] = (float(errors.mean()), T_flange_camera, T_base_board)
    method = min(candidates, key=lambda m: candidates[m][0])
    residual_px, T_flange_camera, T_base_board = candidates[method]
    return HandEyeCalibration(
        intrinsics=intrinsics, T_flange_camera=T_flange_camera, T_base_board=T_base_board, method=method,
        method_residuals_px={m: value[0] for m, value in candidates.items()}, reprojection_px=residual_px,
        T_camera_board=dict(zip(names, T_camera_board)), rejected_views=rejected)


def _board_pose(object_points: np.ndarray, corners: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
    """(4, 4) T_camera_board that best reprojects the corners (solvePnP, Levenberg-Marquardt)."""
    _, rvec, tvec = cv2.solvePnP(object_points, corners, intrinsics.K, intrinsics.distortion)
    return make_T(cv2.Rodrigues(rvec)[0], tvec.reshape(3))


def _mean_pose(poses: list[np.ndarray]) -> np.ndarray:
    """The chordal L2 mean of the rotations and the mean of the translations."""
    rotation = Rotation.from_matrix(np.stack([T[:3, :3] for T in poses])).mean().as_matrix()
    return make_T(rotation, np.mean([T[:3, 3] for T in poses], axis=0))


def _reprojection_px(object_points: np.ndarray, corners: list[np.ndarray], T_base_flange: list[np.ndarray],
                     T_flange_camera: np.ndarray, T_base_board: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
    """(views * corners,) pixel distances between the detected corners and the board at
    T_base_board projected through each flange pose and T_flange_camera."""
    errors = []
    for seen, T in zip(corners, T_base_flange):
        T_camera_board = invert(T @ T_flange_camera) @ T_base_board
        rvec = cv2.Rodrigues(T_camera_board[:3, :3])[0]
        projected = cv2.projectPoints(object_points, rvec, T_camera_board[:3, 3], intrinsics.K,
                                      intrinsics.distortion)[0]
        errors.append(np.linalg.norm(projected.reshape(-1, 2) - seen, axis=1))
    return np.concatenate(errors)

