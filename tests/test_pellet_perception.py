"""Pellet bin (seed 004): poses on synthetic heaps, surface classes, merged patches split by the
image, approachability against the walls (Eq. 1-2), disturbance detection, the bin-scan CLI."""

import argparse
import json
from pathlib import Path

import numpy as np
import pytest
from pellet_clouds import HEAP_BIN, camera_over_bin, pellet_heap, placed_pellets, render_image, score_poses
from scipy.spatial import cKDTree

from manipercept.commands import bin_scan
from manipercept.core.config import to_dict
from manipercept.core.records import RangeScan, RGBDFrame
from manipercept.core.se3 import apply
from manipercept.errors import InputError
from manipercept.estimate.pellets import estimate_pellets, patch_mean_curvature
from manipercept.io.clouds import read_cloud, write_cloud
from manipercept.io.intrinsics import write_intrinsics_json
from manipercept.manipulation.approachability import (
    BinGeometry,
    check_approach,
    clearance_angle,
    wall_distance,
    wall_pair,
)
from manipercept.manipulation.disturbance import delete_disturbed_points, disturbed_mask, noise_threshold
from manipercept.manipulation.pick_policy import PickPolicyConfig
from manipercept.pipelines.pellet_bin import PelletBinPipeline, PelletBinPipelineConfig
from manipercept.segment.cloud_conditioning import condition_cloud, crop_to_bin, scene_warnings
from manipercept.segment.region_growing import estimate_normals, grow_regions

PIPELINE = PelletBinPipeline(PelletBinPipelineConfig(bin_geometry=HEAP_BIN))
HEIGHT = 0.0155


def world_scan(heap) -> RangeScan:
    """The synthetic heap's scan, its points already in the world frame."""
    return RangeScan(heap.points_world, np.eye(4))


def photo(image, intrinsics, T_world_camera) -> RGBDFrame:
    """A grey render as a colour camera's frame (no depth)."""
    return RGBDFrame(np.repeat(image[..., None], 3, axis=2), None, intrinsics, T_world_camera=T_world_camera)


@pytest.fixture(scope="module")
def heaps():
    return {seed: pellet_heap(125, seed=seed) for seed in (0, 1, 2)}


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_heap_poses_within_2mm_and_5deg(heaps, seed):
    # Measured on seeds 0-11: 98.4-100 % found, median errors 0.15-0.34 mm and 0.21-0.31 deg.
    heap = heaps[seed]
    result = PIPELINE.process(world_scan(heap))
    score = score_poses(heap, np.array([p.center for p in result.pellets]), np.array([p.axis for p in result.pellets]))
    assert score["visible"] >= 55  # the paper's scans: 70-80 of 125 visible
    assert score["found"] >= 0.95
    assert np.median(score["position_mm"]) < 0.5 and np.median(score["axis_deg"]) < 1.0
    assert set(result.timings_ms) == {"crop", "condition", "normals", "region_growing", "estimate", "select"}
    assert all(0.0 <= p.confidence <= 1.0 for p in result.pellets)
    heights = [p.center[2] for p, a, g in zip(result.pellets, result.approach, result.graspable)
               if a.approachable and g and p.status == "qualified"]
    assert heights == sorted(heights, reverse=True)  # pick order: pickable and qualified first, highest first


def test_tops_and_sides_are_classified_as_seen(heaps):
    heap = heaps[0]
    config = PIPELINE.config
    points = condition_cloud(heap.points_world[crop_to_bin(heap.points_world, HEAP_BIN, config.wall_margin,
                                                           config.floor_margin)],
                             config.voxel_size, config.outlier_neighbours, config.outlier_std_ratio)
    surface = estimate_normals(points)
    patches = grow_regions(surface)
    estimates = estimate_pellets(points, surface, patches)
    # Truth of a conditioned point: the scan point nearest to it.
    _, nearest = cKDTree(heap.points_world).query(points)
    owner, on_cap = heap.point_pellet[nearest], heap.point_on_cap[nearest]
    right = total = 0
    for patch, estimate in zip(patches, estimates):
        pellets, counts = np.unique(owner[patch], return_counts=True)
        if pellets[np.argmax(counts)] < 0 or counts.max() < 0.9 * len(patch):
            continue  # a patch of floor or of several pellets has no one true class
        cap_share = on_cap[patch].mean()
        if 0.1 < cap_share < 0.9:
            continue
        total += 1
        right += (estimate.surface == "flat") == (cap_share >= 0.9)
    assert total >= 100
    assert right / total >= 0.97  # measured 1.0


def test_patch_mean_curvature_is_zero_on_a_top_and_half_the_inverse_radius_on_a_side():
    rng = np.random.default_rng(0)
    x, y = rng.uniform(-0.006, 0.006, (2, 400))
    plane = np.column_stack([x, y, 0.2 * x + rng.normal(0, 2e-4, 400)])
    assert abs(patch_mean_curvature(plane, np.tile([-0.196, 0.0, 0.981], (400, 1)))) < 5.0
    phi, t = rng.uniform(-1.3, 1.3, 400), rng.uniform(-0.007, 0.007, 400)
    normals = np.column_stack([np.sin(phi), np.zeros(400), np.cos(phi)])
    side = np.column_stack([0.006 * np.sin(phi), t, 0.006 * np.cos(phi)])
    assert patch_mean_curvature(side, normals) == pytest.approx(1 / 0.012, rel=0.05)


def test_touching_tops_merge_and_the_image_splits_them():
    truth = np.array([[0.01, 0.005, HEIGHT / 2], [0.022, 0.005, HEIGHT / 2]])  # standing, touching
    heap = placed_pellets(np.vstack([truth, [[-0.03, -0.02, 0.006]]]), [[0, 0, 1], [0, 0, 1], [1, 0.3, 0]],
                          height=HEIGHT)
    pair = [p for p in PIPELINE.process(world_scan(heap)).pellets if p.surface == "flat"]
    assert len(pair) == 1 and pair[0].status == "merged" and pair[0].extent[0] > 0.02
    intrinsics, T_world_camera = camera_over_bin()
    image = render_image(heap, intrinsics, T_world_camera)
    split = [p for p in PIPELINE.process(world_scan(heap), photo(image, intrinsics, T_world_camera)).pellets
             if p.surface == "flat"]
    assert len(split) == 2 and all(p.status == "qualified" for p in split)
    errors = np.linalg.norm(np.array(sorted(p.center.tolist() for p in split)) - truth, axis=1)
    assert errors.max() < 0.001  # measured 0.1-0.3 mm
    assert all(p.confidence > pair[0].confidence for p in split)


def test_image_leaves_a_heap_as_accurate():
    heap = pellet_heap(125, seed=0)
    intrinsics, T_world_camera = camera_over_bin()
    result = PIPELINE.process(world_scan(heap), photo(render_image(heap, intrinsics, T_world_camera), intrinsics,
                                                      T_world_camera))
    assert "image" in result.timings_ms
    score = score_poses(heap, np.array([p.center for p in result.pellets]), np.array([p.axis for p in result.pellets]))
    assert score["found"] >= 0.95  # measured 1.0, as without the image


# Approachability: a 200 x 150 mm bin, walls 80 mm high, a rod of radius 8 mm.
BIN = BinGeometry(inner_min=(0.0, 0.0), inner_max=(0.2, 0.15), floor_z=0.0, wall_top_z=0.08)
ROD = 0.008


def tilted(elevation_deg, azimuth_deg=0.0):
    e, a = np.radians(elevation_deg), np.radians(azimuth_deg)
    return np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])


def test_vertical_approach_in_the_middle_is_free():
    result = check_approach([0.1, 0.075, 0.02], [0, 0, 1], BIN, ROD)
    assert result.approachable and result.reason == "free"
    assert result.theta == pytest.approx(np.pi / 2) and result.gamma == 0.0


def test_steep_approach_toward_a_near_wall_is_skipped():
    # 10 mm from the east wall, 60 mm below its top, leaning 40 deg toward it (theta = 50 deg).
    result = check_approach([0.19, 0.075, 0.02], tilted(50.0), BIN, ROD)
    gamma = np.arctan2(0.06, 0.01) + np.arcsin(ROD / np.hypot(0.06, 0.01))  # 80.5 + 7.6 = 88.1 deg
    assert result.gamma == pytest.approx(gamma)
    assert not result.approachable and "38.1 deg" in result.reason


def test_shallow_approach_is_rerouted_by_the_needed_angle():
    # 80 mm from the east wall, 30 mm below its top, 20 deg above the floor plane.
    result = check_approach([0.12, 0.075, 0.05], tilted(20.0), BIN, ROD)
    gamma = np.arctan2(0.03, 0.08) + np.arcsin(ROD / np.hypot(0.03, 0.08))  # 20.6 + 5.4 = 25.9 deg
    assert result.gamma == pytest.approx(gamma) and result.approachable
    np.testing.assert_allclose(result.adjusted_normal, tilted(np.degrees(gamma) + 1.0), atol=1e-12)
    assert "re-routed by 6.9 deg" in result.reason
    assert check_approach([0.12, 0.075, 0.05], tilted(30.0), BIN, ROD).reason == "free"


def test_clearance_grows_nearer_the_wall_and_deeper():
    # The paper's tan(alpha) = g / h would make both shrink: alpha is atan2(h, g).
    near, far = clearance_angle(np.array([0.01, 0.05]), 0.03, ROD)
    shallow, deep = clearance_angle(0.03, np.array([0.01, 0.05]), ROD)
    assert near > far and deep > shallow
    assert clearance_angle(np.inf, 0.05, ROD) == 0.0


def test_wall_pair_and_distance_follow_the_quadrant():
    assert [wall_pair(np.array(d)) for d in ([1, 0.1], [-0.1, 1], [-1, -0.1], [0.1, -1])] == \
        [(0, 1), (1, 2), (2, 3), (3, 0)]
    # From (0.1, 0.1) toward +x+y: the north wall (y = 0.15) is 0.05 * sqrt(2) away, east 0.1 * sqrt(2).
    assert wall_distance(np.array([[0.1, 0.1]]), np.array([1.0, 1.0]), BIN)[0] == pytest.approx(0.05 * np.sqrt(2))


def test_rod_sides_and_face_keep_off_the_walls():
    # Leaning east 5 mm from the north wall: the center line is clear, the rod's side is not.
    side = check_approach([0.1, 0.145, 0.05], tilted(60.0), BIN, ROD)
    assert not side.approachable and side.gamma > np.radians(80)
    face = check_approach([0.1, 0.005, 0.05], [0, 0, 1], BIN, ROD)
    assert not face.approachable and "face" in face.reason


def test_disturbance_threshold_mask_and_deleted_points():
    rng = np.random.default_rng(0)
    scene = np.full((120, 160), 150.0)
    yy, xx = np.mgrid[:120, :160]
    scene[(xx - 60) ** 2 + (yy - 60) ** 2 < 15 ** 2] = 40.0  # a dark pellet
    frames = [np.clip(scene + rng.normal(0, 2.0, scene.shape), 0, 255).astype(np.uint8) for _ in range(6)]
    assert 8.0 < float(noise_threshold(frames, blur_sigma_px=0.0)) < 11.0  # 99.9 % of |N(0, 2 sqrt 2)|: 9.3
    threshold = noise_threshold(frames)
    assert 1.0 < float(threshold) < 1.8  # smoothed (sigma 2 px): noise / 7, 1.3 grey levels
    assert noise_threshold(frames, per_pixel=True).shape == scene.shape
    moved = scene.copy()
    moved[(xx - 60) ** 2 + (yy - 60) ** 2 < 15 ** 2] = 150.0
    moved[(xx - 75) ** 2 + (yy - 60) ** 2 < 15 ** 2] = 40.0  # pushed 15 px to the right
    after = np.clip(moved + rng.normal(0, 2.0, scene.shape), 0, 255).astype(np.uint8)
    mask = disturbed_mask(frames[-1], after, threshold)
    changed = np.abs(moved - scene) > 0
    assert mask[changed].mean() > 0.99
    far = ~(np.hypot(xx - 67, yy - 60) < 36)  # the discs reach 22 px out, the mask 6 px (grown) + blur
    assert not mask[far].any()
    # Black on black: the pellet only 4 grey levels off its background, pushed 6 px. Unsmoothed
    # differences drown in the noise; the smoothed ones do not.
    dark = np.full((120, 160), 36.0)
    dark[(xx - 60) ** 2 + (yy - 60) ** 2 < 15 ** 2] = 40.0
    dark_moved = np.full((120, 160), 36.0)
    dark_moved[(xx - 66) ** 2 + (yy - 60) ** 2 < 15 ** 2] = 40.0
    dark_frames = [np.clip(dark + rng.normal(0, 2.0, scene.shape), 0, 255).astype(np.uint8) for _ in range(4)]
    dark_after = np.clip(dark_moved + rng.normal(0, 2.0, scene.shape), 0, 255).astype(np.uint8)
    changed = dark != dark_moved
    plain = disturbed_mask(dark_frames[-1], dark_after, noise_threshold(dark_frames, blur_sigma_px=0.0),
                           blur_sigma_px=0.0)
    assert plain[changed].mean() < 0.2
    smooth = disturbed_mask(dark_frames[-1], dark_after, noise_threshold(dark_frames))
    assert smooth[changed].mean() > 0.9 and not smooth[far].any()
    intrinsics, T_world_camera = camera_over_bin(width=160, height=120)
    # A point on the scan plane under each pixel: those under the disturbed pixels go.
    pixels = np.column_stack([xx.ravel(), yy.ravel()]).astype(float)
    rays = intrinsics.normalized_rays(pixels)
    points_world = apply(T_world_camera, rays * 0.3)
    behind = apply(T_world_camera, np.array([[0.0, 0.0, -0.1]]))
    keep = delete_disturbed_points(np.vstack([points_world, behind]), mask, intrinsics, T_world_camera)
    np.testing.assert_array_equal(keep[:-1], ~mask.ravel())
    assert keep[-1]


def run_bin_scan(argv):
    parser = argparse.ArgumentParser()
    bin_scan.add_parser(parser.add_subparsers())
    args = parser.parse_args(["bin-scan", *argv])
    return args.command(args)


def write_json(path, data):
    path.write_text(json.dumps(data))
    return path


BIN_JSON = {"inner_min": list(HEAP_BIN.inner_min), "inner_max": list(HEAP_BIN.inner_max),
            "floor_z": HEAP_BIN.floor_z, "wall_top_z": HEAP_BIN.wall_top_z}


def test_bin_scan_round_trip(tmp_path, capsys):
    heap = pellet_heap(40, seed=3)
    write_cloud(tmp_path / "scan.ply", heap.points_world)
    bin_json = write_json(tmp_path / "bin.json", BIN_JSON)
    out = tmp_path / "poses.json"
    assert run_bin_scan(["--cloud", str(tmp_path / "scan.ply"), "--bin", str(bin_json), "--radius", "0.006",
                         "--height", "0.014:0.017", "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert "pellets" in capsys.readouterr().out
    pellets = result["pellets"]
    assert {"position", "axis", "approach_normal", "surface", "status", "confidence", "approachable",
            "adjusted_normal", "reason"} <= set(pellets[0])
    score = score_poses(heap, np.array([p["position"] for p in pellets]), np.array([p["axis"] for p in pellets]))
    assert score["found"] >= 0.95
    assert result["config"]["pellet"]["radius"] == 0.006


def test_bin_scan_writes_the_pick_policys_order_and_skips(tmp_path):
    heap = pellet_heap(40, seed=3)
    write_cloud(tmp_path / "scan.ply", heap.points_world)
    out = tmp_path / "poses.json"
    bin_json = write_json(tmp_path / "bin.json", BIN_JSON)
    assert run_bin_scan(["--cloud", str(tmp_path / "scan.ply"), "--bin", str(bin_json), "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    pellets = result["pellets"]
    assert result["policy"] == to_dict(PickPolicyConfig())
    assert result["pick_order"] == [i for i, p in enumerate(pellets) if p["skip"] is None]
    # Measured: 11 to pick of 38; 13 low confidence, 8 collision avoided, 3 too steep, 3 not graspable.
    assert len(result["pick_order"]) >= 5
    assert {p["skip"] for p in pellets} - {None} <= {"collision avoided", "not graspable", "low confidence", "merged",
                                                     "too steep"}  # one scan: nothing disturbed or failed yet
    min_up = np.cos(np.radians(PickPolicyConfig().max_approach_tilt_deg))
    for p in pellets:  # the rules in the policy's order
        if not p["approachable"]:
            assert p["skip"] == "collision avoided"
        elif not p["graspable"]:
            assert p["skip"] == "not graspable"
        elif p["skip"] == "low confidence":
            assert p["confidence"] <= 0.8  # rounded to 4 digits
        elif p["status"] == "merged":
            assert p["skip"] == "merged"
        elif p["adjusted_normal"][2] < min_up:
            assert p["skip"] == "too steep"
        else:
            assert p["skip"] is None


def test_bin_scan_with_the_image_splits_a_merged_pair(tmp_path):
    heap = placed_pellets([[0.01, 0.005, HEIGHT / 2], [0.022, 0.005, HEIGHT / 2]], [[0, 0, 1], [0, 0, 1]],
                          height=HEIGHT)
    intrinsics, T_world_camera = camera_over_bin()
    from manipercept.io.images import write_color

    write_color(tmp_path / "image.png", np.repeat(render_image(heap, intrinsics, T_world_camera)[..., None], 3, 2))
    write_intrinsics_json(tmp_path / "camera.json", intrinsics)
    write_json(tmp_path / "calib.json", {"T_world_camera": T_world_camera.tolist()})
    write_cloud(tmp_path / "scan.ply", heap.points_world)
    out = tmp_path / "poses.json"
    run_bin_scan(["--cloud", str(tmp_path / "scan.ply"), "--bin", str(write_json(tmp_path / "bin.json", BIN_JSON)),
                  "--image", str(tmp_path / "image.png"), "--camera", str(tmp_path / "camera.json"),
                  "--calib", str(tmp_path / "calib.json"), "--out", str(out)])
    pellets = json.loads(out.read_text())["pellets"]
    assert len(pellets) == 2 and all(p["status"] == "qualified" for p in pellets)


@pytest.fixture
def scan_files(tmp_path):
    heap = placed_pellets([[0.0, 0.0, 0.006]], [[1, 0, 0]])
    write_cloud(tmp_path / "scan.ply", heap.points_world)
    intrinsics, T_world_camera = camera_over_bin(width=64, height=48)
    from manipercept.io.images import write_color

    write_color(tmp_path / "small.png", np.zeros((40, 64, 3), np.uint8))
    write_intrinsics_json(tmp_path / "camera.json", intrinsics)
    write_json(tmp_path / "calib.json", {"T_world_camera": T_world_camera.tolist()})
    write_json(tmp_path / "bin.json", BIN_JSON)
    return tmp_path


def test_bin_scan_input_errors(scan_files):
    d = scan_files
    base = ["--out", str(d / "out.json")]
    (d / "empty.ply").write_text("ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n"
                                 "property float z\nend_header\n")
    write_cloud(d / "nan.ply", np.array([[0.0, 0.0, 0.01], [np.nan, 0.0, 0.01], [0.01, 0.0, 0.01]]))
    far = write_json(d / "far.json", {**BIN_JSON, "inner_min": [1.0, 1.0], "inner_max": [1.1, 1.1]})
    cases = [
        (["--cloud", str(d / "empty.ply")], "empty.ply", "no points"),
        (["--cloud", str(d / "nan.ply")], "nan.ply", "1 points have NaN"),
        (["--cloud", str(d / "scan.ply"), "--bin", str(far)], "scan.ply", "no points inside the bin"),
        (["--cloud", str(d / "scan.ply"), "--image", str(d / "small.png"), "--camera", str(d / "camera.json"),
          "--calib", str(d / "calib.json")], "small.png", "64x40"),
        (["--cloud", str(d / "scan.ply"), "--height", "0.017:0.014"], "--height", "MIN <= MAX"),
        (["--cloud", str(d / "scan.ply"), "--height", "tall"], "--height", "MIN:MAX"),
        (["--cloud", str(d / "scan.ply"), "--image", str(d / "small.png")], "--image", "needs --camera"),
        (["--cloud", str(d / "scan.ply"), "--bin", str(write_json(d / "bad.json", {"floor_z": 0}))], "bad.json",
         "missing key"),
    ]
    for argv, source, problem in cases:
        with pytest.raises(InputError) as error:
            run_bin_scan(argv + base)
        assert source in error.value.source and problem in error.value.problem, (argv, str(error.value))


def write_organised_pcd(path, points, width):
    """A binary PCD grid of ``width`` columns: the points, then NaN rows to fill it (a sensor's no-reading)."""
    height = -(-len(points) // width) + 3
    grid = np.full((width * height, 3), np.nan, np.float32)
    grid[:len(points)] = points
    header = (f"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {width}\nHEIGHT {height}\n"
              f"VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {width * height}\nDATA binary\n")
    path.write_bytes(header.encode() + grid.tobytes())
    return width * height - len(points)


def test_bin_scan_drops_the_nan_points_of_an_organised_cloud(tmp_path, capsys):
    heap = pellet_heap(40, seed=3)
    nan_count = write_organised_pcd(tmp_path / "scan.pcd", heap.points_world, width=640)
    out = tmp_path / "poses.json"
    bin_json = write_json(tmp_path / "bin.json", BIN_JSON)
    assert run_bin_scan(["--cloud", str(tmp_path / "scan.pcd"), "--bin", str(bin_json), "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert f"dropped {nan_count} non-finite points of the organised cloud" in captured.out
    assert captured.err == ""  # a bin of pellets: no warning
    result = json.loads(out.read_text())
    assert result["dropped_non_finite"] == nan_count and result["warnings"] == []
    pellets = result["pellets"]
    score = score_poses(heap, np.array([p["position"] for p in pellets]), np.array([p["axis"] for p in pellets]))
    assert score["found"] >= 0.95


def tilted_table(tilt_deg=50.0, spacing=0.004):
    """A table top 0.6 m x 0.6 m, 1 m in front of a camera, in the camera's frame (z forward), with a box on it."""
    u, v = np.meshgrid(np.arange(-0.3, 0.3, spacing), np.arange(-0.3, 0.3, spacing))
    tilt = np.radians(tilt_deg)
    table = np.stack([u.ravel(), v.ravel() * np.cos(tilt), 1.0 + v.ravel() * np.sin(tilt)], axis=1)
    box = table[(np.abs(u.ravel()) < 0.05) & (np.abs(v.ravel()) < 0.05)] - [0.0, 0.1 * np.sin(tilt), 0.1 * np.cos(tilt)]
    return np.vstack([table, box])


def test_bin_scan_warns_on_a_table_scene_in_a_camera_frame(tmp_path, capsys):
    write_cloud(tmp_path / "table.ply", tilted_table())
    out = tmp_path / "poses.json"
    assert run_bin_scan(["--cloud", str(tmp_path / "table.ply"), "--out", str(out)]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "table.ply" in err[0] and "no bin found" in err[0] and "tilted 50 deg" in err[0]
    assert json.loads(out.read_text())["warnings"] == [err[0].split("table.ply: ", 1)[1]]


def test_bin_scan_warns_when_the_bin_holds_little_of_the_cloud(tmp_path, capsys):
    heap = pellet_heap(40, seed=3)
    write_cloud(tmp_path / "scan.ply", heap.points_world)
    corner = write_json(tmp_path / "corner.json", {**BIN_JSON, "inner_min": [0.06, 0.045], "inner_max": [0.3, 0.3]})
    assert run_bin_scan(["--cloud", str(tmp_path / "scan.ply"), "--bin", str(corner),
                         "--out", str(tmp_path / "poses.json")]) == 0
    err = capsys.readouterr().err
    assert "lie inside the bin: no bin found" in err


def test_bin_scan_warns_when_few_patches_fit_the_pellet(tmp_path, capsys):
    heap = pellet_heap(40, seed=3)  # 6 mm pellets, scanned as 12 mm ones
    write_cloud(tmp_path / "scan.ply", heap.points_world)
    out = tmp_path / "poses.json"
    bin_json = write_json(tmp_path / "bin.json", BIN_JSON)
    assert run_bin_scan(["--cloud", str(tmp_path / "scan.ply"), "--bin", str(bin_json), "--radius", "0.012",
                         "--height", "0.028:0.034", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "estimates fit a pellet of radius 12 mm: no bin of such pellets found" in err
    assert len(json.loads(out.read_text())["warnings"]) == 1


REAL_SCENES = Path(__file__).parents[1] / ".." / "shared" / "realdata" / "pcl_real_scenes"


@pytest.mark.parametrize("name", ["milk_cartoon_all_small_clorox", "table_scene_mug_stereo_textured"])
def test_real_camera_frame_scenes_are_no_bin(name):
    path = REAL_SCENES / f"{name}.pcd"
    if not path.is_file():
        pytest.skip(f"real data not found at {path.resolve()}")
    points, _ = read_cloud(path)
    bin_geometry = bin_scan._bin_of_cloud(points)
    inside = crop_to_bin(points, bin_geometry, PelletBinPipelineConfig().wall_margin,
                         PelletBinPipelineConfig().floor_margin)
    warnings = scene_warnings(points, inside)
    assert len(warnings) == 1 and "no bin found" in warnings[0] and "tilted" in warnings[0]
