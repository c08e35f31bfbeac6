"""Stereo perception against ground truth: a textured cube on a textured belt under an ideal
rectified rig (1024 x 1024, f = 1236 px, B = 63.5 mm, 0.5 m up), real Middlebury pairs, PFM
files and the ``stereo`` commands."""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from manipercept.bench.stereo import MIDDLEBURY_SCENES, bench_middlebury
from manipercept.calibrate import StereoCalibration
from manipercept.commands.stereo import add_parser
from manipercept.core.camera import CameraIntrinsics
from manipercept.core.records import Detection, StereoFrame
from manipercept.core.se3 import apply, invert, make_T
from manipercept.errors import InputError
from manipercept.estimate.color import mean_color
from manipercept.io.pfm import read_pfm, write_pfm
from manipercept.pipelines.conveyor_stereo import METHODS, ConveyorStereoPipeline, ConveyorStereoPipelineConfig
from manipercept.sim.stereo import StereoRig
from manipercept.sim.textures import textured_cube_on_belt
from manipercept.sim.world import World
from manipercept.stereo.cube import CubeConfig, mean_position, plane_in_camera
from manipercept.stereo.dense import DenseConfig, SGBMConfig, dense_disparity, region_disparity, to_grey
from manipercept.stereo.locate import LocateConfig, get_locator, locate

SIZE, FOCAL, BASELINE, HEIGHT = 1024, 1236.0, 0.0635, 0.5
INTRINSICS = CameraIntrinsics(np.array([[FOCAL, 0, (SIZE - 1) / 2], [0, FOCAL, (SIZE - 1) / 2], [0, 0, 1.0]]),
                              SIZE, SIZE)
MIDDLEBURY = Path(__file__).parents[1] / ".." / "shared" / "realdata" / "middlebury_2001"


@dataclasses.dataclass(frozen=True)
class CubeScene:
    left: np.ndarray
    right: np.ndarray
    disparity_true: np.ndarray
    detection: Detection
    centroid_camera: np.ndarray
    edge: float


def render_cube(edge: float, xy: tuple[float, float], yaw: float, seed: int) -> CubeScene:
    """The rig's pair of one cube; the left camera sits above the origin, offset half a baseline."""
    with World(seed=seed) as world:
        _, cube = textured_cube_on_belt(world, np.random.default_rng(seed), edge, xy, yaw)
        rig = StereoRig(INTRINSICS, make_T(np.diag([1.0, -1.0, -1.0]), [-BASELINE / 2, 0.0, HEIGHT]), BASELINE)
        capture = rig.capture(world, np.random.default_rng(seed))
        centroid = apply(invert(capture.T_world_left), world.centroid_world(cube))
    mask = capture.instance_mask_left == cube
    rows, cols = np.nonzero(mask)
    box = np.array([cols.min(), rows.min(), cols.max() + 1, rows.max() + 1], dtype=np.float64)
    detection = Detection(box, "cube", 1.0, mask)
    return CubeScene(capture.frame.left, capture.frame.right, capture.disparity_true(), detection, centroid, edge)


# Near the image center, and off to one side at another yaw, where two side faces show.
POSES = {"center": (0.040, (0.01, 0.005), 0.3, 1), "side": (0.045, (0.06, -0.04), 1.1, 2)}


@functools.cache
def posed_scene(name: str) -> CubeScene:
    return render_cube(*POSES[name])  # about 1 s a pair: rendered once per session


@pytest.fixture(params=list(POSES))
def scene(request) -> CubeScene:
    return posed_scene(request.param)


@pytest.fixture
def center_scene() -> CubeScene:
    return posed_scene("center")


def error_mm(position: np.ndarray, truth: np.ndarray) -> float:
    return float(np.linalg.norm(position - truth) * 1000.0)


# -- the cube's centroid ------------------------------------------------------------------------
def test_dense_centroid_within_1p5_mm(scene):
    result = locate(scene.left, scene.right, INTRINSICS, BASELINE, scene.detection)
    assert result.reason is None
    assert error_mm(result.position, scene.centroid_camera) < 1.5  # measured 0.3-0.7 mm over 8 poses
    cube = result.detail
    assert abs(cube.edge - scene.edge) < 1.5e-3
    assert np.degrees(np.arccos(cube.top_normal[2])) < 1.0  # the belt is square to the optical axis
    assert set(result.times_ms) == {"grey", "disparity", "cube"}


def test_dense_centroid_from_box_alone_and_known_edge(center_scene):
    box_only = dataclasses.replace(center_scene.detection, mask=None)
    result = locate(center_scene.left, center_scene.right, INTRINSICS, BASELINE, box_only)
    assert error_mm(result.position, center_scene.centroid_camera) < 1.5  # the belt in the box is peeled off
    known = LocateConfig(cube=CubeConfig(known_edge=center_scene.edge))
    result = locate(center_scene.left, center_scene.right, INTRINSICS, BASELINE, center_scene.detection, config=known)
    assert result.detail.edge == center_scene.edge
    assert error_mm(result.position, center_scene.centroid_camera) < 1.5


def test_region_disparity_matches_the_true_disparity(center_scene):
    box = center_scene.detection.box
    truth = center_scene.disparity_true
    region = region_disparity(to_grey(center_scene.left), to_grey(center_scene.right), box,
                              (FOCAL * BASELINE / 0.75, FOCAL * BASELINE / 0.38))
    h, w = region.disparity.shape
    assert (region.x0, region.y0, w, h) == (int(box[0]), int(box[1]), int(box[2] - box[0]), int(box[3] - box[1]))
    valid = np.isfinite(region.disparity)
    assert valid.mean() > 0.85
    error = np.abs(region.disparity - truth[region.y0:region.y0 + h, region.x0:region.x0 + w])[valid]
    # SGBM's own sub-pixel step is biased towards integers by up to 0.2 px (see refine_disparity_plane).
    assert np.median(error) < 0.25 and np.mean(error > 1.0) < 0.02


def test_paper_methods_see_the_surface_not_the_centroid(center_scene):
    """Algorithm 1 and 2 average the visible surface: up to half an edge in front of the centroid."""
    s = center_scene
    feature = locate(s.left, s.right, INTRINSICS, BASELINE, s.detection, "feature")
    assert feature.reason is None and feature.detail.matches >= 50
    assert error_mm(feature.position, s.centroid_camera) < 20.0  # measured 6-15 mm at 1024, 14-20 at 2048
    low, high = feature.detail.disparity_range
    assert FOCAL * BASELINE / HEIGHT - 3 < low < high < FOCAL * BASELINE / (HEIGHT - s.edge) + 3
    block = locate(s.left, s.right, INTRINSICS, BASELINE, s.detection, "block_matching")
    assert (block.position is None) != (block.reason is None)
    assert block.position is not None and block.position[2] < s.centroid_camera[2]
    assert set(block.times_ms) == {"grey", "features", "disparity", "position"}
    region = region_disparity(to_grey(s.left), to_grey(s.right), s.detection.box, (100.0, 220.0))
    h, w = region.disparity.shape
    surface = mean_position(region, s.detection.mask[region.y0:region.y0 + h, region.x0:region.x0 + w], INTRINSICS,
                            BASELINE)
    assert 0.3 * s.edge < s.centroid_camera[2] - surface[2] < 0.55 * s.edge


def test_no_texture_gives_a_reason_not_a_position():
    flat = np.full((200, 300, 3), 128, np.uint8)
    detection = Detection(np.array([100.0, 50.0, 180.0, 130.0]), "cube")
    intrinsics = CameraIntrinsics(np.array([[300.0, 0, 150], [0, 300.0, 100], [0, 0, 1]]), 300, 200)
    config = LocateConfig(depth_range_m=(0.5, 1.0))
    for method in ("feature", "block_matching", "dense"):
        result = locate(flat, flat, intrinsics, BASELINE, detection, method, config)
        assert result.position is None and result.reason


def test_unknown_method_and_mismatched_images_are_rejected(center_scene):
    with pytest.raises(ValueError, match="dense"):
        get_locator("sgbm")
    with pytest.raises(ValueError, match="right"):
        locate(center_scene.left, center_scene.right[:-1], INTRINSICS, BASELINE, center_scene.detection)


def test_disparity_plane_maps_to_the_camera_plane():
    rng = np.random.default_rng(3)
    for _ in range(20):
        normal = rng.normal(size=3) * [0.3, 0.3, 0.0] + [0.0, 0.0, 1.0]
        normal /= np.linalg.norm(normal)
        distance = rng.uniform(0.3, 1.0)
        pixels = rng.uniform(0, SIZE, size=(3, 2))
        rays = INTRINSICS.normalized_rays(pixels)
        points = rays * (distance / (rays @ normal))[:, None]
        d = FOCAL * BASELINE / points[:, 2]
        plane = np.linalg.solve(np.column_stack([pixels, np.ones(3)]), d)
        fitted_normal, fitted_distance = plane_in_camera(plane, INTRINSICS, BASELINE)
        assert np.allclose(fitted_normal, normal, atol=1e-9) and fitted_distance == pytest.approx(distance)


# -- full-frame disparity ---------------------------------------------------------------------------
def shifted_pair(shift: int, flat_box: tuple[int, int, int, int] | None = None,
                 size: tuple[int, int] = (64, 160)) -> tuple[np.ndarray, np.ndarray]:
    """A grey texture seen at disparity ``shift`` everywhere: left(x) = right(x - shift).

    The left image's first ``shift`` columns are not in the right view. ``flat_box`` (x0, y0,
    x1, y1 in the left image) is painted one flat grey in both views, at the same disparity.
    """
    H, W = size
    texture = cv2.GaussianBlur(np.random.default_rng(3).uniform(0, 255, (H, W + shift)), (0, 0), 0.8)
    left, right = texture[:, :W].copy(), texture[:, shift:W + shift].copy()
    if flat_box is not None:
        x0, y0, x1, y1 = flat_box
        left[y0:y1, x0:x1] = right[y0:y1, x0 - shift:x1 - shift] = 128.0
    return left.astype(np.uint8), right.astype(np.uint8)


def test_max_disparity_16_searches_16_at_every_pixel_the_range_covers():
    left, right = shifted_pair(16)
    disparity = dense_disparity(left, right, max_disparity=16, config=DenseConfig(fill="none"))
    # Every left pixel whose match lies in the right image (x >= 16, half a block in),
    # the left edge included, where OpenCV's matcher alone is blind.
    covered = disparity[2:-2, 16 + 2:-2]
    assert np.mean(np.abs(covered - 16.0) < 0.25) > 0.99
    assert np.all(disparity[np.isfinite(disparity)] <= 16.0)


def test_max_disparity_16_does_not_search_17():
    left, right = shifted_pair(17)
    raw = dense_disparity(left, right, max_disparity=16, config=DenseConfig(fill="none"))
    assert not np.any(np.abs(raw - 17.0) < 0.5)  # the match exists but lies outside 0..16
    assert np.isfinite(raw).mean() < 0.05
    filled = dense_disparity(left, right, max_disparity=16)
    assert np.all(filled[np.isfinite(filled)] <= 16.0)
    # Reference: asked for 17, the same pair is found.
    assert np.mean(np.abs(dense_disparity(left, right, max_disparity=17)[2:-2, 19:-2] - 17.0) < 0.25) > 0.99


def test_fill_leaves_fewer_invalid_pixels_and_fills_them_right():
    flat = (60, 20, 90, 44)
    left, right = shifted_pair(12, flat_box=flat)
    raw = dense_disparity(left, right, max_disparity=31, config=DenseConfig(fill="none"))
    filled = dense_disparity(left, right, max_disparity=31)
    assert np.mean(~np.isfinite(raw)) > 0.05  # the flat patch and the band the right view lacks
    assert np.mean(~np.isfinite(filled)) < 0.1 * np.mean(~np.isfinite(raw))
    patch = filled[flat[1]:flat[3], flat[0]:flat[2]]
    assert np.median(np.abs(patch - 12.0)) < 0.5


def test_full_frame_config_refuses_the_second_pass():
    with pytest.raises(ValueError, match="left_right_check"):
        DenseConfig(sgbm=SGBMConfig(left_right_check=True))


# -- real pairs -----------------------------------------------------------------------------------
@pytest.mark.skipif(not MIDDLEBURY.is_dir(), reason="Middlebury 2001 pairs not present (../shared/realdata)")
@pytest.mark.parametrize("scene, limit", [
    (MIDDLEBURY_SCENES[0], 0.70),  # tsukuba: measured 2.64 % against SGBM's 4.61 % (x0.57)
    (MIDDLEBURY_SCENES[1], 0.25),  # venus: measured 1.20 % against 9.02 % (x0.13)
])
def test_middlebury_bad2_below_plain_sgbm(scene, limit):
    """All ground-truth pixels, invalid counted wrong, the same range for both (bench stereo's protocol)."""
    result = bench_middlebury(MIDDLEBURY / scene.name, scene, repeats=1)
    assert result["bad2_ratio"] < limit
    assert result["invalid_pct"]["ours"] < 0.1


# -- PFM --------------------------------------------------------------------------------------------
def test_pfm_round_trip_keeps_inf_and_row_order(tmp_path):
    image = np.arange(12, dtype=np.float32).reshape(3, 4) / 3
    image[0, 1] = np.inf
    path = write_pfm(tmp_path / "d.pfm", image)
    assert path.read_bytes().startswith(b"Pf\n4 3\n-1\n")
    assert np.array_equal(read_pfm(path), image)
    # Bottom row first in the file.
    assert np.frombuffer(path.read_bytes()[-16:], "<f4").tolist() == image[0].tolist()


@pytest.mark.parametrize("content, problem", [(b"P5\n4 3\n255\n", "not a PFM"),
                                              (b"PF\n1 1\n-1\n" + bytes(12), "colour"),
                                              (b"Pf\n4 3\n-1\n" + bytes(40), "needs 48"),
                                              (b"Pf\n1 1\n-1e\n" + bytes(4), "not a number")])
def test_garbled_pfm_is_an_input_error(tmp_path, content, problem):
    path = tmp_path / "bad.pfm"
    path.write_bytes(content)
    with pytest.raises(InputError, match=problem):
        read_pfm(path)


# -- the conveyor-stereo pipeline ------------------------------------------------------------------
def test_pipeline_takes_a_stereo_frame_and_reads_the_cubes_class(tmp_path, center_scene):
    s = center_scene
    calibration = StereoCalibration.from_json(ideal_calibration(tmp_path / "calib.json"))
    cube_color = mean_color(s.left[s.detection.mask][None])
    palette = {"cube": tuple(cube_color / 255.0), "other": (0.1, 0.1, 0.9)}
    pipeline = ConveyorStereoPipeline(calibration, ConveyorStereoPipelineConfig(palette=palette))
    frame = StereoFrame(s.left, s.right, INTRINSICS, INTRINSICS, make_T(None, [BASELINE, 0.0, 0.0]))
    belt = Detection(np.array([0.0, 0.0, 50.0, 50.0]), "belt")
    result = pipeline.process(frame, [belt, s.detection])
    (cube,) = result.workpieces  # the belt's label is not a workpiece's
    assert cube.cube_class == "cube"
    # The ideal rig's rectification is the identity: the pair's rows give what the whole pair gives.
    for method in METHODS:
        alone = locate(s.left, s.right, INTRINSICS, BASELINE, s.detection, method)
        np.testing.assert_allclose(cube.positions[method], alone.position, atol=1e-9)
        assert cube.reasons[method] is None
    assert error_mm(cube.positions["dense"], s.centroid_camera) < 1.5
    assert np.linalg.norm(cube.face_direction_left) == pytest.approx(1.0)
    assert set(cube.times_ms) == set(METHODS) and result.rectify_ms > 0
    stages = pipeline.timer.stats()
    assert set(stages) == {"rectify", *METHODS, "classify"} and stages["classify"]["count"] == 1
    assert cube.times_ms["dense"] == pytest.approx(stages["dense"]["mean"] + stages["classify"]["mean"])
    assert pipeline.process(frame, [belt]).workpieces == []


# -- the commands ------------------------------------------------------------------------------------
def run_cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    add_parser(parser.add_subparsers())
    args = parser.parse_args(argv)
    return args.command(args)


@pytest.fixture
def pair_files(tmp_path, center_scene):
    paths = [tmp_path / "000.png", tmp_path / "000_right.png"]
    for path, image in zip(paths, (center_scene.left, center_scene.right)):
        cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    return paths


def ideal_calibration(path: Path) -> Path:
    """CALIB.json of the ideal rig: identity rectification, right camera at +B along x."""
    K = INTRINSICS.K
    P2 = np.column_stack([K, [-FOCAL * BASELINE, 0, 0]])
    Q = np.array([[1, 0, 0, -K[0, 2]], [0, 1, 0, -K[1, 2]], [0, 0, 0, FOCAL], [0, 0, 1 / BASELINE, 0]])
    data = {"K_left": K, "dist_left": np.zeros(5), "K_right": K, "dist_right": np.zeros(5), "R": np.eye(3),
            "T": [-BASELINE, 0, 0], "R1": np.eye(3), "R2": np.eye(3), "P1": np.column_stack([K, np.zeros(3)]),
            "P2": P2, "Q": Q, "image_size": [SIZE, SIZE], "rms_px": 0.0, "mean_reprojection_px": 0.0,
            "per_view_px": [], "used_views": [], "rejected_views": []}
    path.write_text(json.dumps({k: np.asarray(v).tolist() if k[0] in "KdRTPQ" else v for k, v in data.items()}))
    return path


def test_cli_disparity_without_calibration(tmp_path, pair_files, center_scene):
    out = tmp_path / "disp.pfm"
    assert run_cli(["stereo", "disparity", "--left", str(pair_files[0]), "--right", str(pair_files[1]),
                    "--max-disparity", "200", "--out", str(out)]) == 0
    disparity = read_pfm(out)
    mask = center_scene.detection.mask & np.isfinite(disparity)
    assert mask.sum() > 0.8 * center_scene.detection.mask.sum()
    assert np.median(np.abs(disparity - center_scene.disparity_true)[mask]) < 0.2


def test_cli_locate_with_ideal_calibration(tmp_path, pair_files, center_scene):
    cv2.imwrite(str(tmp_path / "mask.png"), center_scene.detection.mask.astype(np.uint8) * 255)
    dets = tmp_path / "dets.json"
    inside = {"label": "cube", "box": center_scene.detection.box.tolist(), "mask": "mask.png"}
    dets.write_text(json.dumps({"000": [inside, {"label": "cube", "box": [2000, 2000, 2100, 2100]}]}))
    out = tmp_path / "pos.json"
    assert run_cli(["stereo", "locate", "--left", str(pair_files[0]), "--right", str(pair_files[1]),
                    "--calib", str(ideal_calibration(tmp_path / "calib.json")), "--detections", str(dets),
                    "--out", str(out)]) == 0
    found, outside = json.loads(out.read_text())["objects"]
    assert found["method"] == "dense" and found["reason"] is None
    assert error_mm(np.array(found["position"]), center_scene.centroid_camera) < 1.5
    assert outside["position"] is None and outside["reason"]


def test_cli_input_errors(tmp_path, pair_files):
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.zeros((100, 120, 3), np.uint8))
    broken = tmp_path / "broken.png"
    broken.write_bytes(pair_files[0].read_bytes()[:500])
    calib = ideal_calibration(tmp_path / "calib.json")
    left, right = str(pair_files[0]), str(pair_files[1])
    cases = [
        (["disparity", "--left", left, "--right", str(small), "--out", str(tmp_path / "d.pfm")],
         "small.png: image is 120x100"),
        (["disparity", "--left", str(broken), "--right", right, "--out", str(tmp_path / "d.pfm")], "broken.png"),
        (["disparity", "--left", left, "--right", right, "--out", str(tmp_path / "d.tif")], "--out"),
        (["disparity", "--left", str(small), "--right", str(small), "--calib", str(calib),
          "--out", str(tmp_path / "d.pfm")], "calibration is 1024x1024"),
        (["locate", "--left", left, "--right", right, "--calib", str(calib), "--detections",
          str(tmp_path / "none.json"), "--out", str(tmp_path / "p.json")], "none.json"),
    ]
    for argv, message in cases:
        with pytest.raises(InputError, match=message):
            run_cli(["stereo", *argv])
    with pytest.raises(SystemExit):  # locate needs the calibration
        run_cli(["stereo", "locate", "--left", left, "--right", right, "--detections", "d.json", "--out", "p.json"])


def test_a_pair_without_texture_has_no_disparity_not_zero(tmp_path, capsys):
    # SGBM returns its range's first disparity (0: "far away") where there is nothing to match.
    from manipercept.cli import main
    from manipercept.stereo.dense import dense_disparity

    flat = np.full((48, 64), 128, np.uint8)
    assert not np.isfinite(dense_disparity(flat, flat, 16)).any()
    textured = np.random.default_rng(0).integers(0, 256, (48, 64)).astype(np.uint8)
    textured[:, 40:] = 255  # a saturated band
    disparity = dense_disparity(textured, textured, 16, DenseConfig(fill="none"))
    assert np.isfinite(disparity[:, 5:30]).mean() > 0.9 and not np.isfinite(disparity[:, 44:]).any()
    for name in ("L.png", "R.png"):
        cv2.imwrite(str(tmp_path / name), flat)
    assert main(["stereo", "disparity", "--left", str(tmp_path / "L.png"), "--right", str(tmp_path / "R.png"),
                 "--max-disparity", "16", "--out", str(tmp_path / "D.npy")]) == 0
    assert capsys.readouterr().err.splitlines() == [
        f"manipercept: warning: {tmp_path / 'L.png'}: no pixel could be matched (no texture in the images?)"]


def test_cli_locate_runs_an_onnx_detector_on_the_left_image(tmp_path, pair_files, center_scene):
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper, numpy_helper

    # A v8-style head ([1, 4 + classes, N], xywh in the 640 px letterboxed input) that always
    # finds the centered cube: the 1024 px frame is scaled by 640/1024, without padding.
    x0, y0, x1, y1 = center_scene.detection.box * (640 / SIZE)
    head = np.zeros((1, 5, 8), np.float32)  # more candidates than channels: the v8 layout is read as such
    head[0, :, 0] = (x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0, 0.9
    graph = helper.make_graph(
        [helper.make_node("Constant", [], ["output0"], value=numpy_helper.from_array(head, "output0"))], "yolo",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, 640, 640])],
        [helper.make_tensor_value_info("output0", TensorProto.FLOAT, list(head.shape))])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    helper.set_model_props(model, {"names": "{0: 'cube'}"})
    onnx.save(model, str(tmp_path / "cubes.onnx"))
    out, calib = tmp_path / "pos.json", ideal_calibration(tmp_path / "calib.json")
    pair = ["stereo", "locate", "--left", str(pair_files[0]), "--right", str(pair_files[1]), "--calib", str(calib)]
    assert run_cli([*pair, "--detector", f"onnx:{tmp_path / 'cubes.onnx'}", "--out", str(out)]) == 0
    (found,) = json.loads(out.read_text())["objects"]
    assert found["label"] == "cube" and error_mm(np.array(found["position"]), center_scene.centroid_camera) < 3.0
    for extra, message in ((["--detector", "geometric"], "geometric needs a depth image"), ([], "give either"),
                           (["--classes", str(tmp_path / "c.txt"), "--detections", str(tmp_path / "d.json")],
                            "not both")):
        with pytest.raises(InputError, match=message):
            run_cli([*pair, *extra, "--out", str(tmp_path / "other.json")])
    assert not (tmp_path / "other.json").exists()
