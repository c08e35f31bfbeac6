"""Checkerboard stereo calibration and rectification (seed 003, sections 4.1.1 and 5.2).

Each camera is calibrated alone first, then the pair together; the result keeps OpenCV's
conventions (x_right = R x_left + T, metres) and the paper's accuracy measure, the mean
Euclidean reprojection error over every corner of both cameras.
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal

import cv2
import numpy as np

from manipercept.core.config import Range
from manipercept.core.files import atomic_path, atomic_write_json, is_finite_number, read_json_object
from manipercept.errors import InputError
from manipercept.io.images import MAX_IMAGE_PIXELS
from manipercept.io.intrinsics import intrinsics_problem

# Corner detectors, tried in this order on every image until one finds the whole board. The
# classic detector with a 2x-upsampled cornerSubPix is the fast path; the SB detector finds
# boards it misses (strong blur, uneven light), EXHAUSTIVE only where SB alone fails. Measured
# on OpenCV's 13 real pairs (640 x 480, 26 images, one thread): classic 26 found in 0.3 s, SB
# with ACCURACY 26 in 7.7 s, SB with EXHAUSTIVE | ACCURACY 25 in 13.7 s, SB without flags 22.
Detector = Literal["classic", "sb", "sb-exhaustive"]
DETECTORS: tuple[Detector, ...] = ("classic", "sb", "sb-exhaustive")
SB_FLAGS = {"sb": cv2.CALIB_CB_ACCURACY, "sb-exhaustive": cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY}
# OpenCV's defaults. Without FAST_CHECK: on the 26 real images (all with the board) it doubles
# the detector's time (0.80 s against 0.43 s), and an image that shows a board of another size
# takes 0.19-0.20 s with or without it; a blank image is rejected at once either way.
CLASSIC_FLAGS = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE

# cornerSubPix's half window, as a fraction of the view's smallest corner spacing, on the image
# upsampled 2x (bilinear). Mean corner error on rendered boards (16 views, against the truth):
# 0.043 px at 512 px (SB with ACCURACY 0.072, the tutorials' fixed 11 px half window 0.064),
# 0.022 px at 1024 px (SB 0.022, 11 px 0.034) and, 9 x 7 squares, 0.016 px at 2048 px (SB 0.022,
# 9.4 s an image against 74 ms); without the upsampling 0.047 and 0.033 px at 512 and 1024 px.
# Stereo RMS on the 13 real pairs 0.204 px (SB 0.260, 11 px 0.452); there larger windows fail:
# 0.4 gives 0.237 px, 0.5 moves some corners 4-11 px (RMS 1.2 px), so 0.35 keeps a margin.
SUBPIX_WINDOW_FRACTION = 0.35
SUBPIX_UPSAMPLE = 2
SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-4)
# Long side of the image the board-size check reads (BoardSizeError).
SIZE_CHECK_PX = 1024

# The radial/tangential terms each model estimates; "k1k2" is the paper's (two radial terms).
DISTORTION_MODELS = {
    "k1k2": cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST,
    "k1k2k3": cv2.CALIB_ZERO_TANGENT_DIST,
    "k1k2p1p2k3": 0,
}

MIN_VIEWS = 3
CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)

# Refining both cameras' intrinsics jointly with the pair (the mono results as the start) or
# keeping them fixed: on the test rig (1024 px, 24 views, 4 seeds) the joint refinement leaves
# 0.0031 deg of rotation error against 0.0047 (what aligns the rectified rows), 0.015 % of
# focal error against 0.018 %, 0.006 mm of baseline error against 0.001, and a reprojection
# error 1e-4 px lower.
STEREO_FLAGS = cv2.CALIB_USE_INTRINSIC_GUESS

# alpha = 0 zooms each rectified view until every pixel has a source pixel, so a matcher never
# sees black wedges without image (alpha = 1 keeps them; -1 is OpenCV's unspecified default).
# A near-parallel rig loses little: 1.3 % of the focal length on the test rig (k1 = -0.02).
RECTIFY_ALPHA = 0.0

# A baseline below this fraction of the board's square is no stereo pair: the same camera's
# images given twice (a real rig's baseline is tens of squares, 0.5-20 at the least).
MIN_BASELINE_SQUARES = 1e-3
# The same for a calibration read from a file, which names no board: 0.1 mm.
MIN_BASELINE_M = 1e-4


@dataclass(frozen=True)
class BoardSpec:
    """A checkerboard of ``columns`` x ``rows`` squares.

    Board frame: origin at the first inner corner, x along the columns, y along the rows,
    z = x cross y (away from a camera that reads the board). The square beyond the first
    corner, (0, 0), is white; findChessboardCornersSB numbers the corners from there. With one
    count even and the other odd (e.g. 10 x 7) the board has no half-turn symmetry, so that
    numbering is tied to the board whatever its roll in the image.

    Attributes:
        columns: squares along the board's x axis.
        rows: squares along the board's y axis.
        square: side of one square, metres.
        margin_squares: width of the white border around the squares, in squares.
    """

    columns: Annotated[int, Range(3, 100)]
    rows: Annotated[int, Range(3, 100)]
    square: Annotated[float, Range(0.001, 1.0)]
    margin_squares: Annotated[float, Range(0.0, 10.0)] = 1.0

    def __post_init__(self) -> None:
        if self.columns < 3 or self.rows < 3 or self.square <= 0:
            raise ValueError(f"a board needs at least 3x3 squares of positive size, got {self}")

    @property
    def inner_corners(self) -> tuple[int, int]:
        """OpenCV's pattern size: (inner corners per row, inner corners per column)."""
        return self.columns - 1, self.rows - 1

    def object_points(self) -> np.ndarray:
        """(N, 3) float32 inner corners in the board frame (z = 0), row by row, x fastest."""
        cols, rows = self.inner_corners
        x, y = np.meshgrid(np.arange(cols), np.arange(rows))
        points = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)]) * self.square
        return points.astype(np.float32)

    def outline(self) -> np.ndarray:
        """(4, 3) corners of the whole board, white border included, in the board frame."""
        border = (1.0 + self.margin_squares) * self.square
        x0, y0 = -border, -border
        x1 = (self.columns - 2) * self.square + border
        y1 = (self.rows - 2) * self.square + border
        return np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]], dtype=np.float64)


@dataclass(frozen=True)
class StereoCalibration:
    """Calibrated stereo pair and its rectification.

    Attributes:
        image_size: (width, height) of both cameras' images, pixels.
        K_left: (3, 3) left camera matrix.
        dist_left: (5,) left distortion k1, k2, p1, p2, k3.
        K_right: (3, 3) right camera matrix.
        dist_right: (5,) right distortion.
        R: (3, 3) rotation, x_right = R x_left + T (OpenCV's stereoCalibrate).
        T: (3,) translation, metres.
        rms_px: stereoCalibrate's RMS reprojection error, pixels.
        mean_reprojection_px: mean Euclidean reprojection error over all corners of both
            cameras, pixels (the paper's measure).
        per_view_px: that mean for each used view, in ``used_views`` order.
        used_views: names of the pairs the calibration used.
        view_detectors: (left, right) name of the detector (one of ``DETECTORS``) that found
            the board in each used pair's images, in ``used_views`` order.
        rejected_views: (name, reason) of the pairs it could not use.
        R1: (3, 3) rotation of the left camera frame into the rectified left frame.
        R2: (3, 3) the same for the right camera.
        P1: (3, 4) projection of the rectified left camera (rectified left frame).
        P2: (3, 4) projection of the rectified right camera, P2[0, 3] = -focal * baseline.
        Q: (4, 4) disparity-to-depth matrix of cv2.reprojectImageTo3D.
        maps_left: cv2.remap maps of the left image: (H, W, 2) int16 source pixels and (H, W)
            uint16 interpolation-table indices.
        maps_right: the same for the right image.
    """

    image_size: tuple[int, int]
    K_left: np.ndarray
    dist_left: np.ndarray
    K_right: np.ndarray
    dist_right: np.ndarray
    R: np.ndarray
    T: np.ndarray
    rms_px: float
    mean_reprojection_px: float
    per_view_px: list[float]
    used_views: list[str]
    view_detectors: list[tuple[str, str]]
    rejected_views: list[tuple[str, str]]
    R1: np.ndarray
    R2: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    Q: np.ndarray
    maps_left: tuple[np.ndarray, np.ndarray] = field(repr=False, compare=False)
    maps_right: tuple[np.ndarray, np.ndarray] = field(repr=False, compare=False)

    @property
    def baseline(self) -> float:
        """Distance between the two optical centers, metres."""
        return float(np.linalg.norm(self.T))

    @property
    def focal_px(self) -> float:
        """Focal length of the rectified pair: depth = focal_px * baseline / disparity."""
        return float(self.P1[0, 0])

    def to_json(self, path: str | Path) -> Path:
        """Writes the parameters to ``path`` and the rectification maps beside it.

        The maps (6 bytes a pixel and camera: 50 MB at 2048 x 2048) go to ``<stem>.maps.npz``,
        whose file name the JSON records under ``maps``; both files are written atomically.
        """
        path = Path(path)
        maps_path = _maps_path(path)
        with atomic_path(maps_path) as tmp:
            np.savez(tmp, left_xy=self.maps_left[0], left_interpolation=self.maps_left[1],
                     right_xy=self.maps_right[0], right_interpolation=self.maps_right[1])
        data = {key: getattr(self, key) for key in _ARRAY_SHAPES}
        data |= {
            "image_size": list(self.image_size),
            "rms_px": self.rms_px,
            "mean_reprojection_px": self.mean_reprojection_px,
            "per_view_px": self.per_view_px,
            "used_views": self.used_views,
            "view_detectors": [list(pair) for pair in self.view_detectors],
            "rejected_views": [list(view) for view in self.rejected_views],
            "baseline_m": self.baseline,
            "focal_px": self.focal_px,
            "maps": maps_path.name,
        }
        return atomic_write_json(path, data)

    @classmethod
    def from_json(cls, path: str | Path) -> StereoCalibration:
        """Reads a calibration written by ``to_json``; rebuilds the maps if their file is gone.

        Raises:
            InputError: the file is missing, not JSON, lacks a key, holds a malformed value
                (null or non-numeric entries of K, D, R, T, P, an image size that is not two
                positive integers), a camera matrix that does not fit its images
                (``io/intrinsics.py: intrinsics_problem``), a rotation that is none, a
                baseline below ``MIN_BASELINE_M``, or a maps file that cannot be read.
        """
        path = Path(path)
        data = read_json_object(path, "a calibration (a JSON object)")
        missing = [key for key in (*_ARRAY_SHAPES, *_OTHER_KEYS) if key not in data]
        if missing:
            raise InputError(path, f"missing key '{missing[0]}'")
        arrays = {key: _array(data, key, shape, path) for key, shape in _ARRAY_SHAPES.items()}
        width, height = _image_size(data["image_size"], path)
        try:
            rms_px = float(data["rms_px"])
            mean_reprojection_px = float(data["mean_reprojection_px"])
            per_view_px = [float(value) for value in data["per_view_px"]]
            used_views = [str(name) for name in data["used_views"]]
            # Written since the detectors became a cascade; older files did not record them.
            view_detectors = [(str(left), str(right)) for left, right in
                              data.get("view_detectors", [("unknown", "unknown")] * len(used_views))]
            rejected_views = [(str(name), str(reason)) for name, reason in data["rejected_views"]]
        except (TypeError, ValueError) as error:
            raise InputError(path, f"malformed calibration value ({error})") from None
        _check_cameras(arrays, (width, height), MIN_BASELINE_M, path)
        for key in ("R", "R1", "R2"):
            R = arrays[key]
            if not (np.allclose(R.T @ R, np.eye(3), atol=1e-6) and np.linalg.det(R) > 0):
                raise InputError(path, f"'{key}' is not a rotation matrix (orthonormal, determinant +1)")
        maps_name = data.get("maps", _maps_path(path).name)
        if not isinstance(maps_name, str) or Path(maps_name).name != maps_name or maps_name in (".", ".."):
            raise InputError(path, f"'maps' must be the name of a file beside the calibration, got {maps_name!r}")
        maps_path = path.with_name(maps_name)
        if maps_path.is_file():
            maps_left, maps_right = _read_maps(maps_path, (width, height))
        else:
            maps_left, maps_right = _rectification_maps(arrays, (width, height))
        return cls(image_size=(width, height), **arrays, rms_px=rms_px, mean_reprojection_px=mean_reprojection_px,
                   per_view_px=per_view_px, used_views=used_views, view_detectors=view_detectors,
                   rejected_views=rejected_views,
                   maps_left=maps_left, maps_right=maps_right)


class BoardSizeError(InputError):
    """No image shows the board given, but one shows a board with one more square each way.

    Attributes:
        given: the board asked for.
        found: the board seen: ``given``'s counts were its inner corners.
        image: name of the image it was seen in.
    """

    def __init__(self, given: BoardSpec, found: BoardSpec, image: str) -> None:
        self.given, self.found, self.image = given, found, image
        super().__init__("board", f"found a {found.columns}x{found.rows}-square board in {image}: a board is "
                         f"counted in squares, not inner corners (given {given.columns}x{given.rows})")


def detect_corners(image: np.ndarray, board: BoardSpec, detector: Detector) -> np.ndarray | None:
    """Inner corners of ``board`` found by one detector.

    Args:
        image: grey (H, W) or BGR (H, W, 3).
        board: the checkerboard.
        detector: "classic" (findChessboardCorners, then cornerSubPix on the image upsampled
            2x), "sb" (findChessboardCornersSB with ACCURACY) or "sb-exhaustive" (and
            EXHAUSTIVE).

    Returns:
        (N, 1, 2) float32 pixels in ``board.object_points()`` order, numbered alike by every
        detector (on a symmetric board, up to its symmetry), or None if the whole board is not
        found.
    """
    grey = _grey(image)
    if detector == "classic":
        found, corners = cv2.findChessboardCorners(grey, board.inner_corners, flags=CLASSIC_FLAGS)
        if not found:
            return None
        corners = _refine_corners(grey, corners.reshape(-1, 2), board)
    else:
        found, corners = cv2.findChessboardCornersSB(grey, board.inner_corners, flags=SB_FLAGS[detector])
        if not found:
            return None
    return _number_from_white(grey, corners.reshape(-1, 2).astype(np.float32), board).reshape(-1, 1, 2)


def find_corners(image: np.ndarray, board: BoardSpec) -> np.ndarray | None:
    """Inner corners of ``board`` by the first of ``DETECTORS`` that finds it.

    Returns:
        (N, 1, 2) float32 pixels as ``detect_corners``, or None if no detector finds the board.
    """
    for detector in DETECTORS:
        corners = detect_corners(image, board, detector)
        if corners is not None:
            return corners
    return None


def calibrate_stereo(
    pairs: list[tuple[str, np.ndarray, np.ndarray]],
    board: BoardSpec,
    distortion: str = "k1k2",
) -> StereoCalibration:
    """Calibrates a stereo pair from checkerboard views and computes its rectification.

    Args:
        pairs: (name, left image, right image) per view; grey or BGR, all of one size.
        board: the checkerboard.
        distortion: lens model, a key of ``DISTORTION_MODELS``.

    Returns:
        The calibration; pairs where the board is not found in both images are listed in
        ``rejected_views`` with the reason.

    Raises:
        InputError: unknown distortion model, images of different sizes, the board found in
            both images of fewer than ``MIN_VIEWS`` pairs, or a baseline below
            ``MIN_BASELINE_SQUARES`` of a square (the same camera's images as both).
        BoardSizeError: no image shows ``board`` but one shows a board with one more square
            each way (its inner corners were given as its squares).
    """
    if distortion not in DISTORTION_MODELS:
        raise InputError("distortion", f"unknown model '{distortion}'; choose from {', '.join(DISTORTION_MODELS)}")
    image_size = _common_size(pairs)
    used, detectors, rejected, left_points, right_points = _corners_of_pairs(pairs, board)
    if len(used) < MIN_VIEWS:
        raise InputError("calibration images", f"board of {board.columns}x{board.rows} squares found in both "
                         f"images of {len(used)} of {len(pairs)} pairs; need at least {MIN_VIEWS}")

    object_points = [board.object_points()] * len(used)
    flags = DISTORTION_MODELS[distortion]
    # Each camera alone first: the joint optimisation started from nothing is prone to local
    # minima (OpenCV's advice), and the mono estimates are its starting point.
    _, K_left, dist_left, _, _ = cv2.calibrateCamera(object_points, left_points, image_size, None, None,
                                                     flags=flags, criteria=CRITERIA)
    _, K_right, dist_right, _, _ = cv2.calibrateCamera(object_points, right_points, image_size, None, None,
                                                       flags=flags, criteria=CRITERIA)
    # The stubs type R and T as inputs; None asks OpenCV to allocate them (they are outputs).
    joint = cv2.stereoCalibrateExtended(  # type: ignore[call-overload]
        object_points, left_points, right_points, K_left, dist_left, K_right, dist_right, image_size,
        None, None, flags=flags | STEREO_FLAGS, criteria=CRITERIA)
    rms, K_left, dist_left, K_right, dist_right, R, T, _, _, rvecs, tvecs, _ = joint
    dist_left, dist_right, T = dist_left.ravel(), dist_right.ravel(), T.ravel()

    per_view = []
    for seen_left, seen_right, rvec, tvec in zip(left_points, right_points, rvecs, tvecs):
        # The right camera sees the board at T_right_board = [R | T] T_left_board.
        rvec_right = cv2.Rodrigues(R @ cv2.Rodrigues(rvec)[0])[0]
        tvec_right = R @ tvec.reshape(3) + T
        errors = np.concatenate([
            _reprojection_errors(board.object_points(), seen_left, rvec, tvec, K_left, dist_left),
            _reprojection_errors(board.object_points(), seen_right, rvec_right, tvec_right, K_right, dist_right),
        ])
        per_view.append(float(errors.mean()))

    R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(K_left, dist_left, K_right, dist_right, image_size, R,
                                                T.reshape(3, 1), flags=cv2.CALIB_ZERO_DISPARITY,
                                                alpha=RECTIFY_ALPHA)
    arrays = dict(K_left=K_left, dist_left=dist_left, K_right=K_right, dist_right=dist_right,
                  R=R, T=T, R1=R1, R2=R2, P1=P1, P2=P2, Q=Q)
    _check_cameras(arrays, image_size, MIN_BASELINE_SQUARES * board.square, "calibration images")
    maps_left, maps_right = _rectification_maps(arrays, image_size)
    return StereoCalibration(
        image_size=image_size, **arrays, rms_px=float(rms),
        # Every view has the same number of corners, so the mean of the view means is the
        # mean over all corners.
        mean_reprojection_px=float(np.mean(per_view)), per_view_px=per_view,
        used_views=used, view_detectors=detectors, rejected_views=rejected, maps_left=maps_left, maps_right=maps_right)


_ARRAY_SHAPES = {
    "K_left": (3, 3), "dist_left": (5,), "K_right": (3, 3), "dist_right": (5,), "R": (3, 3), "T": (3,),
    "R1": (3, 3), "R2": (3, 3), "P1": (3, 4), "P2": (3, 4), "Q": (4, 4),
}
_OTHER_KEYS = ("image_size", "rms_px", "mean_reprojection_px", "per_view_px", "used_views", "rejected_views")


def _reprojection_errors(board_points: np.ndarray, corners: np.ndarray, rvec: np.ndarray, tvec: np.ndarray,
                         K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """(N,) distances in pixels between detected corners and the board projected at its pose."""
    projected = cv2.projectPoints(board_points, rvec, tvec, K, dist)[0]
    return np.linalg.norm(projected.reshape(-1, 2) - corners.reshape(-1, 2), axis=1)


def _maps_path(json_path: Path) -> Path:
    return json_path.with_name(f"{json_path.stem}.maps.npz")


def _array(data: dict, key: str, shape: tuple[int, ...], path: Path) -> np.ndarray:
    """``data[key]`` as a float64 array of ``shape``; every entry a finite JSON number."""
    try:
        value = np.array(data[key], dtype=object)
    except ValueError:  # lists nested unevenly
        value = np.empty(0, dtype=object)
    if value.shape != shape or not all(map(is_finite_number, value.flat)):
        expected = f"a list of {shape[0]}" if len(shape) == 1 else f"a {'x'.join(map(str, shape))} array of"
        raise InputError(path, f"'{key}' must be {expected} finite numbers, got {data[key]!r}")
    return value.astype(np.float64)


def _image_size(value: object, path: Path) -> tuple[int, int]:
    """(width, height) from ``[width, height]``: positive integers, at most MAX_IMAGE_PIXELS."""
    if not (isinstance(value, list) and len(value) == 2
            and all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in value)):
        raise InputError(path, f"'image_size' must be [width, height], two positive integers, got {value!r}")
    width, height = value
    if width * height > MAX_IMAGE_PIXELS:
        raise InputError(path, f"'image_size' {width}x{height} is more than the {MAX_IMAGE_PIXELS // 1_000_000} "
                               "megapixels of any camera")
    return width, height


def _check_cameras(arrays: dict, image_size: tuple[int, int], min_baseline: float, source: str | Path) -> None:
    """Raises InputError naming ``source`` unless the baseline, as calibrated (T) and as
    rectified (P2), is at least ``min_baseline`` and every camera matrix fits the images."""
    baseline = float(np.linalg.norm(arrays["T"]))
    if not baseline >= min_baseline:
        raise InputError(source, f"baseline is {baseline * 1e3:.3g} mm, less than {min_baseline * 1e3:.3g} mm: "
                                 "the left and right images are the same camera's, not a stereo pair")
    for key in ("K_left", "K_right", "P1", "P2"):
        problem = intrinsics_problem(arrays[key][:3, :3], *image_size)
        if problem is not None:
            raise InputError(source, f"{key}: {problem}")
    rectified = 0.0 - arrays["P2"][0, 3] / arrays["P2"][0, 0]  # 0.0 - x: no "-0 mm"
    if not rectified >= min_baseline:
        raise InputError(source, f"P2 gives a rectified baseline of {rectified * 1e3:.3g} mm (P2[0, 3] = "
                                 f"-focal * baseline), expected at least {min_baseline * 1e3:.3g} mm")


def _rectification_maps(arrays: dict, image_size: tuple[int, int]) -> tuple[tuple, tuple]:
    # Fixed-point maps: half the size of float32 ones, faster to remap, and no less exact,
    # since remap quantises float maps to the same 1/32 pixel for INTER_LINEAR.
    maps_left, maps_right = (
        cv2.initUndistortRectifyMap(arrays[f"K_{side}"], arrays[f"dist_{side}"], arrays[R], arrays[P],
                                    image_size, cv2.CV_16SC2)
        for side, R, P in (("left", "R1", "P1"), ("right", "R2", "P2"))
    )
    return maps_left, maps_right


def _read_maps(path: Path, image_size: tuple[int, int]) -> tuple[tuple, tuple]:
    width, height = image_size
    try:
        # Opened here: np.load leaks its own handle when the zip is corrupt (a ResourceWarning on stderr).
        with path.open("rb") as stream, np.load(stream) as maps:
            maps_left = (maps["left_xy"], maps["left_interpolation"])
            maps_right = (maps["right_xy"], maps["right_interpolation"])
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as error:
        raise InputError(path, f"cannot read rectification maps ({error})") from None
    expected = (((height, width, 2), np.int16), ((height, width), np.uint16))
    if any((m.shape, m.dtype) != layout for pair in (maps_left, maps_right) for m, layout in zip(pair, expected)):
        raise InputError(path, f"rectification maps do not fit the calibration's {width}x{height} images "
                               "((H, W, 2) int16 and (H, W) uint16 each)")
    return maps_left, maps_right


def _grey(image: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image


def _common_size(pairs: list[tuple[str, np.ndarray, np.ndarray]]) -> tuple[int, int]:
    """(width, height) shared by every image."""
    if not pairs:
        raise InputError("calibration images", "no image pairs given")
    height, width = pairs[0][1].shape[:2]
    for name, left, right in pairs:
        for side, image in (("left", left), ("right", right)):
            if image.shape[:2] != (height, width):
                raise InputError(name, f"{side} image is {image.shape[1]}x{image.shape[0]}, "
                                 f"the first left image is {width}x{height}")
    return width, height


def _corners_of_pairs(
    pairs: list[tuple[str, np.ndarray, np.ndarray]], board: BoardSpec
) -> tuple[list, list, list, list, list]:
    """Names of the pairs with the board in both images, the (left, right) detectors that
    found it, (name, reason) of the other pairs, and the (N, 1, 2) corners of the used pairs in
    the left and right images, numbered alike.

    Each detector of ``DETECTORS`` runs on every image the ones before it missed: the slow SB
    detector only sees the few images the classic one cannot read. While the classic detector
    has found the board in no image yet, each image it misses is checked for the board with
    one more square each way (``BoardSizeError``), before any slow detector runs: given a
    10 x 7-square board as 9 x 6, the SB detector would spend seconds an image and find 8 x 5
    sub-grids of the real board in some, a calibration of the wrong board.
    """
    images = [((name, side), _grey(image)) for name, left, right in pairs
              for side, image in (("left", left), ("right", right))]
    found: dict[tuple[str, str], tuple[np.ndarray, str]] = {}
    for detector in DETECTORS:
        for key, grey in images:
            if key in found:
                continue
            corners = detect_corners(grey, board, detector)
            if corners is not None:
                found[key] = (corners, detector)
            elif detector == "classic" and not found:
                _refuse_inner_corner_count(grey, board, key[0])

    used, detectors, rejected, left_points, right_points = [], [], [], [], []
    for name, _, _ in pairs:
        left, right = found.get((name, "left")), found.get((name, "right"))
        if left is None or right is None:
            unseen = [side for side, seen in (("left", left), ("right", right)) if seen is None]
            images_word = "image" if len(unseen) == 1 else "images"
            rejected.append((name, f"board not found in the {' and '.join(unseen)} {images_word}"))
            continue
        used.append(name)
        detectors.append((left[1], right[1]))
        left_points.append(left[0])
        right_points.append(_align_corner_order(right[0], left[0], board))
    return used, detectors, rejected, left_points, right_points


def _refuse_inner_corner_count(grey: np.ndarray, board: BoardSpec, name: str) -> None:
    """Raises ``BoardSizeError`` if ``grey`` shows a board one square larger each way.

    Refused rather than accepted: a board with one more square each way may be another board
    in view, and the square size given was measured for the board the user meant; a calibration
    of a board other than the one asked for would also be recorded under a wrong command line.
    The error names the exact fix. The check runs on the image downscaled to at most
    ``SIZE_CHECK_PX`` on its long side, where the classic detector takes milliseconds.
    """
    scale = max(1, int(np.ceil(max(grey.shape) / SIZE_CHECK_PX)))
    small = cv2.resize(grey, None, fx=1 / scale, fy=1 / scale, interpolation=cv2.INTER_AREA) if scale > 1 else grey
    larger = BoardSpec(board.columns + 1, board.rows + 1, board.square, board.margin_squares)
    if cv2.findChessboardCorners(small, larger.inner_corners, flags=CLASSIC_FLAGS)[0]:
        raise BoardSizeError(board, larger, name)


def _refine_corners(grey: np.ndarray, corners: np.ndarray, board: BoardSpec) -> np.ndarray:
    """(N, 2) corners refined by cornerSubPix on the board's region upsampled 2x.

    The half window is ``SUBPIX_WINDOW_FRACTION`` of the smallest spacing of neighbouring
    corners in this view, so it never reaches the next corner, however near or slanted the
    board. Only the region the windows cover is upsampled.
    """
    cols, rows = board.inner_corners
    grid = corners.reshape(rows, cols, 2)
    spacing = min(np.linalg.norm(np.diff(grid, axis=axis), axis=2).min() for axis in (0, 1))
    half = max(2, int(SUBPIX_WINDOW_FRACTION * spacing))
    height, width = grey.shape
    margin = half + 2
    x0, y0 = (max(0, int(np.floor(v)) - margin) for v in corners.min(axis=0))
    x1, y1 = (min(limit, int(np.ceil(v)) + margin + 1) for v, limit in zip(corners.max(axis=0), (width, height)))
    up = SUBPIX_UPSAMPLE
    region = cv2.resize(grey[y0:y1, x0:x1], None, fx=up, fy=up, interpolation=cv2.INTER_LINEAR)
    # cv2.resize maps source pixel center x to up * x + (up - 1) / 2.
    offset = np.array([x0, y0], np.float32)
    start = ((corners - offset) * up + (up - 1) / 2).astype(np.float32).reshape(-1, 1, 2)
    refined = cv2.cornerSubPix(region, start, (half * up, half * up), (-1, -1), SUBPIX_CRITERIA)
    return (refined.reshape(-1, 2) - (up - 1) / 2) / up + offset


def _number_from_white(grey: np.ndarray, corners: np.ndarray, board: BoardSpec) -> np.ndarray:
    """(N, 2) corners renumbered as findChessboardCornersSB numbers them.

    SB numbers so that the board's x axis (along a row) turned to its y axis (down the
    columns) is clockwise in the image (z away from the camera) and the square between the
    first four corners is white; the classic detector numbers from a black square. A mirrored
    numbering is reversed along the rows; then a board without half-turn symmetry is turned by
    half a turn if its first square is the darker kind (the mean grey of all squares of each
    color, read at their centers, decides).
    """
    cols, rows = board.inner_corners
    grid = corners.reshape(rows, cols, 2)
    along_row, down_column = grid[0, -1] - grid[0, 0], grid[-1, 0] - grid[0, 0]
    if along_row[0] * down_column[1] - along_row[1] * down_column[0] < 0:
        grid = grid[:, ::-1]
    if (cols + rows) % 2 == 1:
        centers = (grid[:-1, :-1] + grid[1:, :-1] + grid[:-1, 1:] + grid[1:, 1:]) / 4
        levels = cv2.remap(grey.astype(np.float32), np.ascontiguousarray(centers[..., 0]),
                           np.ascontiguousarray(centers[..., 1]), cv2.INTER_LINEAR)
        first_color = (np.add.outer(np.arange(rows - 1), np.arange(cols - 1)) % 2) == 0
        if levels[first_color].mean() < levels[~first_color].mean():
            grid = grid[::-1, ::-1]
    return np.ascontiguousarray(grid.reshape(-1, 2))


def _align_corner_order(corners: np.ndarray, reference: np.ndarray, board: BoardSpec) -> np.ndarray:
    """``corners`` renumbered to match ``reference`` where the board is symmetric.

    A board that maps onto itself under a half turn (both square counts odd or both even) or a
    quarter turn (square) lets the detector start its numbering at a different corner in each
    image. The two views of a near-parallel rig differ by little more than a shift, so of the
    numberings the board allows, the one whose centered corners lie closest to the reference's
    is the true one.
    """
    cols, rows = board.inner_corners
    grid = np.arange(cols * rows).reshape(rows, cols)
    turns = (0, 1, 2, 3) if cols == rows else (0, 2)
    centered_reference = reference - reference.mean(axis=0)
    candidates = [corners[np.rot90(grid, k).ravel()] for k in turns]
    residuals = [np.abs(c - c.mean(axis=0) - centered_reference).sum() for c in candidates]
    return candidates[int(np.argmin(residuals))]
