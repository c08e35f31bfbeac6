"""Hand measurement of the visible extents in realdata_boxes.json (run by hand, not by the tests).

See the JSON's "about" for the method. Prints each object's extents (mm, largest first) and,
for comparison, the crop's minimal box. Run from the project root:
``PYTHONPATH=src python tests/data/measure_realdata_extents.py``.
"""

import json
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d

from manipercept.core import depth_to_point_map
from manipercept.estimate.obb import minimal_obb
from manipercept.io import open_frames, read_cloud, read_organized_pcd

REALDATA = Path(__file__).parents[2] / ".." / "shared" / "realdata"
SCENES = json.loads((Path(__file__).parent / "realdata_boxes.json").read_text())["scenes"]
# Pixels excluded by hand, (rows, columns) per object: what is not the object inside its box.
EXCLUDED = {
    "mug": (slice(243, 272), slice(315, 333)),  # stereo smear above the rim, outside the wall
    "cardboard_box": (slice(None), slice(None, 383)),  # the laptop's lid (its box ends at x = 382)
}
LID_PATCH = (slice(190, 280), slice(180, 330))  # the middle of the laptop's lid


def plane_of(points):
    center = points.mean(axis=0)
    normal = np.linalg.svd(points - center, full_matrices=False)[2][2]
    normal = -normal if normal @ center > 0 else normal
    return normal, -normal @ center


def point_map_of(scene):
    if scene["layout"] == "organised_pcd":
        return read_organized_pcd(REALDATA / scene["source"])[0]
    frame = next(f for f in open_frames(REALDATA / scene["source"]) if f.name == scene["name"])
    return depth_to_point_map(frame.depth, frame.intrinsics)


def valid(points):
    return points[np.isfinite(points[:, 2])]


for scene in SCENES:
    point_map = point_map_of(scene)
    x0, y0, x1, y1 = scene["support_patch"]
    floor = valid(point_map[y0:y1, x0:x1].reshape(-1, 3))
    normal, offset = plane_of(floor)
    for _ in range(3):
        floor = floor[np.abs(floor @ normal + offset) < 0.01]
        normal, offset = plane_of(floor)
    for item in scene["objects"]:
        label, (x0, y0, x1, y1) = item["label"], item["box"]
        cropped = point_map.copy()
        if label in EXCLUDED:
            cropped[EXCLUDED[label]] = np.nan
        points = valid(cropped[y0:y1, x0:x1].reshape(-1, 3))
        row, column = (y0 + y1) // 2, (x0 + x1) // 2
        z_center = np.nanmedian(point_map[row - 5:row + 5, column - 5:column + 5, 2])
        points = points[np.abs(points[:, 2] - z_center) < 0.15]
        points = points[points @ normal + offset > 0.01]
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
        points = points[np.asarray(cloud.remove_statistical_outlier(20, 2.0)[1])]
        if item["measured_as"] == "lid plane":
            lid = valid(point_map[LID_PATCH].reshape(-1, 3))
            center = lid.mean(axis=0)
            points = points[np.abs((points - center) @ np.linalg.svd(lid - center, full_matrices=False)[2][2]) < 0.02]
            center = points.mean(axis=0)
            axes = np.linalg.svd(points - center, full_matrices=False)[2]
            lo, hi = np.percentile((points - center) @ axes.T, [0.5, 99.5], axis=0)
            extents = hi - lo
        else:
            e1 = np.cross(normal, [1.0, 0, 0])
            e1 /= np.linalg.norm(e1)
            e2 = np.cross(normal, e1)
            footprint = np.column_stack([points @ e1, points @ e2]).astype(np.float32)
            angle = np.radians(cv2.minAreaRect(footprint)[2])
            u = np.cos(angle) * e1 + np.sin(angle) * e2
            lo, hi = np.percentile(np.column_stack([points @ u, points @ np.cross(normal, u)]), [0.5, 99.5], axis=0)
            extents = np.array([*(hi - lo), np.percentile(points @ normal + offset, 99.5)])
        print(f"{label:14s} extents_mm={np.sort(extents)[::-1].round(3) * 1000} "
              f"crop minimal box={np.sort(minimal_obb(points).extent)[::-1].round(3)}")
model = read_cloud(REALDATA / "pcl_real_scenes" / "milk.pcd")[0]
print("milk.pcd model minimal box", np.sort(minimal_obb(model).extent)[::-1].round(3))
