"""``bench pellet-bin``: whole-scan segmentation + pose of a heap of pellets (seed 004), ours
against the Open3D chain a user would write.

Inputs: the synthetic 125-pellet heap of ``sim.pellet_heap`` with seed 0, scanned once before
timing. Ours: :class:`PelletBinPipeline` without the image (crop, voxel grid, outlier removal,
normals, region growing, Algorithm 1, dedup, approachability). Baseline: crop, Open3D's
``voxel_down_sample``, ``remove_statistical_outlier``, ``estimate_normals``,
``cluster_dbscan`` and a PCA per cluster (centroid and principal axes), the same parameters.
Each side's poses are scored against the heap's truth (:func:`score_poses`).
"""

from __future__ import annotations

import numpy as np

from manipercept.bench.timing import time_interleaved
from manipercept.eval.matching import match_poses
from manipercept.sim.pellet_heap import PelletHeap, pellet_heap


def score_poses(heap: PelletHeap, centers: np.ndarray, axes: np.ndarray, min_visible: float = 0.4,
                max_distance: float = 0.002, max_angle_deg: float = 5.0) -> dict:
    """Scores estimated poses against the heap as the pellet-bin experiment does
    (:func:`manipercept.eval.matching.match_poses`: one to one, 5 mm gate).

    Args:
        heap: the truth.
        centers: (K, 3) estimated pellet centers, world.
        axes: (K, 3) estimated axes (sign ignored).
        min_visible: pellets with a smaller visible fraction are not scored (the paper: 40 %).
        max_distance: metres, and max_angle_deg: degrees, of a pose that counts as found.

    Returns:
        {"visible": pellets scored, "found": share localized within both limits, "position_mm": (V,)
         and "axis_deg": (V,) errors of each scored pellet's estimate (inf and 90 where none matched)}.
    """
    visible = np.flatnonzero(heap.visible_fraction >= min_visible)
    match = match_poses(centers, axes, heap.centers, heap.axes)
    position_mm, axis_deg = np.full(len(heap.centers), np.inf), np.full(len(heap.centers), 90.0)
    matched = match.truth_of >= 0
    position_mm[match.truth_of[matched]] = match.position_mm[matched]
    axis_deg[match.truth_of[matched]] = match.axis_deg[matched]
    found = match.localized(max_distance * 1e3, max_angle_deg)[visible]
    return {"visible": len(visible), "found": float(found.mean()) if len(visible) else 0.0,
            "position_mm": position_mm[visible], "axis_deg": axis_deg[visible]}


def bench_pellet_bin(repeats: int) -> dict:
    """Segmentation + pose of all pellets of one 125-pellet scan, ours against Open3D's chain.

    See the module docstring. Both get the scan cropped the same way; the result holds each
    side's share of well-visible pellets found within 2 mm and 5 deg beside its time (the
    baseline's pose of a cluster: its centroid and principal axis).
    """
    import open3d as o3d

    from manipercept.core.records import RangeScan
    from manipercept.pipelines.pellet_bin import PelletBinPipeline, PelletBinPipelineConfig
    from manipercept.segment.cloud_conditioning import crop_to_bin

    heap = pellet_heap(125, seed=0)
    config = PelletBinPipelineConfig(bin_geometry=heap.bin_geometry)
    pipeline = PelletBinPipeline(config)

    def ours() -> tuple[np.ndarray, np.ndarray]:
        pellets = pipeline.process(RangeScan(heap.points_world, np.eye(4))).pellets
        return np.array([p.center for p in pellets]), np.array([p.axis for p in pellets])

    def baseline() -> tuple[np.ndarray, np.ndarray]:
        points = heap.points_world[crop_to_bin(heap.points_world, config.bin_geometry, config.wall_margin,
                                               config.floor_margin)]
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)).voxel_down_sample(config.voxel_size)
        cloud, _ = cloud.remove_statistical_outlier(config.outlier_neighbours, config.outlier_std_ratio)
        cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(config.growing.normal_neighbours))
        labels = np.asarray(cloud.cluster_dbscan(eps=1.5 * config.voxel_size, min_points=10))
        points = np.asarray(cloud.points)
        centers, axes = [], []
        for label in range(labels.max() + 1):
            cluster = points[labels == label]
            center = cluster.mean(axis=0)
            _, vectors = np.linalg.eigh(np.cov((cluster - center).T))
            centers.append(center)
            axes.append(vectors[:, 2])
        return np.array(centers), np.array(axes)

    result = time_interleaved(ours, baseline, repeats)
    result["accuracy"] = {}
    for name, run in (("ours", ours), ("baseline", baseline)):
        centers, axes = run()
        score = score_poses(heap, centers, axes)
        result["accuracy"][name] = {"found": score["found"], "estimates": len(centers),
                                    "median_position_mm": float(np.median(score["position_mm"])),
                                    "median_axis_deg": float(np.median(score["axis_deg"]))}
    result["visible_pellets"] = score["visible"]
    result["scan_points"] = len(heap.points_world)
    result["stages_ms"] = {stage: values["median"] for stage, values in pipeline.timer.stats().items()}
    result["what"] = "crop, condition, segment and pose all pellets of a 125-pellet scan (ours vs Open3D DBSCAN + PCA)"
    return result
