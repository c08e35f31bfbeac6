"""Every input record is checked where it is read (issue 16): images, intrinsics, stereo
calibrations, detections, disparity ranges and depth. Each cause has a reader-level test (an
InputError naming the file) and a command-level one (exit 2, one line on stderr)."""

import json
import struct
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from manipercept.calibrate import BoardSpec, StereoCalibration, calibrate_stereo
from manipercept.cli import main
from manipercept.core import CameraIntrinsics, RGBDFrame
from manipercept.core.records import Detection
from manipercept.core.se3 import make_T
from manipercept.detect.base import check_masks, detections_from_json
from manipercept.errors import InputError
from manipercept.io import read_frame_folder, read_intrinsics_json, read_pcl_grabber_xml, write_frame_folder
from manipercept.io.bag import decode_camera_info, write_bag
from manipercept.io.clouds import write_cloud
from manipercept.io.images import read_color, read_depth, read_gray, read_mask
from manipercept.io.inspect import check_frames
from manipercept.sim.calibration_board import random_board_poses, render_board
from manipercept.stereo.dense import dense_disparity

WIDTH, HEIGHT = 64, 48
K = np.array([[60.0, 0.0, 30.5], [0.0, 62.0, 22.25], [0.0, 0.0, 1.0]])


def one_error_line(capsys, argv: list[str]) -> str:
    """Runs the CLI; asserts exit 2 and exactly one stderr line, the error; returns that line."""
    assert main(argv) == 2
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and "Traceback" not in lines[0], lines
    assert lines[0].startswith("manipercept: error: ")
    return lines[0]


def png(path, image):
    assert cv2.imwrite(str(path), image)
    return path


def texture(seed=0, width=WIDTH, height=HEIGHT):
    return np.random.default_rng(seed).integers(0, 256, (height, width, 3), dtype=np.uint8)


@pytest.fixture
def folder(tmp_path):
    """A frame folder of two 64x48 frames, depth 0.5-2 m."""
    rng = np.random.default_rng(0)
    frames = [RGBDFrame(texture(i), rng.uniform(0.5, 2.0, (HEIGHT, WIDTH)).astype(np.float32),
                        CameraIntrinsics(K, WIDTH, HEIGHT), name=f"{i:06d}") for i in range(2)]
    write_frame_folder(tmp_path / "frames", frames)
    return tmp_path / "frames"


# --- one image reader ---


def _edited(path, offset: int, data: bytes):
    raw = bytearray(path.read_bytes())
    raw[offset:offset + len(data)] = data
    path.write_bytes(bytes(raw))
    return path


def _jpeg_size_offset(path) -> int:
    return path.read_bytes().index(b"\xff\xc0") + 5


def bad_images(tmp_path) -> list[tuple[object, str]]:
    """(file, what the error says) for each way an image file can be unusable."""
    image = texture()
    cases = []
    empty = tmp_path / "empty.png"
    empty.write_bytes(b"")
    cases.append((empty, "file is empty (0 bytes)"))
    huge_png = _edited(png(tmp_path / "huge.png", image), 16, struct.pack(">II", 100000, 100000))
    cases.append((huge_png, "header claims 100000x100000 pixels"))
    huge_jpeg = png(tmp_path / "huge.jpg", image)
    _edited(huge_jpeg, _jpeg_size_offset(huge_jpeg), struct.pack(">HH", 60000, 60000))
    cases.append((huge_jpeg, "header claims 60000x60000 pixels"))
    # A format without a header check: OpenCV's own pixel limit raises cv2.error.
    huge_bmp = _edited(png(tmp_path / "huge.bmp", image), 18, struct.pack("<ii", 100000, 100000))
    cases.append((huge_bmp, "OpenCV: pixels <= CV_IO_MAX_IMAGE_PIXELS"))
    truncated = png(tmp_path / "truncated.jpg", image)
    truncated.write_bytes(truncated.read_bytes()[:-200])
    cases.append((truncated, "JPEG is truncated"))
    # libjpeg decodes zeroed data with only a warning on stderr: grey blocks, no error.
    corrupt = png(tmp_path / "corrupt.jpg", image)
    middle = len(corrupt.read_bytes()) // 2
    _edited(corrupt, middle, b"\x00" * 64)
    cases.append((corrupt, "Corrupt JPEG data"))
    flipped = png(tmp_path / "flipped.png", image)
    _edited(flipped, 40, bytes([flipped.read_bytes()[40] ^ 0xFF]))
    cases.append((flipped, "libpng error"))
    text = tmp_path / "text.png"
    text.write_text("not an image")
    cases.append((text, "cannot decode image (truncated or corrupt)"))
    cases.append((tmp_path / "missing.png", "file is missing"))
    return cases


def test_every_bad_image_is_one_input_error_naming_the_file(tmp_path, capfd):
    cases = bad_images(tmp_path)
    for path, problem in cases:
        for reader in (read_color, read_gray, read_mask):
            with pytest.raises(InputError) as error:
                reader(path)
            assert error.value.source == str(path) and problem in error.value.problem, (reader, path)
    # What libpng and libjpeg print on the native stderr went into the errors, not past them.
    assert capfd.readouterr().err == ""
    assert len(cases) == 9


def test_16_bit_image_is_no_colour_image_but_a_mask(tmp_path):
    labels = np.zeros((HEIGHT, WIDTH), np.uint16)
    labels[5:9, 3:7] = 1  # 1 of 65535: an 8-bit conversion would lose it
    path = png(tmp_path / "labels.png", labels)
    for reader in (read_color, read_gray):
        with pytest.raises(InputError, match="must be 8-bit, got uint16") as error:
            reader(path)
        assert error.value.source == str(path)
    np.testing.assert_array_equal(read_mask(path), labels > 0)
    assert read_depth(path).shape == (HEIGHT, WIDTH)
    colour16 = png(tmp_path / "colour16.png", np.zeros((HEIGHT, WIDTH, 3), np.uint16))
    with pytest.raises(InputError, match=r"mask \(8-bit, or 16-bit grey\) must be 8-bit, got uint16"):
        read_mask(colour16)


def test_grey_reader_converts_colour(tmp_path):
    image = texture()
    path = png(tmp_path / "colour.png", image)
    np.testing.assert_array_equal(read_gray(path), cv2.cvtColor(image, cv2.COLOR_BGR2GRAY))
    np.testing.assert_array_equal(read_mask(path), cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) > 0)


def test_cli_bad_images(tmp_path, folder, capsys):
    cases = bad_images(tmp_path)
    good = png(tmp_path / "good.png", texture())
    for path, problem in cases:
        line = one_error_line(capsys, ["stereo", "disparity", "--left", str(path), "--right", str(good),
                                       "--out", str(tmp_path / "d.pfm")])
        assert line.startswith(f"manipercept: error: {path}: ") and problem in line
    (folder / "color" / "000001.png").write_bytes(b"")
    line = one_error_line(capsys, ["info", str(folder), "--check"])
    assert line == f"manipercept: error: {folder / 'color' / '000001.png'}: file is empty (0 bytes)"
    assert not (tmp_path / "d.pfm").exists()


# --- one intrinsics check ---


def _intrinsics_json(path, matrix_column_major, width=WIDTH, height=HEIGHT):
    path.write_text(json.dumps({"width": width, "height": height, "intrinsic_matrix": matrix_column_major}))
    return path


BAD_MATRICES = [
    ([0.0, 0, 0, 0, 62, 0, 30.5, 22.25, 1], "focal lengths must be positive, got fx=0, fy=62"),
    ([-60.0, 0, 0, 0, 62, 0, 30.5, 22.25, 1], "focal lengths must be positive, got fx=-60"),
    ([60.0, 0, 0, 0, 62, 0, 3000, 22.25, 1], "principal point (3000, 22.25) lies far outside the 64x48 image"),
    ([60.0, 0, 0, 0, 62, 0, 30.5, -40, 1], "principal point (30.5, -40) lies far outside"),
    # Row-major where Open3D writes column-major.
    ([60.0, 0, 30.5, 0, 62, 22.25, 0, 0, 1], "camera matrix looks transposed: bottom row 30.5 22.25 1, "
                                              "last column 0 0 1 (expected column-major"),
    ([60.0, 0, 0, 0, 62, 0, 30.5, 22.25, 2], "camera matrix bottom row is 0 0 2, expected 0 0 1"),
]


@pytest.mark.parametrize(("matrix", "problem"), BAD_MATRICES)
def test_unusable_camera_matrix_is_refused_by_name(tmp_path, matrix, problem):
    path = _intrinsics_json(tmp_path / "intrinsics.json", matrix)
    with pytest.raises(InputError) as error:
        read_intrinsics_json(path)
    assert error.value.source == str(path) and problem in error.value.problem


def test_non_numbers_in_the_matrix_are_refused(tmp_path):
    for entry, shown in ((None, "None"), ("60", "'60'"), (True, "True"), (10**400, "1000")):
        path = _intrinsics_json(tmp_path / "intrinsics.json", [entry, 0, 0, 0, 62, 0, 30.5, 22.25, 1])
        with pytest.raises(InputError, match=f"intrinsic_matrix must be a finite number, got {shown}"):
            read_intrinsics_json(path)


def test_distortion_of_no_opencv_length_and_depth_scale_out_of_range_are_refused(tmp_path):
    path = tmp_path / "intrinsics.json"
    base = {"width": WIDTH, "height": HEIGHT, "intrinsic_matrix": K.ravel("F").tolist()}
    for extra, problem in (({"distortion": [0.1] * 50}, "distortion must hold 4, 5, 8, 12 or 14 OpenCV coefficients, "
                                                         "got 50"),
                           ({"depth_scale": 1e-300}, "depth_scale must be a positive number of units per metre, "
                                                     "1 (metres) to 1e+06 (micrometres), got 1e-300"),
                           ({"depth_scale": 1e9}, "got 1000000000.0")):
        path.write_text(json.dumps(base | extra))
        with pytest.raises(InputError) as error:
            read_intrinsics_json(path)
        assert error.value.source == str(path) and problem in error.value.problem
    path.write_text(json.dumps(base | {"distortion": [0.1, 0.01, 0, 0, 0, 0.2, 0.1, 0.01], "depth_scale": 5000}))
    assert read_intrinsics_json(path)[1] == 5000


def test_text_files_that_are_not_text_or_hold_non_finite_stamps_are_refused(tmp_path, folder, capsys):
    (folder / "intrinsics.json").write_bytes(b"\xff\xfe{}")
    line = one_error_line(capsys, ["info", str(folder)])
    assert line == (f"manipercept: error: {folder / 'intrinsics.json'}: not valid JSON (not UTF-8 text: invalid "
                    "start byte at byte 0)")
    tum = tmp_path / "tum"
    tum.mkdir()
    (tum / "depth.txt").write_text("1.0 depth/1.png\n")
    for content, problem in ((b"\xff\xfe\x00", "not a TUM list (not UTF-8 text: invalid start byte at byte 0)"),
                             (b"# stamps\nnan rgb/1.png\n", "line 2: time stamp 'nan' is not a finite number of "
                                                          "seconds"),
                             (b"inf rgb/1.png\n", "line 1: time stamp 'inf' is not a finite number of seconds")):
        (tum / "rgb.txt").write_bytes(content)
        line = one_error_line(capsys, ["info", str(tum)])
        assert line == f"manipercept: error: {tum / 'rgb.txt'}: {problem}"
    xml = tmp_path / "frame.xml"
    xml.write_bytes(b"<depth>\xff</depth>")
    with pytest.raises(InputError, match="not XML \\(not UTF-8 text"):
        read_pcl_grabber_xml(xml, 640, 480)


def test_principal_point_a_little_outside_the_image_is_accepted(tmp_path):
    # A cropped sensor: within a quarter of the image of its edge.
    path = _intrinsics_json(tmp_path / "intrinsics.json", [60.0, 0, 0, 0, 62, 0, 70, -5, 1])
    assert read_intrinsics_json(path)[0].cx == 70


def test_cli_info_refuses_unusable_intrinsics(folder, capsys):
    for matrix, problem in BAD_MATRICES:
        _intrinsics_json(folder / "intrinsics.json", matrix)
        line = one_error_line(capsys, ["info", str(folder)])
        assert line.startswith(f"manipercept: error: {folder / 'intrinsics.json'}: ") and problem in line


def test_pcl_xml_and_camera_info_use_the_same_check(tmp_path):
    xml = tmp_path / "frame.xml"
    xml.write_text("<rgb></rgb><depth><focal_length_x>0</focal_length_x><focal_length_y>525</focal_length_y>"
                   "<principal_point_x>319.5</principal_point_x><principal_point_y>239.5</principal_point_y></depth>")
    with pytest.raises(InputError, match="focal lengths must be positive") as error:
        read_pcl_grabber_xml(xml, 640, 480)
    assert error.value.source == str(xml)

    # What decode_camera_info reads of a CameraInfo message; K given column-major.
    info = SimpleNamespace(k=[525.0, 0, 0, 0, 525, 0, 319.5, 239.5, 1], d=[0.0] * 5, distortion_model="plumb_bob",
                           width=640, height=480)
    with pytest.raises(ValueError, match="looks transposed.*row-major, as ROS stores K"):
        decode_camera_info(info)


def test_cli_info_refuses_a_bag_whose_camera_info_is_transposed(tmp_path, capsys):
    rng = np.random.default_rng(0)
    transposed = CameraIntrinsics(K.T, WIDTH, HEIGHT)
    frames = [RGBDFrame(texture(), rng.uniform(0.5, 2.0, (HEIGHT, WIDTH)).astype(np.float32), transposed, 1.0)]
    write_bag(tmp_path / "rec.mcap", frames, transposed)
    line = one_error_line(capsys, ["info", str(tmp_path / "rec.mcap"), "--check"])
    assert line.startswith(f"manipercept: error: {tmp_path / 'rec.mcap'} topic /camera/color/camera_info message 0: "
                           "cannot decode sensor_msgs/msg/CameraInfo (CameraInfo K: camera matrix looks transposed")


# --- stereo calibration files and the calibration itself ---


def _calibration_json(path, **changes):
    """An ideal rig's CALIB.json (64x48, 60 mm baseline), with ``changes`` to its keys."""
    P1 = np.column_stack([K, np.zeros(3)])
    P2 = np.column_stack([K, [-K[0, 0] * 0.06, 0, 0]])
    data = {"K_left": K.tolist(), "dist_left": [0.0] * 5, "K_right": K.tolist(), "dist_right": [0.0] * 5,
            "R": np.eye(3).tolist(), "T": [-0.06, 0.0, 0.0], "R1": np.eye(3).tolist(), "R2": np.eye(3).tolist(),
            "P1": P1.tolist(), "P2": P2.tolist(), "Q": np.eye(4).tolist(), "image_size": [WIDTH, HEIGHT],
            "rms_px": 0.1, "mean_reprojection_px": 0.1, "per_view_px": [], "used_views": [], "rejected_views": []}
    path.write_text(json.dumps(data | changes))
    return path


def _null_in(matrix: np.ndarray, row: int, column: int) -> list:
    rows = matrix.tolist()
    rows[row][column] = None
    return rows


BAD_CALIBRATIONS = [
    ({"K_left": _null_in(K, 0, 0)}, "'K_left' must be a 3x3 array of finite numbers"),
    ({"dist_right": [0.0, None, 0.0, 0.0, 0.0]}, "'dist_right' must be a list of 5 finite numbers"),
    ({"R": _null_in(np.eye(3), 1, 1)}, "'R' must be a 3x3 array of finite numbers"),
    ({"T": ["-0.06", 0, 0]}, "'T' must be a list of 3 finite numbers"),
    ({"P2": _null_in(np.column_stack([K, np.zeros(3)]), 0, 3)}, "'P2' must be a 3x4 array of finite numbers"),
    ({"K_right": K.T.tolist()}, "K_right: camera matrix looks transposed"),
    ({"K_left": (K * [[-1], [1], [1]]).tolist()}, "K_left: focal lengths must be positive"),
    ({"T": [0.0, 0.0, 0.0]}, "baseline is 0 mm, less than 0.1 mm: the left and right images are the same"),
    ({"P2": np.column_stack([K, np.zeros(3)]).tolist()}, "P2 gives a rectified baseline of 0 mm"),
    ({"R1": (5 * np.eye(3)).tolist()}, "'R1' is not a rotation matrix"),
    ({"image_size": [0, 48]}, "'image_size' must be [width, height], two positive integers, got [0, 48]"),
    ({"image_size": [64.5, 48]}, "'image_size' must be [width, height], two positive integers"),
    ({"image_size": "64x48"}, "'image_size' must be [width, height], two positive integers"),
    # The rectification maps of this size would take 160 GB.
    ({"image_size": [200000, 200000]}, "'image_size' 200000x200000 is more than the 100 megapixels"),
    ({"maps": "../elsewhere.npz"}, "'maps' must be the name of a file beside the calibration, got '../elsewhere"),
    ({"maps": "."}, "'maps' must be the name of a file beside the calibration, got '.'"),
]


@pytest.mark.parametrize(("changes", "problem"), BAD_CALIBRATIONS)
def test_bad_calibration_file_is_refused_by_name(tmp_path, changes, problem):
    path = _calibration_json(tmp_path / "CALIB.json", **changes)
    with pytest.raises(InputError) as error:
        StereoCalibration.from_json(path)
    assert error.value.source == str(path) and problem in error.value.problem


def test_unreadable_maps_file_is_refused_by_name(tmp_path):
    path = _calibration_json(tmp_path / "CALIB.json")
    maps = tmp_path / "CALIB.maps.npz"
    for content in (b"", b"PK\x03\x04 not a zip"):
        maps.write_bytes(content)
        with pytest.raises(InputError, match="cannot read rectification maps") as error:
            StereoCalibration.from_json(path)
        assert error.value.source == str(maps)
    np.savez(maps, left_xy=np.zeros((HEIGHT, WIDTH, 2), np.float32), left_interpolation=np.zeros((HEIGHT, WIDTH)),
             right_xy=np.zeros((HEIGHT, WIDTH, 2), np.float32), right_interpolation=np.zeros((HEIGHT, WIDTH)))
    with pytest.raises(InputError, match=r"maps do not fit the calibration's 64x48 images \(\(H, W, 2\) int16"):
        StereoCalibration.from_json(path)


def test_cli_disparity_refuses_bad_calibration(tmp_path, capsys):
    left, right = png(tmp_path / "l.png", texture(1)), png(tmp_path / "r.png", texture(2))
    assert StereoCalibration.from_json(_calibration_json(tmp_path / "good.json")).baseline == pytest.approx(0.06)
    for changes, problem in BAD_CALIBRATIONS:
        path = _calibration_json(tmp_path / "CALIB.json", **changes)
        line = one_error_line(capsys, ["stereo", "disparity", "--left", str(left), "--right", str(right),
                                       "--calib", str(path), "--max-disparity", "16",
                                       "--out", str(tmp_path / "d.pfm")])
        assert line.startswith(f"manipercept: error: {path}: ") and problem in line


def _board_views(count=4, size=320):
    f, c = 2472 * size / 2048, (size - 1) / 2
    camera = CameraIntrinsics(np.array([[f, 0, c], [0, f, c], [0, 0, 1]]), size, size)
    board = BoardSpec(9, 6, 0.03)
    rng = np.random.default_rng(5)
    poses = random_board_poses(rng, count, camera, camera, make_T(np.eye(3), [0.06, 0, 0]), board)
    return [render_board(camera, T, board, rng) for T in poses], board


def test_calibrating_one_cameras_images_as_both_is_refused():
    images, board = _board_views()
    with pytest.raises(InputError, match="baseline is .* mm, less than 0.03 mm: the left and right images are the "
                                         "same camera's"):
        calibrate_stereo([(f"v{i}", image, image) for i, image in enumerate(images)], board)


def test_cli_calibrate_refuses_the_same_images_before_calibrating(tmp_path, capsys):
    images, _ = _board_views()
    for i, image in enumerate(images):
        png(tmp_path / f"L{i}.png", image)
        png(tmp_path / f"R{i}.png", image if i == 2 else images[(i + 1) % len(images)])
    out = tmp_path / "out" / "CALIB.json"
    line = one_error_line(capsys, ["calibrate", "stereo", "--left", str(tmp_path / "L*.png"), "--right",
                                   str(tmp_path / "R*.png"), "--board", "9x6", "--square", "0.03",
                                   "--out", str(out)])
    assert line == (f"manipercept: error: {tmp_path / 'R2.png'}: holds the same pixels as its left image "
                    f"{tmp_path / 'L2.png'}: a stereo pair needs the images of two cameras")
    assert not out.parent.exists()
    (tmp_path / "L3.png").write_bytes(b"")
    line = one_error_line(capsys, ["calibrate", "stereo", "--left", str(tmp_path / "L*.png"), "--right",
                                   str(tmp_path / "R*.png"), "--board", "9x6", "--square", "0.03",
                                   "--out", str(out)])
    assert line == f"manipercept: error: {tmp_path / 'L3.png'}: file is empty (0 bytes)"


def test_cli_calibrate_refuses_board_and_square_out_of_range(tmp_path, capsys):
    images, _ = _board_views(1)
    png(tmp_path / "L0.png", images[0])
    png(tmp_path / "R0.png", images[0][:, ::-1])
    argv = ["calibrate", "stereo", "--left", str(tmp_path / "L*.png"), "--right", str(tmp_path / "R*.png"),
            "--out", str(tmp_path / "CALIB.json")]
    for board in ("3000000000x3", "1001x7", "2x7"):
        line = one_error_line(capsys, [*argv, "--board", board, "--square", "0.03"])
        assert line == (f"manipercept: error: --board: expected COLSxROWS squares, 3 to 1000 a side, e.g. 9x7; "
                        f"got '{board}'")
    for square in ("inf", "nan", "0", "-0.03"):
        line = one_error_line(capsys, [*argv, "--board", "9x6", "--square", square])
        assert line.startswith("manipercept: error: --square: must be a positive length in metres, got ")
    assert not (tmp_path / "CALIB.json").exists()


# --- detections ---


BAD_DETECTIONS = [
    ({"label": "block", "box": [0, 0, 10, 10], "score": "high"}, "'score' must be a number in [0, 1], got 'high'"),
    ({"label": "block", "box": [0, 0, 10, 10], "score": float("nan")}, "'score' must be a number in [0, 1], got nan"),
    ({"label": "block", "box": [0, 0, 10, 10], "score": 1.5}, "'score' must be a number in [0, 1], got 1.5"),
    ({"label": "block", "box": [0, 0, 10, 10], "score": True}, "'score' must be a number in [0, 1], got True"),
    ({"label": "", "box": [0, 0, 10, 10]}, "'label' must be a non-empty string, got ''"),
    ({"label": 7, "box": [0, 0, 10, 10]}, "'label' must be a non-empty string, got 7"),
    ({"label": "block", "box": [0, 0, float("inf"), 10]}, "'box' must be 4 finite numbers"),
    ({"label": "block", "box": [0, 0, "10", 10]}, "'box' must be 4 finite numbers"),
    # An integer beyond the float range: math.isfinite would raise OverflowError.
    ({"label": "block", "box": [0, 0, 10**400, 10]}, "'box' must be 4 finite numbers"),
    ({"label": "block", "box": [20, 5, 8, 6]}, "has x1 < x0 or y1 < y0; expected [x0, y0, x1, y1] corners"),
    ({"label": "block", "box": [0, 0, 10, 10], "mask": 3}, "'mask' must be a file name, got 3"),
]


@pytest.mark.parametrize(("item", "problem"), BAD_DETECTIONS)
def test_bad_detection_record_is_refused_by_name(tmp_path, item, problem):
    path = tmp_path / "dets.json"
    path.write_text(json.dumps({"000000": [item]}))
    with pytest.raises(InputError) as error:
        detections_from_json(path)
    assert error.value.source == str(path)
    assert error.value.problem.startswith("frame '000000' detection 0: ") and problem in error.value.problem


def test_empty_boxes_and_lists_are_legal_and_masks_are_read(tmp_path):
    png(tmp_path / "mask.png", np.full((HEIGHT, WIDTH), 255, np.uint8))
    path = tmp_path / "dets.json"
    path.write_text(json.dumps({"a": [], "b": [{"label": "rod", "box": [10, 10, 10, 40], "score": 0,
                                                "mask": "mask.png"}]}))
    detections = detections_from_json(path)
    assert detections["a"] == [] and detections["b"][0].score == 0.0 and detections["b"][0].mask.all()
    (tmp_path / "mask.png").write_bytes(b"")
    with pytest.raises(InputError, match="file is empty") as error:
        detections_from_json(path)
    assert error.value.source == str(tmp_path / "mask.png")


def test_mask_of_another_size_than_its_frame_is_refused():
    detections = [Detection(np.array([0, 0, 5, 5]), "block"),
                  Detection(np.array([0, 0, 5, 5]), "rod", mask=np.ones((HEIGHT, WIDTH + 1), bool))]
    check_masks(detections[:1], (WIDTH, HEIGHT), "dets.json", "000000")
    with pytest.raises(InputError, match=r"^dets.json: frame '000000' detection 1: mask is 65x48, the frame is "
                                         r"64x48$"):
        check_masks(detections, (WIDTH, HEIGHT), "dets.json", "000000")


def _centroids(folder, dets, out) -> list[str]:
    return ["centroids", "--frames", str(folder), "--detections", str(dets), "--out", str(out)]


def test_cli_centroids_refuses_bad_detections(tmp_path, folder, capsys):
    dets, out = tmp_path / "dets.json", tmp_path / "out.json"
    for item, problem in BAD_DETECTIONS:
        dets.write_text(json.dumps({"000000": [item]}))
        line = one_error_line(capsys, _centroids(folder, dets, out))
        assert line.startswith(f"manipercept: error: {dets}: frame '000000' detection 0: ") and problem in line
    png(tmp_path / "mask.png", np.full((HEIGHT // 2, WIDTH // 2), 255, np.uint8))
    dets.write_text(json.dumps({"000001": [{"label": "block", "box": [0, 0, 10, 10], "mask": "mask.png"}]}))
    line = one_error_line(capsys, _centroids(folder, dets, out))
    assert line == f"manipercept: error: {dets}: frame '000001' detection 0: mask is 32x24, the frame is 64x48"
    assert not out.exists()


def test_cli_locate_refuses_bad_detections_and_masks(tmp_path, capsys):
    left, right = png(tmp_path / "left.png", texture(1)), png(tmp_path / "right.png", texture(2))
    dets, out = tmp_path / "dets.json", tmp_path / "pos.json"
    argv = ["stereo", "locate", "--left", str(left), "--right", str(right), "--calib",
            str(_calibration_json(tmp_path / "CALIB.json")), "--detections", str(dets), "--out", str(out)]
    dets.write_text(json.dumps({"left": [{"label": "cube", "box": [0, 0, 10, 10], "score": "high"}]}))
    line = one_error_line(capsys, argv)
    assert line == (f"manipercept: error: {dets}: frame 'left' detection 0: 'score' must be a number in [0, 1], "
                    "got 'high'")
    png(tmp_path / "mask.png", np.full((HEIGHT, WIDTH - 1), 255, np.uint8))
    dets.write_text(json.dumps({"left": [{"label": "cube", "box": [0, 0, 10, 10], "mask": "mask.png"}]}))
    line = one_error_line(capsys, argv)
    assert line == f"manipercept: error: {dets}: frame 'left' detection 0: mask is 63x48, the frame is 64x48"
    assert not out.exists()


def test_cli_locate_boxes_outside_the_image_stay_outside_through_the_lens_model(tmp_path, capsys):
    # k1 = -0.3 folds points far outside the 64x48 image back inside it: only the part of a box
    # on the image may be rectified.
    calib = _calibration_json(tmp_path / "CALIB.json", dist_left=[-0.3, 0.1, 0.0, 0.0, 0.0])
    left, right = png(tmp_path / "left.png", texture(1)), png(tmp_path / "right.png", texture(2))
    boxes = [[100, 100, 200, 200], [1e300, 0, 1e301, 10], [-50, -50, -10, -10], [0, 0, 1e308, 1e308]]
    dets, out = tmp_path / "dets.json", tmp_path / "pos.json"
    dets.write_text(json.dumps({"left": [{"label": "cube", "box": box} for box in boxes]}))
    for method in ("dense", "feature", "block_matching"):
        assert main(["stereo", "locate", "--left", str(left), "--right", str(right), "--calib", str(calib),
                     "--detections", str(dets), "--out", str(out), "--method", method]) == 0
        objects = json.loads(out.read_text())["objects"]
        assert [o["reason"] for o in objects[:3]] == ["box outside the image"] * 3, method
        assert [o["box"] for o in objects] == boxes
    assert capsys.readouterr().err == ""


def test_cli_centroids_warns_of_frames_it_does_not_have(tmp_path, folder, capsys):
    dets, out = tmp_path / "dets.json", tmp_path / "out.json"
    dets.write_text(json.dumps({"000000": [], "elsewhere": [{"label": "block", "box": [0, 0, 10, 10]}]}))
    assert main(_centroids(folder, dets, out)) == 0
    assert capsys.readouterr().err.splitlines() == [
        f"manipercept: warning: {dets}: 1 frame(s) named here are not in {folder} (first: 'elsewhere'); "
        "their detections are ignored"]
    assert [frame["objects"] for frame in json.loads(out.read_text())["frames"]] == [[], []]


# --- bin-scan ---


def test_cli_bin_scan_refuses_pellets_in_millimetres_and_bad_camera_files(tmp_path, capsys):
    write_cloud(tmp_path / "scan.ply", np.random.default_rng(0).uniform(0.0, 0.2, (500, 3)))
    out = tmp_path / "poses.json"
    argv = ["bin-scan", "--cloud", str(tmp_path / "scan.ply"), "--out", str(out)]
    for radius in ("6", "inf", "nan", "0"):
        line = one_error_line(capsys, [*argv, "--radius", radius])
        assert line.startswith("manipercept: error: --radius: must be a positive number of metres up to 1, got ")
    for height in ("14:17", "1e308:1e308", "inf:inf", "0.017:0.014"):
        line = one_error_line(capsys, [*argv, "--height", height])
        assert line == (f"manipercept: error: --height: expected MIN:MAX metres with 0 < MIN <= MAX <= 1, "
                        f"got '{height}'")
    image, empty = png(tmp_path / "image.png", texture()), tmp_path / "empty.png"
    empty.write_bytes(b"")
    calib = tmp_path / "calib.json"
    calib.write_text(json.dumps({"T_world_camera": np.eye(4).tolist()}))
    camera = _intrinsics_json(tmp_path / "camera.json", K.ravel().tolist())  # row-major
    camera_argv = [*argv, "--camera", str(camera), "--calib", str(calib)]
    line = one_error_line(capsys, [*camera_argv, "--image", str(image)])
    assert line.startswith(f"manipercept: error: {camera}: camera matrix looks transposed")
    _intrinsics_json(camera, K.ravel(order="F").tolist())
    line = one_error_line(capsys, [*camera_argv, "--image", str(empty)])
    assert line == f"manipercept: error: {empty}: file is empty (0 bytes)"
    assert not out.exists()


# --- disparity range ---


def test_disparity_range_must_lie_inside_the_image():
    left = right = texture()[..., 0]
    for max_disparity in (0, -3, WIDTH, 10**12):
        with pytest.raises(ValueError, match=r"max_disparity must be 1 \.\. 63"):
            dense_disparity(left, right, max_disparity)
    with pytest.raises(ValueError, match="left image is 64x48, right 63x48"):
        dense_disparity(left, right[:, 1:], 16)


def test_cli_disparity_refuses_a_range_beyond_the_image(tmp_path, capsys):
    left, right = png(tmp_path / "l.png", texture(1)), png(tmp_path / "r.png", texture(2))
    argv = ["stereo", "disparity", "--left", str(left), "--right", str(right), "--out", str(tmp_path / "d.pfm")]
    for value in ("64", "1000", "18446744073709551615"):
        line = one_error_line(capsys, [*argv, "--max-disparity", value])
        assert line == (f"manipercept: error: --max-disparity: {value} px is not less than the image width 64 px "
                        f"({left}): no match lies that far")
    line = one_error_line(capsys, [*argv, "--max-disparity", "0"])
    assert line == "manipercept: error: --max-disparity: must be a positive number of pixels, got 0"
    narrow = png(tmp_path / "narrow.png", texture(3)[:, :40])
    line = one_error_line(capsys, [*argv[:4], "--right", str(narrow), *argv[6:]])
    assert line == f"manipercept: error: {narrow}: image is 40x48, the left image is 64x48"
    assert main([*argv, "--max-disparity", "16"]) == 0 and (tmp_path / "d.pfm").is_file()


# --- depth ---


def test_depth_npy_with_negative_or_infinite_values_is_refused(tmp_path):
    for value in (-0.5, np.inf, -np.inf):
        depth = np.ones((HEIGHT, WIDTH), np.float32)
        depth[3, 4] = value
        path = tmp_path / "depth.npy"
        np.save(path, depth)
        with pytest.raises(InputError, match="negative or infinite values") as error:
            read_depth(path)
        assert error.value.source == str(path)


def test_depth_without_any_reading_warns(folder, capsys):
    np.save(folder / "depth" / "000001.npy", np.zeros((HEIGHT, WIDTH), np.float32))
    (folder / "depth" / "000001.png").unlink()
    sequence = read_frame_folder(folder)
    _, warnings = check_frames(sequence)
    assert warnings == [f"{folder / 'depth' / '000001.npy'}: no depth reading at all (every pixel 0 or NaN): "
                        "nothing can be estimated in this frame"]
    assert main(["info", str(folder), "--check"]) == 0
    assert capsys.readouterr().err.splitlines() == [f"manipercept: warning: {warnings[0]}"]


def test_cli_info_refuses_depth_of_another_size_or_type(folder, capsys):
    depth = folder / "depth" / "000001.png"
    png(depth, np.full((HEIGHT, WIDTH + 2), 1000, np.uint16))
    line = one_error_line(capsys, ["info", str(folder), "--check"])
    assert line == f"manipercept: error: {depth}: depth is 66x48, colour is 64x48"
    png(depth, np.full((HEIGHT, WIDTH), 100, np.uint8))
    line = one_error_line(capsys, ["info", str(folder), "--check"])
    assert line == f"manipercept: error: {depth}: depth image must be 16-bit, got uint8"
    depth.unlink()
    np.save(depth.with_suffix(".npy"), np.full((HEIGHT, WIDTH), np.inf, np.float32))
    line = one_error_line(capsys, ["info", str(folder), "--check"])
    assert line.endswith("000001.npy: depth .npy has negative or infinite values (metres; 0 or NaN = no reading)")
