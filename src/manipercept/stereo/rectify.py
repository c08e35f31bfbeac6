"""Rectification of a calibrated stereo pair: rows of the two images become epipolar lines.

The rectified left camera shares the original left camera's center and is rotated by R1
(x_rectleft = R1 x_left); its pinhole has no distortion and the right one sits at +baseline
along its x axis, so a point at depth Z has disparity u_left - u_right = f * baseline / Z.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np

from manipercept.calibrate.chessboard import StereoCalibration
from manipercept.core.camera import CameraIntrinsics
from manipercept.core.records import Detection
from manipercept.core.se3 import make_T
from manipercept.errors import InputError


class Rectifier:
    """Remaps image pairs of one calibrated rig into its rectified views.

    Attributes:
        intrinsics: the rectified left camera (from P1, no distortion).
        baseline: distance of the rectified right camera along the left's x axis, metres.
        T_left_rectleft: (4, 4) maps rectified-left-camera coordinates into the original
            left camera frame (rotation R1^T).
    """

    def __init__(self, calibration: StereoCalibration) -> None:
        self.calibration = calibration
        width, height = calibration.image_size
        self.intrinsics = CameraIntrinsics(calibration.P1[:3, :3], width, height)
        self.baseline = float(-calibration.P2[0, 3] / calibration.P2[0, 0])
        self.T_left_rectleft = make_T(calibration.R1.T)

    def rectify(self, left: np.ndarray, right: np.ndarray,
                rows: tuple[int, int] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Rectified (left, right) of a pair of (H, W) or (H, W, C) images (bilinear).

        Args:
            left, right: the pair as the cameras give it.
            rows: (r0, r1): remap only these rectified rows and leave the rest 0 — matching
                a detection needs its rows only (at 2048 px a full pair costs ~40 ms).

        Raises:
            InputError: an image does not have the calibration's size.
        """
        self.check_size((left.shape[1], left.shape[0]), "left image")
        self.check_size((right.shape[1], right.shape[0]), "right image")
        if rows is None:
            return (cv2.remap(left, *self.calibration.maps_left, cv2.INTER_LINEAR),
                    cv2.remap(right, *self.calibration.maps_right, cv2.INTER_LINEAR))
        r0, r1 = max(int(rows[0]), 0), min(int(rows[1]), self.calibration.image_size[1])
        rectified = []
        for image, (map_xy, map_fraction) in ((left, self.calibration.maps_left), (right, self.calibration.maps_right)):
            out = np.zeros(image.shape, image.dtype)  # calloc: pages outside the rows stay untouched
            if r1 > r0:
                out[r0:r1] = cv2.remap(image, map_xy[r0:r1], map_fraction[r0:r1], cv2.INTER_LINEAR)
            rectified.append(out)
        return rectified[0], rectified[1]

    def rectify_left_window(self, left: np.ndarray, window: tuple[int, int, int, int]) -> np.ndarray:
        """The rectified left view's pixels in ``window`` (x0, y0, x1, y1, clipped), remapping
        only those: a detection's colour without rectifying a whole colour frame."""
        self.check_size((left.shape[1], left.shape[0]), "left image")
        width, height = self.calibration.image_size
        x0, y0, x1, y1 = max(window[0], 0), max(window[1], 0), min(window[2], width), min(window[3], height)
        map_xy, map_fraction = self.calibration.maps_left
        return cv2.remap(left, map_xy[y0:y1, x0:x1], map_fraction[y0:y1, x0:x1], cv2.INTER_LINEAR)

    def rectify_detection(self, detection: Detection) -> Detection:
        """A detection of the original left image in the rectified left view: the box that
        bounds its outline's undistorted, rotated points (9 per side), the mask remapped.

        Raises:
            InputError: the mask does not have the calibration's size.
        """
        calibration = self.calibration
        x0, y0, x1, y1 = detection.box
        outline = np.array([[x, y] for x in np.linspace(x0, x1, 9) for y in (y0, y1)]
                           + [[x, y] for y in np.linspace(y0, y1, 9) for x in (x0, x1)], dtype=np.float64)
        mapped = cv2.undistortPoints(outline.reshape(-1, 1, 2), calibration.K_left, calibration.dist_left,
                                     R=calibration.R1, P=calibration.P1).reshape(-1, 2)
        mask = None
        if detection.mask is not None:
            self.check_size((detection.mask.shape[1], detection.mask.shape[0]), f"mask of '{detection.label}'")
            mask = self.rectify_mask(detection.mask)
        return dataclasses.replace(detection, box=np.concatenate([mapped.min(axis=0), mapped.max(axis=0)]), mask=mask)

    def rectify_mask(self, mask_left: np.ndarray) -> np.ndarray:
        """A left-image mask or label image in the rectified left view (nearest, 0 outside).

        Raises:
            InputError: the mask does not have the calibration's size.
        """
        self.check_size((mask_left.shape[1], mask_left.shape[0]), "left mask")
        # remap has no bool images and would blend labels; nearest on uint8/int keeps them.
        source = mask_left.astype(np.uint8) if mask_left.dtype == bool else mask_left
        mapped = cv2.remap(source, *self.calibration.maps_left, cv2.INTER_NEAREST,
                           borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        return mapped.astype(bool) if mask_left.dtype == bool else mapped

    def check_size(self, image_size: tuple[int, int], source: str | Path) -> None:
        """Raises InputError naming ``source`` if ``image_size`` (width, height) is not the
        calibration's."""
        width, height = self.calibration.image_size
        if tuple(image_size) != (width, height):
            raise InputError(source, f"image is {image_size[0]}x{image_size[1]}, calibration is {width}x{height}")
