"""Stereo calibration and rectification (seed 003, Sec. 4.1.1, 5.2): a simulated rig with known
intrinsics, distortion and extrinsics is calibrated from rendered checkerboard views; OpenCV's
13 real pairs (../shared/realdata) against OpenCV's tutorial calibration."""

import argparse
import json
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from manipercept.calibrate import BoardSpec, StereoCalibration, calibrate_stereo, find_corners
from manipercept.calibrate.chessboard import BoardSizeError, detect_corners
from manipercept.commands.calibrate import add_parser
from manipercept.core.camera import CameraIntrinsics
from manipercept.core.se3 import apply, invert, make_T, rotation_angle, rotation_from_axis_angle
from manipercept.errors import InputError
from manipercept.sim.calibration_board import random_board_poses, render_board
from manipercept.stereo import Rectifier

# The paper's rig (f ~ 2472 px at 2048 x 2048, baseline 63.5 mm, 8 x 8 squares) at half the
# resolution, so 21 pairs render and calibrate in about 15 s.
SIZE = 1024
BASELINE = 0.0635
BOARD = BoardSpec(columns=8, rows=8, square=0.03)
VIEWS = 20
REAL_PAIRS = Path(__file__).parents[1] / ".." / "shared" / "realdata" / "opencv_stereo_chessboard"
needs_real_pairs = pytest.mark.skipif(not REAL_PAIRS.is_dir(), reason="OpenCV's chessboard pairs not present "
                                      "(../shared/realdata)")


def _camera(f_full: float, cx_offset: float, cy_offset: float, k1: float, size: int = SIZE) -> CameraIntrinsics:
    f, c = f_full * size / 2048, (size - 1) / 2
    return CameraIntrinsics(np.array([[f, 0, c + cx_offset], [0, f, c + cy_offset], [0, 0, 1]]), size, size,
                            [k1, 0, 0, 0, 0])


def _rig(size: int = SIZE) -> tuple[CameraIntrinsics, CameraIntrinsics, np.ndarray]:
    left = _camera(2472.0, 3.0, -2.0, -0.02, size)
    right = _camera(2474.0, -4.0, 1.5, 0.0, size)
    R_left_right = rotation_from_axis_angle(np.array([0.3, 1.0, 0.2]), np.deg2rad(0.3))
    return left, right, make_T(R_left_right, [BASELINE, 0.0, 0.0])


def _render_pairs(rng, left, right, T_left_right, board, count, prefix="view"):
    T_right_left = invert(T_left_right)
    return [(f"{prefix}_{i:02d}", render_board(left, T, board, rng), render_board(right, T_right_left @ T, board, rng))
            for i, T in enumerate(random_board_poses(rng, count, left, right, T_left_right, board))]


@pytest.fixture(scope="module")
def rig_calibration():
    rng = np.random.default_rng(3)
    left, right, T_left_right = _rig()
    pairs = _render_pairs(rng, left, right, T_left_right, BOARD, VIEWS)
    # The board in view of the left camera only: the right image shows the background.
    T_left_board = random_board_poses(rng, 1, left, right, T_left_right, BOARD)[0]
    pairs.insert(5, ("hidden", render_board(left, T_left_board, BOARD, rng),
                     np.full((SIZE, SIZE), 90, np.uint8)))
    return calibrate_stereo(pairs, BOARD), (left, right, T_left_right), rng


@pytest.mark.slow
def test_calibration_recovers_the_simulated_rig(rig_calibration):
    calibration, (left, right, T_left_right), _ = rig_calibration
    T_right_left = invert(T_left_right)
    assert calibration.mean_reprojection_px < 0.1  # the paper: 0.0463 px
    assert len(calibration.per_view_px) == VIEWS and max(calibration.per_view_px) < 0.2
    assert abs(calibration.baseline - BASELINE) < 0.5e-3
    assert abs(calibration.K_left[0, 0] / left.fx - 1) < 3e-3
    assert abs(calibration.K_right[0, 0] / right.fx - 1) < 3e-3
    assert np.rad2deg(rotation_angle(calibration.R.T @ T_right_left[:3, :3])) < 0.05
    # Direction of the baseline, which the rectification is built on.
    assert np.rad2deg(np.arccos(-calibration.T[0] / calibration.baseline)) < 0.5
    assert abs(calibration.dist_left[0] - left.distortion[0]) < 0.005


@pytest.mark.slow
def test_a_view_without_the_board_in_one_camera_is_rejected_by_name(rig_calibration):
    calibration = rig_calibration[0]
    assert calibration.rejected_views == [("hidden", "board not found in the right image")]
    assert "hidden" not in calibration.used_views and len(calibration.used_views) == VIEWS


@pytest.mark.slow
def test_rectified_points_share_rows_and_triangulate_to_the_truth(rig_calibration):
    calibration, (left, right, T_left_right), rng = rig_calibration
    rectifier = Rectifier(calibration)
    # The corners of boards at new poses, projected by the TRUE cameras: points where boards
    # can be seen, which is where the calibration has data (near the image edges it
    # extrapolates the lens model, and rows drift apart by up to 0.2 px there).
    points_left = np.concatenate([apply(T_left_board, BOARD.object_points())
                                  for T_left_board in random_board_poses(rng, 4, left, right, T_left_right, BOARD)])
    seen_left = left.project(points_left)
    seen_right = right.project(apply(invert(T_left_right), points_left))
    rect_left = cv2.undistortPoints(seen_left.reshape(-1, 1, 2), calibration.K_left, calibration.dist_left,
                                    R=calibration.R1, P=calibration.P1).reshape(-1, 2)
    rect_right = cv2.undistortPoints(seen_right.reshape(-1, 1, 2), calibration.K_right, calibration.dist_right,
                                     R=calibration.R2, P=calibration.P2).reshape(-1, 2)
    assert np.abs(rect_left[:, 1] - rect_right[:, 1]).max() < 0.1

    disparity = rect_left[:, 0] - rect_right[:, 0]
    depth = rectifier.intrinsics.fx * rectifier.baseline / disparity
    points_rectleft = rectifier.intrinsics.backproject(rect_left, depth)
    errors_mm = 1e3 * np.linalg.norm(apply(rectifier.T_left_rectleft, points_rectleft) - points_left, axis=1)
    assert errors_mm.max() < 1.0


@pytest.mark.slow
def test_rectified_images_put_the_corners_on_equal_rows(rig_calibration):
    calibration, (left, right, T_left_right), rng = rig_calibration
    name, image_left, image_right = _render_pairs(rng, left, right, T_left_right, BOARD, 1)[0]
    rectifier = Rectifier(calibration)
    rect_left, rect_right = rectifier.rectify(image_left, image_right)
    # alpha = 0: every rectified pixel has a source pixel.
    assert rectifier.rectify_mask(np.ones((SIZE, SIZE), bool)).all()
    corners_left, corners_right = find_corners(rect_left, BOARD), find_corners(rect_right, BOARD)
    # Sort both by row and column so a different start corner on the symmetric board cannot matter.
    rows_left, rows_right = (np.sort(c.reshape(-1, 2)[:, 1]) for c in (corners_left, corners_right))
    assert np.abs(rows_left - rows_right).mean() < 0.1


def test_a_symmetric_board_numbered_from_another_corner_in_one_image_still_pairs_up(monkeypatch):
    # The 8 x 8 board looks the same after a quarter turn, so the detector may start numbering
    # at another corner in the right image than in the left (1 pair in 10 on random poses).
    left, right, T_left_right = _rig(512)
    pairs = _render_pairs(np.random.default_rng(8), left, right, T_left_right, BOARD, 6)
    turned_images = {id(image) for _, _, image in pairs[::2]}
    quarter_turn = np.rot90(np.arange(49).reshape(7, 7)).ravel()
    calls = []

    def numbered_from_another_corner(image, board, detector):
        calls.append(detector)
        corners = detect_corners(image, board, detector)
        return corners[quarter_turn] if id(image) in turned_images else corners

    monkeypatch.setattr("manipercept.calibrate.chessboard.detect_corners", numbered_from_another_corner)
    calibration = calibrate_stereo(pairs, BOARD)
    assert len(calls) == 12  # the patch is in the path: one classic detection per image
    assert calibration.rms_px < 0.1 and abs(calibration.baseline - BASELINE) < 0.5e-3


def test_every_detector_numbers_the_corners_alike():
    # 9 x 6 squares: no half-turn symmetry, so the numbering is tied to the board; the classic
    # detector starts from a black square and is renumbered to SB's white one.
    pairs, board = _small_rig_pairs(3)
    for _, image, _ in pairs:
        classic, sb = (detect_corners(image, board, detector) for detector in ("classic", "sb"))
        assert np.linalg.norm(classic - sb, axis=2).max() < 0.3


def test_a_view_the_classic_detector_misses_is_found_by_the_next_and_named(monkeypatch):
    pairs, board = _small_rig_pairs(4)
    hard_image = id(pairs[2][2])
    calls = []

    def classic_misses_one(image, board, detector):
        calls.append(detector)
        if detector == "classic" and id(image) == hard_image:
            return None
        return detect_corners(image, board, detector)

    monkeypatch.setattr("manipercept.calibrate.chessboard.detect_corners", classic_misses_one)
    calibration = calibrate_stereo(pairs, board)
    assert calibration.used_views == [name for name, _, _ in pairs]
    assert calibration.view_detectors == [("classic", "classic")] * 2 + [("classic", "sb")] + [("classic", "classic")]
    assert calls.count("sb") == 1 and "sb-exhaustive" not in calls  # SB only where classic failed


def test_a_board_given_as_its_inner_corners_is_refused_at_the_first_image(monkeypatch):
    # A 10 x 7-square board (9 x 6 inner corners) given as 9 x 6 squares.
    left, right, T_left_right = _rig(512)
    real_board = BoardSpec(columns=10, rows=7, square=0.02)
    pairs = _render_pairs(np.random.default_rng(2), left, right, T_left_right, real_board, 4)
    calls = []

    def counted(image, board, detector):
        calls.append(detector)
        return detect_corners(image, board, detector)

    monkeypatch.setattr("manipercept.calibrate.chessboard.detect_corners", counted)
    with pytest.raises(BoardSizeError, match=r"found a 10x7-square board in view_00: .*squares, not inner corners "
                       r"\(given 9x6\)") as error:
        calibrate_stereo(pairs, BoardSpec(columns=9, rows=6, square=0.02))
    assert (error.value.found.columns, error.value.found.rows) == (10, 7)
    # Refused after one classic detection: no slow detector, no other image, no calibration.
    assert calls == ["classic"]


def _real_pairs() -> list:
    return [(left.name, cv2.imread(str(left), cv2.IMREAD_GRAYSCALE), cv2.imread(str(right), cv2.IMREAD_GRAYSCALE))
            for left, right in zip(sorted(REAL_PAIRS.glob("left*.jpg")), sorted(REAL_PAIRS.glob("right*.jpg")))]


@needs_real_pairs
def test_real_pairs_use_every_view_the_classic_detector_finds_at_no_worse_rms():
    pairs = _real_pairs()
    board = BoardSpec(columns=10, rows=7, square=1.0)  # the square size is not recorded
    calibration = calibrate_stereo(pairs, board)
    # OpenCV's tutorial calibration: classic detector, cornerSubPix 11 x 11, stereoCalibrate.
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.001)
    names, left_points, right_points = [], [], []
    for name, left, right in pairs:
        found = [cv2.findChessboardCorners(image, board.inner_corners) for image in (left, right)]
        if found[0][0] and found[1][0]:
            names.append(name)
            left_points.append(cv2.cornerSubPix(left, found[0][1], (11, 11), (-1, -1), criteria))
            right_points.append(cv2.cornerSubPix(right, found[1][1], (11, 11), (-1, -1), criteria))
    reference_rms = cv2.stereoCalibrate([board.object_points()] * len(names), left_points, right_points, None, None,
                                        None, None, (640, 480), flags=cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST)[0]
    assert len(names) == 13 and set(names) <= set(calibration.used_views)
    assert calibration.rms_px <= reference_rms  # measured: 0.204 against 0.452 px
    # The third-party calibration of these pairs: T = (-3.343, 0.047, 0.002) squares.
    np.testing.assert_allclose(calibration.T, [-3.343, 0.047, 0.002], atol=0.05)
    assert len(calibration.view_detectors) == 13
    assert all(detector in ("classic", "sb", "sb-exhaustive") for pair in calibration.view_detectors
               for detector in pair)


@needs_real_pairs
def test_cli_refuses_real_pairs_given_as_inner_corners(tmp_path):
    args = _parser().parse_args(["calibrate", "stereo", "--left", str(REAL_PAIRS / "left*.jpg"), "--right",
                                 str(REAL_PAIRS / "right*.jpg"), "--board", "9x6", "--square", "0.025",
                                 "--out", str(tmp_path / "CALIB.json")])
    with pytest.raises(InputError, match=r"^--board: found a 10x7-square board \(left01.jpg\): --board counts "
                       r"squares, not inner corners \(you gave 9x6\)$"):
        args.command(args)


def test_images_of_different_sizes_are_refused():
    pairs = [("a", np.zeros((64, 64), np.uint8), np.zeros((64, 64), np.uint8)),
             ("b", np.zeros((64, 64), np.uint8), np.zeros((48, 64), np.uint8))]
    with pytest.raises(InputError, match="b: right image is 64x48, the first left image is 64x64"):
        calibrate_stereo(pairs, BOARD)


def test_no_board_in_any_pair_is_refused():
    blank = np.full((240, 320), 90, np.uint8)
    with pytest.raises(InputError, match="found in both images of 0 of 3 pairs"):
        calibrate_stereo([(f"p{i}", blank, blank) for i in range(3)], BOARD)


def _small_rig_pairs(count: int) -> list:
    left, right, T_left_right = _rig(512)
    board = BoardSpec(columns=9, rows=6, square=0.03)
    return _render_pairs(np.random.default_rng(5), left, right, T_left_right, board, count), board


def test_calibration_that_does_not_fit_the_images_is_refused(tmp_path):
    pairs, board = _small_rig_pairs(4)
    rectifier = Rectifier(calibrate_stereo(pairs, board))
    with pytest.raises(InputError, match=r"cam/left_0001.png: image is 1024x768, calibration is 512x512"):
        rectifier.check_size((1024, 768), "cam/left_0001.png")
    with pytest.raises(InputError, match="right image: image is 256x512"):
        rectifier.rectify(pairs[0][1], np.zeros((512, 256), np.uint8))


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser()
    add_parser(parser.add_subparsers())
    return parser


def _cli(tmp_path, left="L*.png", right="R*.png", board="9x6"):
    args = _parser().parse_args(["calibrate", "stereo", "--left", str(tmp_path / left), "--right",
                                 str(tmp_path / right), "--board", board, "--square", "0.03",
                                 "--out", str(tmp_path / "out" / "CALIB.json")])
    return args.command(args)


def test_cli_writes_a_calibration_that_round_trips(tmp_path, capsys):
    pairs, _ = _small_rig_pairs(5)
    for index, (_, left, right) in enumerate(pairs):
        cv2.imwrite(str(tmp_path / f"L{index:02d}.png"), left)
        cv2.imwrite(str(tmp_path / f"R{index:02d}.png"), cv2.cvtColor(right, cv2.COLOR_GRAY2BGR))
    cv2.imwrite(str(tmp_path / "L05.png"), pairs[0][1])
    cv2.imwrite(str(tmp_path / "R05.png"), np.full((512, 512), 90, np.uint8))
    assert _cli(tmp_path) == 0
    printed = capsys.readouterr().out
    assert re.search(r"rejected L05.png: +board not found in the right image", printed)
    assert re.search(r"corners found by: +classic 10 images\n", printed)
    assert re.search(r"mean reprojection: +0\.0\d+ px", printed) and "CALIB.json" in printed

    path = tmp_path / "out" / "CALIB.json"
    data = json.loads(path.read_text())
    assert data["maps"] == "CALIB.maps.npz" and (tmp_path / "out" / "CALIB.maps.npz").is_file()
    assert data["view_detectors"] == [["classic", "classic"]] * 5
    calibration = StereoCalibration.from_json(path)
    assert calibration.image_size == (512, 512) and calibration.used_views == [f"L{i:02d}.png" for i in range(5)]
    assert calibration.rejected_views == [("L05.png", "board not found in the right image")]
    assert calibration.view_detectors == [("classic", "classic")] * 5
    np.testing.assert_array_equal(calibration.P2, data["P2"])
    # Five views at 512 px test the plumbing, not the accuracy.
    assert calibration.baseline == pytest.approx(data["baseline_m"]) and abs(calibration.baseline - BASELINE) < 2e-3

    # Without the sidecar the maps are rebuilt from the parameters, identically.
    (tmp_path / "out" / "CALIB.maps.npz").unlink()
    rebuilt = StereoCalibration.from_json(path)
    for loaded, again in zip(calibration.maps_left + calibration.maps_right, rebuilt.maps_left + rebuilt.maps_right):
        np.testing.assert_array_equal(loaded, again)

    data["Q"] = [[1.0, 0.0]]
    path.write_text(json.dumps(data))
    with pytest.raises(InputError, match="CALIB.json: 'Q' must be a 4x4 array"):
        StereoCalibration.from_json(path)


def test_cli_refuses_unpaired_or_unreadable_images(tmp_path):
    image = np.zeros((32, 32), np.uint8)
    for name in ("L0.png", "L1.png", "R0.png"):
        cv2.imwrite(str(tmp_path / name), image)
    with pytest.raises(InputError, match="2 left and 1 right images"):
        _cli(tmp_path)
    with pytest.raises(InputError, match="--right: .*matches no file"):
        _cli(tmp_path, right="X*.png")
    with pytest.raises(InputError, match="--board: expected COLSxROWS"):
        _cli(tmp_path, board="9by6")
    (tmp_path / "R1.png").write_bytes(b"not a png")
    with pytest.raises(InputError, match="R1.png: cannot decode image"):
        _cli(tmp_path)
    cv2.imwrite(str(tmp_path / "R1.png"), np.zeros((16, 32), np.uint8))
    with pytest.raises(InputError, match="R1.png: image is 32x16, its left image .*L1.png is 32x32"):
        _cli(tmp_path)


def test_from_json_names_the_problem(tmp_path):
    with pytest.raises(InputError, match="file is missing"):
        StereoCalibration.from_json(tmp_path / "none.json")
    garbled = tmp_path / "garbled.json"
    garbled.write_text('{"K_left": [[1, 0')
    with pytest.raises(InputError, match="garbled.json: not valid JSON"):
        StereoCalibration.from_json(garbled)
    partial = tmp_path / "partial.json"
    partial.write_text(json.dumps({"K_left": np.eye(3).tolist()}))
    with pytest.raises(InputError, match="partial.json: missing key 'dist_left'"):
        StereoCalibration.from_json(partial)
