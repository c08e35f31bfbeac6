"""The geometric detector: objects on a support from depth alone (detect/geometric.py).

Synthetic scenes are ray cast exactly (a table, axis-aligned boxes, spheres) through a pinhole
camera looking down at the table, with the true instance of every pixel; the real scenes are
PCL's organised clouds and Kinect frames in ../shared/realdata (skipped without them), with
the hand-drawn boxes of tests/data/realdata_boxes.json as truth.
"""

from pathlib import Path

import numpy as np
import pytest

from manipercept.core.camera import CameraIntrinsics
from manipercept.core.records import RGBDFrame
from manipercept.core.se3 import look_at
from manipercept.detect.geometric import GeometricConfig, GeometricDetector
from manipercept.errors import InputError
from manipercept.eval.matching import box_iou

INTRINSICS = CameraIntrinsics.from_fov(640, 480, np.radians(45.0))
EYE = (0.0, -0.7, 0.6)  # 0.92 m from the table's center, 40 degrees above it


def render(boxes=(), spheres=(), table_half=(0.4, 0.3), table_z=0.0, floor_z=None, noise_at_1m=0.0, seed=0):
    """(depth, instance) of a table top (instance 0) with boxes and spheres on it (1, 2, ...).

    Args:
        boxes: (x0, y0, x1, y1, height) axis-aligned boxes standing on the table, metres.
        spheres: (x, y, radius) spheres resting on the table.
        table_half: half extents of the table top; beyond it the floor (instance -1) when
            ``floor_z`` is given, else no reading.
        noise_at_1m: Gaussian depth noise (metres) at 1 m, growing with depth squared.
    """
    T_world_camera = look_at(EYE, (0.0, 0.0, table_z))
    v, u = np.mgrid[:INTRINSICS.height, :INTRINSICS.width]
    rays_camera = INTRINSICS.normalized_rays(np.column_stack([u.ravel(), v.ravel()]))
    rays = rays_camera @ T_world_camera[:3, :3].T  # world directions of depth 1
    eye = np.asarray(EYE)
    depth = np.full(len(rays), np.inf)
    instance = np.full(len(rays), -2)

    def hit(t, which):
        nearer = (t > 0) & (t < depth)
        depth[nearer] = t[nearer]
        instance[nearer] = which

    with np.errstate(divide="ignore", invalid="ignore"):
        for z, half, which in ((table_z, table_half, 0), (floor_z, (np.inf, np.inf), -1)):
            if z is None:
                continue
            t = (z - eye[2]) / rays[:, 2]
            x, y = eye[0] + t * rays[:, 0], eye[1] + t * rays[:, 1]
            hit(np.where((np.abs(x) <= half[0]) & (np.abs(y) <= half[1]), t, np.inf), which)
        for index, (x0, y0, x1, y1, height) in enumerate(boxes, start=1):
            lo, hi = np.array([x0, y0, table_z]), np.array([x1, y1, table_z + height])
            t0, t1 = (lo - eye) / rays, (hi - eye) / rays
            near, far = np.minimum(t0, t1).max(axis=1), np.maximum(t0, t1).min(axis=1)
            hit(np.where(near <= far, near, np.inf), index)
        for index, (x, y, radius) in enumerate(spheres, start=1 + len(boxes)):
            offset = eye - np.array([x, y, table_z + radius])
            b = rays @ offset
            a = np.einsum("ij,ij->i", rays, rays)
            disc = b * b - a * (offset @ offset - radius * radius)
            hit(np.where(disc >= 0, (-b - np.sqrt(disc)) / a, np.inf), index)
    # Depth along the optical axis: the rays have z = 1 in the camera frame.
    depth = np.where(np.isfinite(depth), depth, 0.0).reshape(INTRINSICS.height, INTRINSICS.width)
    if noise_at_1m:
        depth += np.random.default_rng(seed).normal(0.0, noise_at_1m, depth.shape) * depth ** 2 * (depth > 0)
    frame = RGBDFrame(np.zeros((*depth.shape, 3), np.uint8), depth.astype(np.float32), INTRINSICS, name="synthetic",
                      T_world_camera=T_world_camera)
    return frame, instance.reshape(depth.shape)


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.count_nonzero(a & b) / np.count_nonzero(a | b))


def assert_one_detection_per_object(detections, instance, objects, min_iou=0.85):
    """Each object has exactly one detection, whose mask covers its visible pixels."""
    assert len(detections) == len(objects), [d.box for d in detections]
    for body in objects:
        truth = instance == body
        best = max(mask_iou(d.mask, truth) for d in detections)
        assert best >= min_iou, (body, best)


TOUCHING = ((-0.15, -0.05, -0.05, 0.05, 0.12), (-0.05, -0.08, 0.05, 0.05, 0.06))  # tall and low, sides in contact


def test_touching_boxes_of_different_heights_split_and_a_sphere_is_one_object():
    frame, instance = render(boxes=(*TOUCHING, (0.12, 0.02, 0.2, 0.1, 0.05)), spheres=((0.1, -0.12, 0.04),))
    detections = GeometricDetector().detect(frame)
    assert_one_detection_per_object(detections, instance, (1, 2, 3, 4))
    assert all(d.label == "object" and d.score == 1.0 for d in detections)
    for d in detections:  # the box is the mask's tight box
        rows, cols = np.flatnonzero(d.mask.any(axis=1)), np.flatnonzero(d.mask.any(axis=0))
        np.testing.assert_array_equal(d.box, [cols[0], rows[0], cols[-1] + 1, rows[-1] + 1])


def test_touching_boxes_split_under_depth_noise():
    frame, instance = render(boxes=TOUCHING, noise_at_1m=0.002)
    assert_one_detection_per_object(GeometricDetector().detect(frame), instance, (1, 2), min_iou=0.8)


def test_the_table_is_the_support_when_the_floor_fills_more_of_the_view():
    """A table 0.4 m above the floor, a fifth of the view: the object on the table, not the table."""
    frame, instance = render(boxes=((-0.05, -0.05, 0.05, 0.05, 0.08),), table_half=(0.3, 0.22), floor_z=-0.4)
    assert np.count_nonzero(instance == -1) > 2 * np.count_nonzero(instance == 0)
    assert_one_detection_per_object(GeometricDetector().detect(frame), instance, (1,))


def test_a_box_standing_on_a_box_is_an_object_of_its_own():
    """The upper box does not reach down to the support and its image lies inside the lower box's
    box, yet it is 21 % of the lower box's size: no piece of it (pieces join up to 10 %)."""
    frame, instance = render(boxes=((-0.1, -0.1, 0.1, 0.1, 0.05), (-0.03, -0.03, 0.03, 0.03, 0.12)))
    assert_one_detection_per_object(GeometricDetector().detect(frame), instance, (1, 2), min_iou=0.9)


def test_a_bare_table_gives_nothing_and_flat_objects_below_min_height_neither():
    frame, _ = render(boxes=((-0.1, -0.1, 0.1, 0.1, 0.008),))
    assert GeometricDetector().detect(frame) == []


def test_the_same_frame_gives_the_same_detections():
    frame, _ = render(boxes=TOUCHING, spheres=((0.1, -0.12, 0.04),), noise_at_1m=0.002)
    first, again = GeometricDetector().detect(frame), GeometricDetector().detect(frame)
    assert len(first) == len(again) == 3
    for a, b in zip(first, again):
        np.testing.assert_array_equal(a.box, b.box)
        np.testing.assert_array_equal(a.mask, b.mask)


@pytest.mark.parametrize("fill", [0.0, np.nan], ids=["zeros", "nan"])
def test_a_frame_without_readings_gives_no_detections(fill):
    frame = RGBDFrame(np.zeros((480, 640, 3), np.uint8), np.full((480, 640), fill, np.float32), INTRINSICS)
    assert GeometricDetector().detect(frame) == []


def test_a_frame_without_depth_or_of_another_size_is_an_input_error():
    color = np.zeros((480, 640, 3), np.uint8)
    with pytest.raises(InputError) as error:
        GeometricDetector().detect(RGBDFrame(color, None, INTRINSICS, name="f0"))
    assert str(error.value) == "f0: the geometric detector needs a depth image"
    with pytest.raises(InputError) as error:
        GeometricDetector().detect(RGBDFrame(color, np.ones((0, 0), np.float32), INTRINSICS, name="f1"))
    assert str(error.value) == "f1: depth is 0x0, intrinsics 640x480"


def test_config_fields_change_the_result():
    """max_height_m is honoured: the 12 cm box goes when objects may rise 10 cm at most."""
    frame, instance = render(boxes=TOUCHING)
    detections = GeometricDetector(GeometricConfig(max_height_m=0.1)).detect(frame)
    assert_one_detection_per_object(detections, instance, (2,))


# --- real recordings ---------------------------------------------------------------------

REALDATA = Path(__file__).parents[1] / ".." / "shared" / "realdata"

OTHER_OBJECTS = {
    # Real objects standing on the support that the hand boxes leave out (seen in the colour
    # images; boxes [x0, y0, x1, y1] px). Any other detection is a false positive.
    "milk_cartoon_all_small_clorox": [[155, 20, 200, 61], [278, 20, 312, 60],  # office chair's casters
                                      [469, 18, 501, 35]],  # a cupboard's foot, top right
    "table_scene_mug_stereo_textured": [],
    "frame_20121214T142255.814212": [[229, 17, 378, 50],  # a chair's base, far back
                                     [435, 18, 609, 150],  # a cardboard box against the wall
                                     [573, 74, 608, 200],  # a blue panel at the right edge
                                     [585, 278, 604, 303]],  # a small metal part on the floor
}


@pytest.mark.skipif(not REALDATA.is_dir(), reason=f"real data not found at {REALDATA.resolve()}")
@pytest.mark.parametrize("name", list(OTHER_OBJECTS))
def test_real_scenes_every_hand_boxed_object_found_and_nothing_else(name, tmp_path):
    from test_realdata_boxes import BOXES, scene_frame

    scene = next(s for s in BOXES["scenes"] if s["name"] == name)
    detections = GeometricDetector().detect(scene_frame(scene, tmp_path))
    truth = [np.array(o["box"], float) for o in scene["objects"]] + [np.array(b, float) for b in OTHER_OBJECTS[name]]
    iou = np.array([[box_iou(d.box, t) for t in truth] for d in detections]).reshape(len(detections), len(truth))
    found = iou.max(axis=0, initial=0.0)
    assert np.all(found[:len(scene["objects"])] >= 0.5), dict(zip([o["label"] for o in scene["objects"]], found))
    assert np.all(iou.max(axis=1, initial=0.0) >= 0.5), [d.box for d, i in zip(detections, iou) if i.max() < 0.5]
    assert len(detections) == len(truth)


# --- the centroids command ------------------------------------------------------------------

EXAMPLE = Path(__file__).parent / "data" / "example_frames"


def test_centroids_without_detections_finds_the_block_with_the_geometric_detector(tmp_path, capsys):
    """The worked example's block (docs/inputs.md) without DETS.json: its top face, the camera sees no
    more, centred within 3 mm of the block's axis, at the top face's depth."""
    import json
    import runpy

    from manipercept.cli import main

    example = runpy.run_path(str(EXAMPLE.parent / "make_example_frames.py"))
    out = tmp_path / "OUT.json"
    assert main(["centroids", "--frames", str(EXAMPLE), "--labels", "block=object", "--out", str(out)]) == 0
    assert "2 frames, 2 objects, 0 skipped" in capsys.readouterr().out
    top_depth = example["TABLE_DEPTH"] - example["BLOCK_SIZE"][2]
    for frame, (x, y) in zip(json.loads(out.read_text())["frames"], example["BLOCK_CENTERS_XY"].values()):
        [block] = frame["objects"]
        assert block["label"] == "block"
        np.testing.assert_allclose(block["centroid"], [x, y, top_depth], atol=0.003)


def test_centroids_chooses_its_detector_by_name(tmp_path, capsys):
    from manipercept.cli import main

    out = tmp_path / "OUT.json"
    frames = "tests/data/example_frames"
    assert main(["centroids", "--frames", frames, "--detector", "banana", "--out", str(out)]) == 2
    assert capsys.readouterr().err.splitlines() == [
        "manipercept: error: --detector: unknown detector 'banana'; choose from geometric, learned, learned:PATH, "
        "onnx:PATH"]
    assert main(["centroids", "--frames", frames, "--detector", "geometric", "--detections",
                 f"{frames}/detections.json", "--out", str(out)]) == 2
    assert "give either --detections or a detector" in capsys.readouterr().err
    not_a_model = tmp_path / "model.onnx"
    not_a_model.write_bytes(b"not onnx")
    assert main(["centroids", "--frames", frames, "--detector", f"onnx:{not_a_model}", "--out", str(out)]) == 2
    assert capsys.readouterr().err.count("\n") == 1 and not out.exists()
    assert main(["centroids", "--frames", frames, "--detector", "geometric", "--out", str(out)]) == 0
    assert out.exists()
