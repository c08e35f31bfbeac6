"""Kitchen fronts (seed 002): planes, axes, hinge sides and handles against rendered cabinets."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from manipercept.bench.kitchen_fronts import render_front
from manipercept.core.camera import depth_to_point_map
from manipercept.core.records import Detection
from manipercept.core.se3 import angle_between, apply, invert, look_at
from manipercept.estimate.front_plane import FrontPlane, FrontRectangle, HandleEstimate
from manipercept.io.articulation_model import front_record
from manipercept.kinematics.articulation import (
    HingeConfig,
    hinge_scores,
    kind_from_cues,
    revolute_joint,
    surround_steps,
)
from manipercept.pipelines.kitchen_fronts import KitchenFrontsConfig, KitchenFrontsPipeline
from manipercept.segment.fronts import assign_handles


def _line_distance(point, direction, query) -> float:
    offset = np.asarray(query) - point
    return float(np.linalg.norm(offset - (offset @ direction) * direction))


def _camera_side(frame, truth) -> str:
    """Which side of the front the true hinge is on, as the camera sees it."""
    T_camera_world = invert(frame.T_world_camera)
    axis_u = frame.intrinsics.project(apply(T_camera_world, truth.axis_point)[None])[0, 0]
    handle_u = frame.intrinsics.project(apply(T_camera_world, truth.handle_position)[None])[0, 0]
    return "left" if axis_u < handle_u else "right"


@pytest.mark.parametrize(("kind", "hinge_side", "yaw_deg", "noise"), [
    ("prismatic", "left", 20.0, False), ("prismatic", "left", -30.0, True),
    ("revolute", "left", 20.0, False), ("revolute", "right", -25.0, False),
    ("revolute", "left", 0.0, True), ("revolute", "right", 35.0, True),
])
def test_front_axis_and_handle_match_the_rendered_cabinet(kind, hinge_side, yaw_deg, noise):
    frame, detections, truth = render_front(kind, hinge_side, standoff=1.0, view_yaw_deg=yaw_deg, noise=noise)
    model = KitchenFrontsPipeline().run(frame, detections)
    assert len(model.fronts) == 1 and model.frame_id == "world"
    front = model.fronts[0]
    assert front.skip_reason is None and front.kind == kind and front.handle_detection == 1
    assert np.degrees(angle_between(front.plane_normal, truth.plane_normal)) < 1.0
    assert abs((front.plane_point - truth.plane_point) @ truth.plane_normal) < 0.005
    # Signed: a drawer opens out of the front, a door's positive angle swings it out.
    assert np.degrees(angle_between(front.axis_direction, truth.axis_direction)) < 2.0
    if kind == "revolute":
        assert front.hinge_side == _camera_side(frame, truth)
        assert _line_distance(truth.axis_point, truth.axis_direction, front.axis_point) < 0.010
    assert np.linalg.norm(front.handle_position - truth.handle_position) < 0.010
    grasp = front.grasp_pose
    np.testing.assert_allclose(grasp[:3, 3], front.handle_position)
    np.testing.assert_allclose(grasp[:3, :3].T @ grasp[:3, :3], np.eye(3), atol=1e-9)
    assert grasp[:3, 2] @ truth.plane_normal < -0.99  # approach into the front
    assert front.timings_ms["total"] > 0


def test_scene_cloud_colours_fronts_by_class_and_handles():
    frame, detections, _ = render_front("prismatic")
    model = KitchenFrontsPipeline(KitchenFrontsConfig(cloud_stride_px=2)).run(frame, detections)
    colors = {tuple(c) for c in model.scene_colors[::7]}
    assert (40, 90, 230) in colors and (230, 40, 40) in colors
    assert len(model.scene_points) == len(model.scene_colors) > 10_000


def test_ajar_door_in_a_row_steps_most_at_its_free_edge():
    frame, detections, truth = render_front("revolute", "left", view_yaw_deg=15.0, opening=0.1, neighbours=True,
                                            noise=True)
    # The handle detection dropped and not looked for in the depth: only the gap tells the hinge.
    model = KitchenFrontsPipeline(KitchenFrontsConfig(handle_from_depth=False)).run(frame, detections[:1])
    front = model.fronts[0]
    assert front.skip_reason == "no handle" and front.grasp_pose is None
    assert front.hinge_side == "right" == _camera_side(frame, truth)
    assert _line_distance(truth.axis_point, truth.axis_direction, front.axis_point) < 0.010


def test_a_handle_the_detector_missed_is_found_standing_out_of_the_front():
    frame, detections, truth = render_front("revolute", "left", view_yaw_deg=15.0, noise=True)
    front = KitchenFrontsPipeline().run(frame, detections[:1]).fronts[0]
    assert front.skip_reason is None and front.grasp_pose is not None
    assert np.linalg.norm(front.handle_position - truth.handle_position) < 0.015
    assert front.hinge_side == _camera_side(frame, truth)


def test_closed_door_without_neighbours_gives_no_gap_cue():
    frame, detections, _ = render_front("revolute", "left", view_yaw_deg=15.0)
    point_map = depth_to_point_map(frame.depth, frame.intrinsics)
    model = KitchenFrontsPipeline().run(frame, detections)
    T_camera_world = invert(frame.T_world_camera)
    front = model.fronts[0]
    plane = FrontPlane(apply(T_camera_world, front.plane_point), T_camera_world[:3, :3] @ front.plane_normal, 1)
    up = T_camera_world[:3, :3] @ [0.0, 0.0, 1.0]
    right = np.cross(up, plane.normal)
    rectangle = FrontRectangle(plane.point, right, up, *front.size)
    steps = surround_steps(point_map, frame.intrinsics, plane, rectangle, 0.02)
    assert np.isnan(steps["left"]) and np.isnan(steps["right"])  # beyond the far plane: no depth


def _rectangle() -> FrontRectangle:
    # Facing the camera 1 m away: right = +x, up = -y (image up), normal -z.
    return FrontRectangle(np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]), np.array([0.0, -1.0, 0.0]),
                          0.4, 0.6)


def _handle(x: float, y_up: float, vertical: bool) -> HandleEstimate:
    direction = np.array([0.0, -1.0, 0.0]) if vertical else np.array([1.0, 0.0, 0.0])
    return HandleEstimate(np.array([x, -y_up, 0.97]), direction, 8.0, 0.03, 50)


@pytest.mark.parametrize(("handle", "steps", "expected"), [
    (_handle(0.15, 0.0, True), {}, "left"),  # vertical bar at the right edge
    (_handle(-0.15, 0.0, True), {}, "right"),
    (_handle(0.0, -0.25, False), {}, "top"),  # horizontal bar at the bottom: a lift-up flap
    (_handle(0.0, 0.25, False), {}, "bottom"),  # at the top: a drop-down flap
    (_handle(0.0, 0.0, True), {}, None),  # centered vertical bar: a door, side undecided
    # The paper's failure case: the bar nearer the hinge; the gap of the ajar door decides.
    (_handle(-0.05, 0.0, True), {"left": 0.015, "right": 0.07}, "left"),
])
def test_hinge_scores_read_distance_orientation_and_gap(handle, steps, expected):
    scores = hinge_scores(_rectangle(), handle, steps, HingeConfig())
    best = max(scores, key=scores.__getitem__)
    if expected is None:
        assert best in ("left", "right") and abs(scores["left"] - scores["right"]) < 1e-9
    else:
        assert best == expected
    assert set(scores) == {"left", "right", "bottom", "top"}


def test_without_flaps_only_side_hinges_compete():
    scores = hinge_scores(_rectangle(), _handle(0.05, -0.25, False), {}, HingeConfig(allow_flaps=False))
    assert set(scores) == {"left", "right"} and scores["left"] > scores["right"]


def test_handles_join_the_front_holding_their_box():
    mask = np.zeros((10, 10), bool)
    detections = [Detection([0, 0, 50, 80], "front_rotational"), Detection([50, 0, 100, 40], "front_translational"),
                  Detection([60, 10, 80, 20], "handle"), Detection([10, 30, 20, 60], "handle"),
                  Detection([200, 200, 210, 210], "handle"), Detection([48, 30, 56, 34], "handle", mask=mask)]
    assert assign_handles(detections) == {0: [3], 1: [2, 5]}


def test_skips_say_why():
    frame, detections, _ = render_front("prismatic")
    empty = dataclasses.replace(detections[0], mask=np.zeros_like(detections[0].mask))
    model = KitchenFrontsPipeline().run(frame, [empty, detections[1]])
    assert model.fronts[0].skip_reason == "too few points" and model.fronts[0].axis_point is None
    # A front whose points hold no plane (a random cloud) is skipped as such.
    rng = np.random.default_rng(0)
    noisy = frame.depth.copy()
    noisy[detections[0].mask] = rng.uniform(0.5, 3.0, int(detections[0].mask.sum()))
    model = KitchenFrontsPipeline().run(dataclasses.replace(frame, depth=noisy), detections)
    assert model.fronts[0].skip_reason == "no plane"


@pytest.mark.slow
def test_bench_scores_both_sides_on_the_same_fronts():
    from manipercept.bench.kitchen_fronts import VIEWS, bench_kitchen_fronts

    result = bench_kitchen_fronts(1)
    assert result["frames"] == len(VIEWS) == len(result["per_front"]["ours"]) == len(result["per_front"]["baseline"])
    ours, baseline = result["accuracy"]["ours"], result["accuracy"]["baseline"]
    assert ours["axis_deg"] < 2.0 and ours["axis_position_mm"] < 10.0 and ours["handle_mm"] < 10.0
    assert ours["axes_within_10deg_5cm"] == 1.0 >= baseline["axes_within_10deg_5cm"]
    assert result["estimation"]["ours_ms"]["median"] > 0 and result["estimation"]["speedup"] > 0


@pytest.mark.parametrize("grow_px", [-3, 5])
def test_a_ragged_front_mask_is_checked_against_the_plane(grow_px):
    import cv2

    frame, detections, truth = render_front("revolute", "right", view_yaw_deg=-20.0, noise=True)
    size = 2 * abs(grow_px) + 1
    change = cv2.dilate if grow_px > 0 else cv2.erode
    mask = change(detections[0].mask.view(np.uint8), np.ones((size, size), np.uint8)).astype(bool)
    rows, cols = np.nonzero(mask)
    ragged = Detection([cols.min(), rows.min(), cols.max() + 1, rows.max() + 1], detections[0].label, 1.0, mask)
    front = KitchenFrontsPipeline().run(frame, [ragged, detections[1]]).fronts[0]
    assert front.hinge_side == _camera_side(frame, truth)
    assert _line_distance(truth.axis_point, truth.axis_direction, front.axis_point) < 0.005


def test_box_only_detections_still_give_plane_axis_and_handle():
    frame, detections, truth = render_front("revolute", "left", view_yaw_deg=20.0, noise=True, neighbours=True)
    boxes = [dataclasses.replace(d, mask=None) for d in detections]
    front = KitchenFrontsPipeline().run(frame, boxes).fronts[0]
    assert front.hinge_side == _camera_side(frame, truth)
    assert _line_distance(truth.axis_point, truth.axis_direction, front.axis_point) < 0.010
    assert np.linalg.norm(front.handle_position - truth.handle_position) < 0.010


def test_a_flap_hinges_at_the_bottom_and_opens_toward_the_camera():
    rectangle = _rectangle()
    plane = FrontPlane(rectangle.center, np.array([0.0, 0.0, -1.0]), 100)
    joint = revolute_joint(plane, rectangle, _handle(0.0, 0.27, False), {}, HingeConfig())
    assert joint.hinge_side == "bottom" and joint.kind == "revolute"
    np.testing.assert_allclose(joint.axis_point, [0.0, 0.3, 1.0 + HingeConfig().panel_thickness_m])
    # A positive angle moves the free (top) edge toward the camera.
    assert np.cross(joint.axis_direction, rectangle.up) @ plane.normal > 0.99


def test_both_ransac_choices_give_the_same_front():
    from manipercept.estimate.front_plane import FrontPlaneConfig

    frame, detections, _ = render_front("revolute", "right", view_yaw_deg=10.0, noise=True)
    fronts = [KitchenFrontsPipeline(KitchenFrontsConfig(plane=FrontPlaneConfig(ransac=ransac))).run(
        frame, detections).fronts[0] for ransac in ("open3d", "numpy", "numpy")]
    np.testing.assert_array_equal(fronts[1].axis_point, fronts[2].axis_point)  # numpy: reproducible
    assert np.degrees(angle_between(fronts[0].plane_normal, fronts[1].plane_normal)) < 0.05
    assert np.linalg.norm(fronts[0].axis_point - fronts[1].axis_point) < 0.002


def test_recessed_and_flat_handles():
    from manipercept.bench.kitchen_fronts import INTRINSICS
    from manipercept.estimate.front_plane import HandleConfig, estimate_handle

    rectangle = _rectangle()
    plane = FrontPlane(rectangle.center, np.array([0.0, 0.0, -1.0]), 100)
    rng = np.random.default_rng(0)
    # A recessed grip: a 10 x 2 cm pocket 15 mm behind the face, right of the center.
    grip = np.column_stack([rng.uniform(0.05, 0.15, 200), rng.uniform(-0.01, 0.01, 200), np.full(200, 1.015)])
    handle = estimate_handle(grip, np.zeros(4), plane, rectangle, INTRINSICS, HandleConfig())
    np.testing.assert_allclose(handle.position, [0.10, 0.0, 1.015], atol=0.003)
    assert handle.protrusion < -0.01 and handle.elongation > 3 and abs(handle.direction[0]) > 0.99
    # No points off the face: the box center on the plane.
    box = INTRINSICS.project(np.array([[0.09, -0.01, 1.0], [0.11, 0.01, 1.0]])).ravel() + 0.5
    flat = estimate_handle(np.empty((0, 3)), box, plane, rectangle, INTRINSICS, HandleConfig())
    np.testing.assert_allclose(flat.position, [0.10, 0.0, 1.0], atol=0.002)
    assert flat.num_points == 0


def test_a_hinge_edge_on_the_image_border_is_reported():
    from manipercept.bench.kitchen_fronts import INTRINSICS
    from manipercept.kinematics.articulation import edge_at_border

    # As seen of a 0.4 m wide, tall front at 0.6 m: cut at the image's top and bottom (0.50 m there).
    rectangle = dataclasses.replace(_rectangle(), center=np.array([0.0, 0.0, 0.6]), height=0.4971)
    assert edge_at_border(rectangle, "top", INTRINSICS) and edge_at_border(rectangle, "bottom", INTRINSICS)
    assert not edge_at_border(rectangle, "left", INTRINSICS) and not edge_at_border(rectangle, "right", INTRINSICS)
    # A 0.7 m wide door from 0.6 m: wider than the view, both side edges are the image's.
    frame, detections, _ = render_front("revolute", "left", standoff=0.6, size=(0.4, 0.7, 0.5))
    front = KitchenFrontsPipeline().run(frame, detections).fronts[0]
    assert front.skip_reason == "hinge edge at the image border" and front.axis_point is not None
    assert front.hinge_visible is False and front_record(front)["hinge_visible"] is False


def test_a_row_of_a_drawer_and_two_doors_each_with_its_handle():
    from manipercept.bench.kitchen_fronts import Unit, render_units, score_front

    units = [Unit("prismatic", y=-0.46), Unit("revolute", "right"), Unit("revolute", "left", opening=0.12, y=0.46)]
    frame, detections, truths = render_units(units, look_at([-0.3, 0.1, 1.0], [0.78, 0.0, 0.3]), noise=True,
                                             seed=1, neighbours=True)
    # Handles listed before their fronts, as a detector may order them.
    order = [1, 0, 3, 2, 5, 4]
    model = KitchenFrontsPipeline().run(frame, [detections[i] for i in order])
    assert [front.detection for front in model.fronts] == [1, 3, 5]
    assert [front.handle_detection for front in model.fronts] == [0, 2, 4]
    assert [front.kind for front in model.fronts] == ["prismatic", "revolute", "revolute"]
    for front, truth in zip(model.fronts, truths):
        errors = score_front(truth, front.axis_point, front.axis_direction, front.plane_normal, front.handle_position)
        assert front.skip_reason is None and errors["axis_deg"] < 2.0 and errors["handle_mm"] < 10.0
        assert not errors["axis_position_mm"] >= 10.0  # NaN for the drawer


def _row():
    from manipercept.bench.kitchen_fronts import Unit, render_units

    units = [Unit("prismatic", y=-0.46), Unit("revolute", "right"), Unit("revolute", "left", y=0.46)]
    return render_units(units, look_at([-0.3, 0.1, 1.0], [0.78, 0.0, 0.3]), noise=True, seed=1, neighbours=True)


@pytest.mark.parametrize("missed", [0, 2])  # the drawer's front detection, the middle door's
def test_a_front_the_detector_missed_is_recovered_around_its_handle(missed):
    from manipercept.bench.kitchen_fronts import score_front

    frame, detections, truths = _row()
    kept = [d for i, d in enumerate(detections) if i != missed]
    model = KitchenFrontsPipeline().run(frame, kept)
    recovered = [front for front in model.fronts if front.source == "recovered"]
    assert len(model.fronts) == 3 and len(recovered) == 1
    front, truth = recovered[0], truths[missed // 2]
    assert kept[front.detection].label == "handle" and front.handle_detection == front.detection
    assert front.kind == ("prismatic" if missed == 0 else "revolute") and front.skip_reason is None
    errors = score_front(truth, front.axis_point, front.axis_direction, front.plane_normal, front.handle_position)
    assert errors["axis_deg"] < 2.0 and errors["handle_mm"] < 10.0
    assert not errors["axis_position_mm"] >= 20.0  # NaN for the drawer
    off = KitchenFrontsPipeline(KitchenFrontsConfig(recover_fronts=False)).run(frame, kept)
    assert len(off.fronts) == 2


def test_a_front_class_contradicting_its_bar_is_overridden_and_said():
    frame, detections, truths = _row()
    wrong = [dataclasses.replace(d, label="front_translational") if i == 2 else d for i, d in enumerate(detections)]
    fronts = KitchenFrontsPipeline().run(frame, wrong).fronts
    assert fronts[1].kind == "revolute" and fronts[1].label_conflict  # a vertical bar: a door
    assert fronts[1].label == "front_translational"  # the detector's class stays on record
    assert not fronts[0].label_conflict and not fronts[2].label_conflict
    kept = KitchenFrontsPipeline(KitchenFrontsConfig(relabel_by_cues=False)).run(frame, wrong).fronts
    assert kept[1].kind == "prismatic" and not kept[1].label_conflict


def test_each_front_carries_its_next_joint_hypotheses():
    frame, detections, _ = _row()
    drawer, door, _ = KitchenFrontsPipeline().run(frame, detections).fronts
    assert [a.kind for a in door.alternatives] == ["revolute", "prismatic"]
    assert door.alternatives[0].hinge_side == {"left": "right", "right": "left"}[door.hinge_side]
    assert np.linalg.norm(door.alternatives[0].axis_point - door.axis_point) > 0.3  # the other edge
    assert [a.kind for a in drawer.alternatives] == ["revolute"]


@pytest.mark.parametrize(("handle", "size", "expected"), [
    (_handle(0.15, 0.0, True), (0.4, 0.6), ("revolute", True)),  # a vertical bar: a door's
    (_handle(0.0, 0.0, True), (0.6, 0.2), ("revolute", True)),
    (_handle(0.0, 0.05, False), (0.6, 0.2), ("prismatic", True)),  # horizontal, centred, low and wide
    (_handle(0.0, 0.25, False), (0.6, 0.6), ("prismatic", False)),  # too tall for a drawer: a flap's?
    (dataclasses.replace(_handle(0.0, 0.0, False), elongation=1.0), (0.6, 0.2), ("prismatic", False)),  # knob
    (dataclasses.replace(_handle(0.15, 0.0, False), elongation=1.0), (0.4, 0.6), ("revolute", False)),
    (None, (0.6, 0.2), ("prismatic", False)),
])
def test_kind_from_cues_reads_the_bar_and_its_place(handle, size, expected):
    rectangle = dataclasses.replace(_rectangle(), width=size[0], height=size[1])
    assert kind_from_cues(rectangle, handle, HingeConfig()) == expected


def test_a_front_missed_with_its_handle_is_recovered_from_the_handle_in_depth():
    from manipercept.bench.kitchen_fronts import score_front

    frame, detections, truths = _row()
    kept = [d for i, d in enumerate(detections) if i not in (2, 3)]  # the middle door and its handle
    fronts = KitchenFrontsPipeline().run(frame, kept).fronts
    recovered = [front for front in fronts if front.source == "recovered"]
    assert len(fronts) == 3 and len(recovered) == 1
    front = recovered[0]
    assert front.detection == -1 and front.handle_detection is None and front.kind == "revolute"
    errors = score_front(truths[1], front.axis_point, front.axis_direction, front.plane_normal,
                         front.handle_position)
    assert errors["axis_deg"] < 2.0 and errors["axis_position_mm"] < 20.0 and errors["handle_mm"] < 15.0
    off = KitchenFrontsPipeline(KitchenFrontsConfig(recover_from_depth_handles=False)).run(frame, kept)
    assert len(off.fronts) == 2
    # Every front and handle detected: nothing stands out beside them, nothing is recovered.
    assert all(front.source == "detected" for front in KitchenFrontsPipeline().run(frame, detections).fronts)


def test_proud_blobs_are_handles_on_a_flush_face():
    from manipercept.segment.fronts import proud_blobs

    fx = 525.0
    depth = np.full((480, 640), 1.0, np.float32)  # a face 1 m away, facing the camera
    depth[200:210, 300:360] = 0.97  # a bar 3 cm proud, 11 cm long at 1 m
    depth[400:480, 0:640] = 0.95  # a band across the bottom 5 cm proud, no face around: not a handle
    u, v = np.meshgrid(np.arange(640) - 319.5, np.arange(480) - 239.5)
    point_map = np.dstack([u / fx * depth, v / fx * depth, depth]).astype(np.float32)
    taken = np.zeros((480, 640), bool)
    boxes = proud_blobs(point_map, np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -1.0]), (0.012, 0.08), taken,
                        fx, 8)
    assert len(boxes) == 1
    np.testing.assert_allclose(boxes[0], [300, 200, 360, 210])
    taken[195:215, 290:370] = True  # a detected front's pixels are left out
    assert proud_blobs(point_map, np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -1.0]), (0.012, 0.08), taken,
                       fx, 8) == []


def test_a_front_labelled_handle_is_taken_as_a_front_by_its_size():
    frame, detections, _ = _row()
    wrong = [dataclasses.replace(d, label="handle") if i == 2 else d for i, d in enumerate(detections)]
    fronts = KitchenFrontsPipeline().run(frame, wrong).fronts
    assert [front.detection for front in fronts] == [0, 2, 4]
    middle = fronts[1]
    assert middle.label_conflict and middle.source == "detected" and middle.kind == "revolute"
    assert middle.label == "front_rotational" and middle.handle_detection == 3
    # Without: the front is an orphan handle's, recovered around its real handle instead.
    kept = KitchenFrontsPipeline(KitchenFrontsConfig(relabel_by_cues=False)).run(frame, wrong).fronts
    assert not any(front.label_conflict for front in kept)
    assert any(front.detection == 3 and front.source == "recovered" for front in kept)


def _grip_front(groove_m: float, dark: bool, seed: int = 0):
    """A synthetic frame: a 0.4 x 0.6 m door facing the camera 1.2 m away, before a wall 0.3 m
    behind it, with depth noise (2 mm) and a textured face; its grip, 12 x 2.4 cm vertical, 4 cm
    from the right edge, ``groove_m`` deep into the face and near black when ``dark``. One
    front detection (its mask), no handle detection."""
    from manipercept.bench.kitchen_fronts import INTRINSICS
    from manipercept.core.records import RGBDFrame

    rng = np.random.default_rng(seed)
    K = INTRINSICS
    v, u = np.mgrid[0:K.height, 0:K.width].astype(np.float64)
    x, y = (u - K.cx) / K.fx, (v - K.cy) / K.fy  # ray directions at z = 1
    face_z, wall_z = 1.2, 1.5
    on_front = (np.abs(x * face_z) <= 0.2) & (np.abs(y * face_z) <= 0.3)
    grip = (np.abs(x * face_z - 0.14) <= 0.012) & (np.abs(y * face_z) <= 0.06)
    depth = np.where(on_front, face_z, wall_z) + np.where(grip, groove_m, 0.0) + rng.normal(0.0, 0.002, x.shape)
    texture = rng.uniform(0.85, 1.15, x.shape)[..., None]
    color = np.where(on_front[..., None], [200, 190, 170], [120, 120, 120]) * texture
    if dark:
        color[grip] = 12
    frame = RGBDFrame(np.clip(color, 0, 255).astype(np.uint8), depth.astype(np.float32), K, name="grip")
    mask = on_front & ~grip
    rows, cols = np.nonzero(on_front)
    box = np.array([cols.min(), rows.min(), cols.max() + 1, rows.max() + 1], float)
    return frame, [Detection(box, "front_rotational", 0.9, mask)], np.array([0.14, 0.0, face_z])


@pytest.mark.parametrize(("groove_m", "dark"), [(0.015, False), (0.0, True)])
def test_a_recessed_grip_is_found_by_its_step_or_its_dark_groove(groove_m, dark):
    frame, detections, grip = _grip_front(groove_m, dark)
    front = KitchenFrontsPipeline().run(frame, detections).fronts[0]
    assert front.handle_cue == "grip" and front.skip_reason is None and front.grasp_pose is not None
    assert np.linalg.norm(front.handle_position - grip) < 0.01
    assert abs(front.handle_direction[1]) > 0.95  # vertical, as the groove
    assert front.hinge_side == "left"  # the far edge from the grip
    # Without the grip cue there is nothing to hold.
    plain = KitchenFrontsPipeline(KitchenFrontsConfig(handle_from_grip=False)).run(frame, detections).fronts[0]
    assert plain.skip_reason == "no handle" and plain.handle_cue is None


def test_a_plain_textured_front_has_no_grip():
    frame, detections, _ = _grip_front(0.0, dark=False)
    front = KitchenFrontsPipeline().run(frame, detections).fronts[0]
    assert front.skip_reason == "no handle" and front.handle_position is None


def test_handle_blob_merges_a_bars_fragments_and_drops_noise():
    from manipercept.segment.fronts import handle_blob

    rng = np.random.default_rng(1)
    candidates = rng.random((120, 160)) < 0.01  # scattered noise pixels
    candidates[60:64, 30:130] = True
    candidates[60:64, 70:72] = False  # a dropout across the bar, 2 px
    blob = handle_blob(candidates, 0.002, 8)  # 2 mm per pixel: the bar 20 cm x 8 mm
    assert blob is not None and blob[61, 31] and blob[61, 128] and np.count_nonzero(blob) < 600
    assert handle_blob(rng.random((120, 160)) < 0.01, 0.002, 8) is None


def test_a_handle_outside_its_fronts_box_but_on_its_mask_joins_it():
    mask = np.zeros((100, 100), bool)
    mask[10:90, 10:60] = True
    front = Detection(np.array([20.0, 10.0, 60.0, 90.0]), "front_rotational", 0.9, mask)  # box cut short
    handle = Detection(np.array([12.0, 30.0, 19.0, 60.0]), "handle", 0.9)
    assert assign_handles([front, handle]) == {0: [1]}
    assert assign_handles([dataclasses.replace(front, mask=None), handle]) == {0: []}


def test_dark_blobs_are_grips_on_the_plane():
    from manipercept.bench.kitchen_fronts import INTRINSICS
    from manipercept.segment.fronts import dark_blobs

    frame, detections, grip = _grip_front(0.0, dark=True)
    point_map = depth_to_point_map(frame.depth, frame.intrinsics)
    plane_point, normal = np.array([0.0, 0.0, 1.2]), np.array([0.0, 0.0, -1.0])
    none = np.zeros(frame.depth.shape, bool)
    boxes = dark_blobs(frame.color, point_map, plane_point, normal, none, INTRINSICS, 0.5, 8)
    assert len(boxes) == 1
    center = INTRINSICS.project(grip[None])[0]
    assert boxes[0][0] <= center[0] <= boxes[0][2] and boxes[0][1] <= center[1] <= boxes[0][3]
    # Taken by a detected front, or on another plane: no seed.
    assert not dark_blobs(frame.color, point_map, plane_point, normal, detections[0].mask | (frame.color[..., 0] < 50),
                          INTRINSICS, 0.5, 8)
    assert not dark_blobs(frame.color, point_map, plane_point + [0, 0, 0.1], normal, none, INTRINSICS, 0.5, 8)


def test_a_front_missed_with_its_grip_is_recovered_around_the_dark_slot():
    # Two flush doors: the left one detected with its bar's handle detection, the right one
    # (a dark grip, no handle detection) missed by the detector.
    frame, detections, grip = _grip_front(0.0, dark=True)
    K = frame.intrinsics
    v, u = np.mgrid[0:K.height, 0:K.width].astype(np.float64)
    x, y = (u - K.cx) / K.fx * 1.2, (v - K.cy) / K.fy * 1.2
    left = (x >= -0.602) & (x <= -0.202) & (np.abs(y) <= 0.3)  # 4 mm gap to the right door
    bar = (np.abs(x + 0.26) <= 0.01) & (np.abs(y) <= 0.1)
    depth = np.where(left, 1.2 + np.random.default_rng(2).normal(0.0, 0.002, x.shape), frame.depth)
    depth = np.where(bar, 1.165, depth).astype(np.float32)
    color = frame.color.copy()
    color[left] = (200, 190, 170)
    color[bar] = (150, 150, 150)
    frame = dataclasses.replace(frame, color=color, depth=depth)

    def box(mask):
        rows, cols = np.nonzero(mask)
        return np.array([cols.min(), rows.min(), cols.max() + 1, rows.max() + 1], float)

    seen = [Detection(box(left), "front_rotational", 0.9, left & ~bar), Detection(box(bar), "handle", 0.9, bar)]
    fronts = KitchenFrontsPipeline().run(frame, seen).fronts
    recovered = [front for front in fronts if front.source == "recovered"]
    assert len(fronts) == 2 and len(recovered) == 1
    front = recovered[0]
    assert front.detection == -1 and front.handle_cue == "grip" and front.kind == "revolute"
    assert np.linalg.norm(front.handle_position - grip) < 0.015 and front.hinge_side == "left"
    off = KitchenFrontsPipeline(KitchenFrontsConfig(handle_from_grip=False)).run(frame, seen).fronts
    assert len(off) == 1


def test_a_surround_of_two_depths_gives_no_gap_cue():
    from manipercept.bench.kitchen_fronts import INTRINSICS

    # A door 1 m away with a flush neighbour on its right; past its left edge (a row's end) the
    # carcass's side 6 cm behind, then the room 11 cm behind: no one surface, no ajar gap.
    K = INTRINSICS
    v, u = np.mgrid[0:K.height, 0:K.width].astype(np.float64)
    x = (u - K.cx) / K.fx
    z = np.where(x < -0.23, 1.11, np.where(x < -0.2, 1.06, 1.0))
    point_map = np.stack([x * z, (v - K.cy) / K.fy * z, z], axis=-1)
    rectangle = _rectangle()
    plane = FrontPlane(rectangle.center, np.array([0.0, 0.0, -1.0]), 100)
    steps = surround_steps(point_map, K, plane, rectangle, 0.02, agree_m=0.015)
    assert np.isnan(steps["left"]) and abs(steps["right"]) < 0.001
    assert surround_steps(point_map, K, plane, rectangle, 0.02)["left"] > 0.05  # without the check: a "gap"
