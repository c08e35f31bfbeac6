"""Real frames, hand-drawn boxes only (no masks): every object estimated, inside its box, at
its own depth, with the extents measured by hand from the cloud (tests/data/realdata_boxes.json).

The frames are real recordings in ../shared/realdata (skipped without them): PCL's organised
Kinect-class and textured-stereo clouds, turned into frame folders here with the pinhole
fitted to the organised grid, PCL's Kinect frames, and RealSense frames without ground truth.
"""

import json
from pathlib import Path

import numpy as np
import pytest

from manipercept.core import CameraIntrinsics, RGBDFrame
from manipercept.core.records import Detection
from manipercept.io import open_frames, read_organized_pcd
from manipercept.io.frames import write_frame_folder
from manipercept.pipelines.tabletop import TabletopPipeline

REALDATA = Path(__file__).parents[1] / ".." / "shared" / "realdata"
BOXES = json.loads((Path(__file__).parent / "data" / "realdata_boxes.json").read_text())
EXTENT_TOLERANCE_MM = 25.0

pytestmark = pytest.mark.skipif(not REALDATA.is_dir(), reason=f"real data not found at {REALDATA.resolve()}")


def pinhole_from_grid(point_map: np.ndarray) -> CameraIntrinsics:
    """Least-squares pinhole of an organised cloud: u = fx x / z + cx, v = fy y / z + cy."""
    height, width = point_map.shape[:2]
    v, u = np.mgrid[:height, :width]
    valid = np.isfinite(point_map[..., 2]) & (point_map[..., 2] > 0)
    x = point_map[..., 0][valid] / point_map[..., 2][valid]
    y = point_map[..., 1][valid] / point_map[..., 2][valid]
    (fx, cx), *_ = np.linalg.lstsq(np.column_stack([x, np.ones_like(x)]), u[valid].astype(float), rcond=None)
    (fy, cy), *_ = np.linalg.lstsq(np.column_stack([y, np.ones_like(y)]), v[valid].astype(float), rcond=None)
    return CameraIntrinsics(np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]]), width, height)


def scene_frame(scene: dict, tmp_path: Path) -> RGBDFrame:
    """The scene as a frame read back from a frame folder (an organised PCD is written as one)."""
    source = REALDATA / scene["source"]
    if scene["layout"] == "organised_pcd":
        point_map, colors = read_organized_pcd(source)
        assert colors is not None
        depth = np.nan_to_num(point_map[..., 2], nan=0.0).astype(np.float32)
        folder = tmp_path / scene["name"]
        write_frame_folder(folder, [RGBDFrame(colors, depth, pinhole_from_grid(point_map), name=scene["name"])],
                           depth_format="npy")
        source = folder
    return next(frame for frame in open_frames(source) if frame.name == scene["name"])


def detections(objects: list[dict]) -> list[Detection]:
    return [Detection(np.array(item["box"], dtype=float), item["label"]) for item in objects]


def assert_inside_box(frame: RGBDFrame, detection: Detection, centroid: np.ndarray) -> None:
    """The centroid reprojects inside the box."""
    u, v = frame.intrinsics.project(centroid[None, :])[0]
    x0, y0, x1, y1 = detection.box
    assert x0 <= u <= x1 and y0 <= v <= y1, (detection.label, u, v)


@pytest.mark.parametrize("scene", BOXES["scenes"], ids=[s["name"] for s in BOXES["scenes"]])
def test_every_object_estimated_inside_its_box_with_hand_measured_extents(scene, tmp_path):
    frame = scene_frame(scene, tmp_path)
    items = detections(scene["objects"])
    result = TabletopPipeline().process(frame, items)
    assert result.skipped == []
    for estimate, index in zip(result.estimates, result.estimate_detection):
        item = scene["objects"][index]
        assert_inside_box(frame, items[index], estimate.centroid)
        sides_mm = np.sort(estimate.obb.extent)[::-1] * 1000
        np.testing.assert_allclose(sides_mm, item["extents_mm"], atol=EXTENT_TOLERANCE_MM,
                                   err_msg=f"{item['label']}: sides {sides_mm.round()} mm")


def test_object_depth_range_holds_the_centroid(tmp_path):
    """Every estimate of the shared scenes lies within its own points' depth range (1st-99th
    percentile, the box check's), which the pipeline checks before it keeps an estimate."""
    from manipercept.core.camera import depth_to_point_map
    from manipercept.segment.detection_points import object_points

    for scene in BOXES["scenes"]:
        frame = scene_frame(scene, tmp_path)
        point_map = depth_to_point_map(frame.depth, frame.intrinsics)
        items = detections(scene["objects"])
        result = TabletopPipeline().process(frame, items)
        for estimate, index in zip(result.estimates, result.estimate_detection):
            points, _ = object_points(point_map, items[index])
            near, far = np.percentile(points[:, 2], [1, 99])
            assert near <= estimate.centroid[2] <= far, (items[index].label, near, estimate.centroid[2], far)


def test_realsense_tabletop_boxes_smoke():
    """uois_lab_tabletop (no ground truth): every hand-drawn box gives an estimate inside it at a
    table-top depth (the tables lie at 0.6-1.2 m), no side longer than the largest object (the
    drill, ~0.2 m) plus a touching neighbour's part: in image_0002 (soup can on a tin, drill
    against a mug, can in a bowl) touching neighbours merge, e.g. the drill's longest side is
    0.29 m and the teal bowl's 0.21 m."""
    smoke = BOXES["smoke"]
    frames = {frame.name: frame for frame in open_frames(REALDATA / smoke["source"])}
    pipeline = TabletopPipeline()
    for name, objects in smoke["frames"].items():
        items = detections(objects)
        result = pipeline.process(frames[name], items)
        assert result.skipped == [], name
        for estimate, index in zip(result.estimates, result.estimate_detection):
            assert_inside_box(frames[name], items[index], estimate.centroid)
            assert 0.5 <= estimate.centroid[2] <= 1.3, (name, items[index].label, estimate.centroid)
            assert np.all(estimate.obb.extent < 0.3), (name, items[index].label, estimate.obb.extent)
