"""Depth you can trust: encodings (mm, TUM, SUN RGB-D bit rotation), and `info --check` on the
four layouts that used to be mis-read silently, built from a real Kinect frame when
../shared/realdata is present (else from a synthetic one)."""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from manipercept.cli import main
from manipercept.commands.frame_options import DEPTH_ENCODING_CHOICES
from manipercept.core import CameraIntrinsics
from manipercept.errors import InputError
from manipercept.io import DEPTH_ENCODINGS, DepthEncoding, check_depth, open_frames, write_bag, write_color
from manipercept.io.depth import DEPTH_ENCODING_NAMES, depth_encoding
from manipercept.io.intrinsics import read_camera_json, write_intrinsics_json

REALDATA = Path(__file__).parents[1] / ".." / "shared" / "realdata"
PCL_DEPTH = sorted((REALDATA / "pcl_grabber_rgbd_sequence" / "tiff").glob("*_depth.tiff"))
INTRINSICS = CameraIntrinsics(np.array([[525.0, 0, 319.5], [0, 525.0, 239.5], [0, 0, 1]]), 640, 480)


def synthetic_kinect_mm(near=0.7, far=1.7):
    """(480, 640) uint16 mm: a floor seen at a tilt (1/z linear in the row), a box, 10 % holes."""
    rows = np.arange(480, dtype=np.float64)[:, None]
    inverse = 1 / far + (1 / near - 1 / far) * rows / 479
    depth = np.broadcast_to(1 / inverse, (480, 640)).copy()
    depth[200:330, 250:400] = 0.85
    depth[np.random.default_rng(0).random(depth.shape) < 0.1] = 0
    return np.round(depth * 1000).astype(np.uint16)


@pytest.fixture(scope="module")
def kinect_mm():
    """A real Kinect depth frame in mm (PCL's grabber test data), or a synthetic one."""
    if PCL_DEPTH:
        return cv2.imread(str(PCL_DEPTH[0]), cv2.IMREAD_UNCHANGED)
    return synthetic_kinect_mm()


def median_m(units_mm):
    return float(np.median(units_mm[units_mm > 0])) / 1000


def frame_folder(root, stored, intrinsics_extra=None):
    """A one-frame folder whose depth PNG holds ``stored`` as is; intrinsics.json has no depth key."""
    (root / "color").mkdir(parents=True)
    (root / "depth").mkdir()
    write_color(root / "color" / "0001.png", np.zeros((480, 640, 3), np.uint8))
    cv2.imwrite(str(root / "depth" / "0001.png"), stored)
    data = {"width": 640, "height": 480, "intrinsic_matrix": INTRINSICS.K.ravel("F").tolist(),
            **(intrinsics_extra or {})}
    (root / "intrinsics.json").write_text(json.dumps(data))
    return root


def tum_folder(root, stored, suffix=".png"):
    """A one-frame TUM folder (no intrinsics.json: TUM's 5000 units per metre)."""
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    write_color(root / "rgb" / "1.000000.png", np.zeros((480, 640, 3), np.uint8))
    cv2.imwrite(str(root / "depth" / f"1.000000{suffix}"), stored)
    (root / "rgb.txt").write_text("1.000000 rgb/1.000000.png\n")
    (root / "depth.txt").write_text(f"1.000000 depth/1.000000{suffix}\n")
    return root


def info_check(capsys, path, *options):
    """(exit code, stdout, stderr lines) of `manipercept info PATH --check`."""
    code = main(["info", str(path), "--check", *options])
    captured = capsys.readouterr()
    return code, captured.out, captured.err.strip().splitlines()


def test_encodings_round_trip_and_sun_rotation_moves_the_low_bits_to_the_top():
    depth = np.array([[0.0, 0.5, 1.234, 8.191, 9.0]], np.float32)
    for encoding in DEPTH_ENCODINGS.values():
        np.testing.assert_allclose(encoding.decode(encoding.encode(depth)), depth, atol=0.5 / encoding.depth_scale)
    stored = DEPTH_ENCODINGS["sun_bitshift"].encode(depth)
    mm = np.array([[0, 500, 1234, 8191, 9000]], np.uint16)
    np.testing.assert_array_equal(stored, (mm << 3) | (mm >> 13))  # 9000 mm sets a top bit: it wraps to bit 0
    assert set(DEPTH_ENCODING_NAMES) == set(DEPTH_ENCODING_CHOICES)


def test_encoding_settings_override_by_level_and_refuse_contradictions(tmp_path):
    tum = DEPTH_ENCODINGS["tum"]
    assert depth_encoding("x", tum) == tum
    assert depth_encoding("x", tum, "mm") == DepthEncoding(1000.0)
    assert depth_encoding("x", tum, "sun_bitshift", 4000) == DepthEncoding(4000.0, "sun_bitshift")
    assert depth_encoding("x", tum, None, 10000) == DepthEncoding(10000.0)
    for name, scale, problem in [("mm", 5000, "depth_encoding mm means depth_scale 1000"),
                                 ("metres", None, "depth_encoding must be one of mm, tum, sun_bitshift"),
                                 (None, -1, "positive"), (None, True, "positive")]:
        with pytest.raises(InputError, match=problem):
            depth_encoding("x", tum, name, scale)
    path = tmp_path / "intrinsics.json"
    write_intrinsics_json(path, INTRINSICS, DEPTH_ENCODINGS["sun_bitshift"])
    assert json.loads(path.read_text())["depth_encoding"] == "sun_bitshift"
    assert read_camera_json(path)[1] == DEPTH_ENCODINGS["sun_bitshift"]


def test_plain_kinect_depth_passes_unwarned(tmp_path, capsys, kinect_mm):
    code, out, err = info_check(capsys, frame_folder(tmp_path / "f", kinect_mm))
    assert code == 0 and err == [] and "check: all 1 frames" in out


def test_tum_frame_in_a_frame_folder_warns_and_names_depth_scale_5000(tmp_path, capsys, kinect_mm):
    stored = np.round(kinect_mm.astype(np.float64) * 5).astype(np.uint16)  # TUM: 5000 units per metre
    folder = frame_folder(tmp_path / "f", stored)
    code, _, err = info_check(capsys, folder)
    # A table-top frame at 0.9 m reads 4.4 m: possible, so a warning, exit 0.
    assert code == 0 and len(err) == 1 and "warning" in err[0] and "0001.png" in err[0]
    assert "depth_scale 5000 (TUM) instead of 1000" in err[0]
    assert f"would give {median_m(kinect_mm):.2g} m" in err[0]
    for options in (["--depth-scale", "5000"], ["--depth-encoding", "tum"]):
        assert info_check(capsys, folder, *options)[::2] == (0, [])
    np.testing.assert_allclose(next(iter(open_frames(folder, depth_encoding="tum"))).depth,
                               kinect_mm / np.float32(1000), atol=1e-4)
    # The same key in intrinsics.json.
    keyed = frame_folder(tmp_path / "g", stored, {"depth_encoding": "tum"})
    assert info_check(capsys, keyed)[::2] == (0, [])


def test_tum_room_frame_in_a_frame_folder_fails():
    # A room at 1.5-3.5 m (TUM's fr1 scenes) read at 1000 units per metre: 7.5-17.5 m.
    stored = np.round(synthetic_kinect_mm(1.5, 3.5).astype(np.float64) * 5).astype(np.uint16)
    finding = check_depth(DepthEncoding(1000.0).decode(stored), DepthEncoding(1000.0))
    assert finding is not None and finding.severity == "error"
    assert "is implausible; depth_scale 5000 (TUM) instead of 1000 would give 2" in finding.problem


def test_sun_rgbd_bit_rotated_depth_fails_and_reads_with_sun_bitshift(tmp_path, capsys, kinect_mm):
    stored = (kinect_mm << 3) | (kinect_mm >> 13)
    folder = frame_folder(tmp_path / "f", stored)
    code, _, err = info_check(capsys, folder)
    assert code == 2 and len(err) == 1 and "0001.png" in err[0]
    assert "depth_encoding sun_bitshift" in err[0] and f"would give {median_m(kinect_mm):.2g} m" in err[0]
    assert info_check(capsys, folder, "--depth-encoding", "sun_bitshift")[::2] == (0, [])
    depth = next(iter(open_frames(folder, depth_encoding="sun_bitshift"))).depth
    np.testing.assert_allclose(depth, kinect_mm / np.float32(1000), atol=1e-4)


def test_raw_kinect_disparity_png_is_refused(tmp_path, capsys, kinect_mm):
    # Kinect v1 raw disparity from depth (Burrus' calibration: z = 1 / (3.3309 - 0.0030711 d)),
    # 2047 where there is no reading, as libfreenect gives it.
    z = kinect_mm.astype(np.float64) / 1000
    disparity = np.full(z.shape, 2047, np.uint16)
    valid = z > 0
    disparity[valid] = np.round((3.3309495161 - 1 / z[valid]) / 0.0030711016).astype(np.uint16)
    as_mm = disparity[disparity < 2047]
    assert 0.2 < np.median(as_mm) / 1000 < 8  # plausible as millimetres: why it went through
    code, _, err = info_check(capsys, frame_folder(tmp_path / "f", disparity))
    assert code == 2 and len(err) == 1 and "0001.png" in err[0]
    assert "raw Kinect 11-bit disparity" in err[0]


def test_pcl_millimetre_tiff_in_a_tum_folder_fails_and_names_depth_scale_1000(tmp_path, capsys, kinect_mm):
    folder = tum_folder(tmp_path / "t", kinect_mm, suffix=".tiff")
    code, _, err = info_check(capsys, folder)
    assert code == 2 and len(err) == 1 and "1.000000.tiff" in err[0]
    assert f"median depth {median_m(kinect_mm) / 5:.3g} m is implausible" in err[0]
    assert "depth_scale 1000 (mm) instead of 5000" in err[0]
    assert info_check(capsys, folder, "--depth-encoding", "mm")[::2] == (0, [])


def test_millimetres_in_a_float_npy_fail(tmp_path, capsys, kinect_mm):
    finding = check_depth(kinect_mm.astype(np.float32), None)
    assert finding is not None and finding.severity == "error" and "millimetres" in finding.problem


def test_frame_options_are_refused_for_bags_and_must_be_positive(tmp_path, capsys):
    from manipercept.core import RGBDFrame

    small = CameraIntrinsics(np.array([[60.0, 0, 31.5], [0, 60.0, 23.5], [0, 0, 1]]), 64, 48)
    frame = RGBDFrame(np.zeros((48, 64, 3), np.uint8), np.ones((48, 64), np.float32), small, stamp=1.0)
    write_bag(tmp_path / "take.mcap", [frame], small)
    assert main(["info", str(tmp_path / "take.mcap"), "--check", "--depth-scale", "5000"]) == 2
    assert "carry their unit" in capsys.readouterr().err
    with pytest.raises(InputError, match="carry their unit"):
        open_frames(tmp_path / "take.mcap", depth_encoding="tum")
    assert main(["info", str(tmp_path / "take.mcap"), "--depth-scale", "-3"]) == 2
    assert "--depth-scale" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["pcl_grabber_rgbd_sequence", "uois_lab_tabletop"])
def test_real_recordings_check_clean(capsys, name):
    if not (REALDATA / name).is_dir():
        pytest.skip(f"real data not found at {(REALDATA / name).resolve()}")
    code, out, err = info_check(capsys, REALDATA / name)
    assert code == 0 and err == [] and "check: all" in out


def test_info_and_centroids_share_the_frame_options():
    from manipercept.cli import build_parser
    from manipercept.commands.frame_options import frame_options

    parser = build_parser()
    centroids = parser.parse_args(["centroids", "--frames", "F", "--detections", "D", "--out", "O",
                                   "--depth-encoding", "sun_bitshift", "--depth-scale", "4000"])
    info = parser.parse_args(["info", "F", "--depth-encoding", "sun_bitshift", "--depth-scale", "4000"])
    assert frame_options(centroids) == frame_options(info) == {"depth_scale": 4000.0, "depth_encoding": "sun_bitshift"}
    with pytest.raises(InputError, match="--depth-scale"):
        frame_options(parser.parse_args(["info", "F", "--depth-scale", "0"]))
