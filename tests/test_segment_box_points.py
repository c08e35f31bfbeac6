"""Object points from a box alone: the object apart from its support, the wall behind it and a
neighbour in the box; estimates checked against their box (estimate/box_check.py)."""

import numpy as np

from manipercept.core.camera import CameraIntrinsics, depth_to_point_map
from manipercept.core.records import Detection, OrientedBox, RGBDFrame
from manipercept.estimate.box_check import box_allowance, check_against_box
from manipercept.estimate.centroid import part_estimator
from manipercept.pipelines.tabletop import TabletopPipeline
from manipercept.segment.box_points import box_object_points
from manipercept.segment.detection_points import SkipReason, object_points

K = CameraIntrinsics(np.array([[525.0, 0, 319.5], [0, 525.0, 239.5], [0, 0, 1]]), 640, 480)


def scene_depth(neighbour: bool = False) -> np.ndarray:
    """Depth (H, W) of a table seen from above with a wall at 2 m, a 0.1 m cube standing on the
    table at 1 m (pixels ~ 280-360), and optionally a second cube touching the box's right edge."""
    v, u = np.mgrid[:480, :640].astype(float)
    ray_y = (v - K.cy) / K.fy
    # The table y = 0.9 - 0.6 z (camera frame, y down): it rises away from the camera; along a
    # pixel's ray y = ray_y z, so z = 0.9 / (ray_y + 0.6).
    table = 0.9 / (ray_y + 0.6)
    depth = np.where((table > 0) & (table < 2.0), table, 2.0)  # the wall at 2 m past the table's end
    cube = (np.abs(u - 320) <= 26) & (v >= 190) & (v <= 300)
    depth = np.where(cube, np.minimum(depth, 1.0), depth)
    if neighbour:
        other = (u >= 355) & (u <= 420) & (v >= 200) & (v <= 290)
        depth = np.where(other, np.minimum(depth, 1.05), depth)
    return depth.astype(np.float32)


def test_box_points_keep_the_object_not_table_wall_or_neighbour():
    depth = scene_depth(neighbour=True)
    point_map = depth_to_point_map(depth, K)
    found = box_object_points(point_map, (285, 180, 360, 310))
    assert found.plane is not None
    z = found.points[:, 2]
    # Only the cube's front face at 1 m: no table (0.9-1.5 m), no wall (2 m), no neighbour (1.05 m).
    assert len(found.points) > 0.9 * (53 * 111) and np.all(np.abs(z - 1.0) < 1e-4)


def test_object_points_of_a_box_without_mask_use_box_points():
    point_map = depth_to_point_map(scene_depth(), K)
    points, reason = object_points(point_map, Detection(np.array([285.0, 180, 360, 310]), "cube"))
    assert reason is None and np.all(np.abs(points[:, 2] - 1.0) < 1e-4)


def test_estimate_off_its_box_is_skipped_with_its_reason():
    points = depth_to_point_map(scene_depth(), K)[190:301, 294:347].reshape(-1, 3)
    box = np.array([285.0, 180, 360, 310])
    allowance = box_allowance(box, points, K)
    good = OrientedBox(np.array([0.0, 0.0, 1.0]), np.array([0.1, 0.2, 0.02]), np.eye(3))
    assert check_against_box(good.center, good, allowance, K) is None
    far = np.array([0.0, 0.0, 1.6])
    assert check_against_box(far, None, allowance, K) == SkipReason.CENTROID_DEPTH_OUTSIDE_RANGE
    aside = np.array([0.3, 0.0, 1.0])
    assert check_against_box(aside, None, allowance, K) == SkipReason.CENTROID_OUTSIDE_BOX
    long_box = OrientedBox(good.center, np.array([0.1, 0.2, 1.3]), np.eye(3))  # background leaked in
    assert check_against_box(good.center, long_box, allowance, K) == SkipReason.BOX_TOO_LARGE


def test_cylinder_fit_above_the_allowed_radius_falls_back_to_the_box_estimator():
    rng = np.random.default_rng(0)
    # A flat patch: a cylinder fit to a plane diverges to a huge radius.
    points = np.column_stack([rng.uniform(-0.03, 0.03, 500), rng.uniform(-0.05, 0.05, 500), np.full(500, 1.0)])
    fitted = part_estimator("shape", "cylinder")("can", points, "camera")
    bounded = part_estimator("shape", "cylinder")("can", points, "camera", max_radius=0.04)
    assert "fallback" not in fitted.extras
    assert "fallback" in bounded.extras and bounded.obb is not None and np.all(bounded.obb.extent < 0.12)


def test_tabletop_pipeline_box_only_estimates_the_cube():
    depth = scene_depth(neighbour=True)
    frame = RGBDFrame(np.zeros((480, 640, 3), np.uint8), depth, K)
    result = TabletopPipeline().process(frame, [Detection(np.array([285.0, 180, 360, 310]), "cube")])
    assert result.skipped == []
    estimate = result.estimates[0]
    assert abs(estimate.centroid[2] - 1.0) < 0.01
    assert np.sort(estimate.obb.extent)[-1] < 0.25
