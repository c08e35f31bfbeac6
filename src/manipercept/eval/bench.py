"""``manipercept bench``: our stages against the code a user would otherwise write, same run.

Each benchmark prepares its inputs first (untimed), then alternates the two implementations
over the same inputs ``repeats`` times and reports medians and the speed ratio
(baseline / ours, > 1 means ours is faster). Timing is wall-clock ``perf_counter_ns`` on one
thread; the machine is shared, so medians of interleaved runs are what we compare.
"""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from manipercept.core.files import atomic_write_json
from manipercept.errors import InputError
from manipercept.core.stats import summary


def _time_interleaved(ours: Callable[[], object], baseline: Callable[[], object], repeats: int) -> dict:
    ours_ms, baseline_ms = [], []
    ours(), baseline()  # warm caches and lazy initialisation
    for _ in range(repeats):
        for fn, samples in ((ours, ours_ms), (baseline, baseline_ms)):
            start = time.perf_counter_ns()
            fn()
            samples.append((time.perf_counter_ns() - start) / 1e6)
    ours_stats, baseline_stats = summary(ours_ms), summary(baseline_ms)
    return {"ours_ms": ours_stats, "baseline_ms": baseline_stats,
            "speedup": baseline_stats["median"] / ours_stats["median"]}


def bench_tabletop(repeats: int) -> dict:
    """Segmentation + centroid of every detection in simulated tabletop frames.

    Ours: organized point map + masked points + minimal OBB (TabletopPipeline). Baseline:
    Open3D as a user would chain it: per detection, mask the depth image,
    ``PointCloud.create_from_depth_image``, ``get_minimal_oriented_bounding_box``.
    """
    import dataclasses

    import open3d as o3d

    from manipercept.experiments.tabletop import TabletopConfig
    from manipercept.pipelines.tabletop import TabletopPipeline
    from manipercept.sim.scenarios.tabletop import TabletopSceneConfig

    frames = _tabletop_frames(TabletopConfig(scene=TabletopSceneConfig(views=4, num_objects_min=4,
                                                                       num_objects_max=6)), episodes=2)
    pipeline = TabletopPipeline()

    def ours():
        for frame, detections in frames:
            pipeline.process(frame, detections)

    def baseline():
        for frame, detections in frames:
            K = frame.intrinsics
            intrinsic = o3d.camera.PinholeCameraIntrinsic(K.width, K.height, K.fx, K.fy, K.cx, K.cy)
            for detection in detections:
                if detection.mask is None:
                    continue
                depth = np.where(detection.mask, np.nan_to_num(frame.depth), 0).astype(np.float32)
                cloud = o3d.geometry.PointCloud.create_from_depth_image(o3d.geometry.Image(depth), intrinsic,
                                                                        depth_scale=1.0, depth_trunc=10.0)
                if len(cloud.points) >= 4:
                    try:
                        cloud.get_minimal_oriented_bounding_box(robust=True)
                    except RuntimeError:
                        pass

    result = _time_interleaved(ours, baseline, repeats)
    result["frames"] = len(frames)
    result["detections"] = sum(len(d) for _, d in frames)
    result["what"] = "point map + object points + minimal OBB for all detections of all frames"
    return result


def bench_obb(repeats: int) -> dict:
    """Minimal oriented bounding box of each object's points from simulated tabletop frames.

    Ours: ``estimate.obb.minimal_obb`` (hull facets + rotating calipers, numba). Baseline:
    Open3D's ``get_minimal_oriented_bounding_box``.
    """
    import open3d as o3d

    from manipercept.core.camera import depth_to_point_map
    from manipercept.estimate.obb import minimal_obb
    from manipercept.experiments.tabletop import TabletopConfig
    from manipercept.segment.detection_points import object_points

    clouds = []
    for frame, detections in _tabletop_frames(TabletopConfig(), episodes=2):
        point_map = depth_to_point_map(frame.depth, frame.intrinsics)
        for detection in detections:
            points, reason = object_points(point_map, detection)
            if reason is None:
                clouds.append(points.astype(np.float64))
    open3d_clouds = [o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)) for points in clouds]
    result = _time_interleaved(lambda: [minimal_obb(points) for points in clouds],
                               lambda: [cloud.get_minimal_oriented_bounding_box() for cloud in open3d_clouds], repeats)
    ratios = [np.prod(minimal_obb(points).extent) / np.prod(cloud.get_minimal_oriented_bounding_box().extent)
              for points, cloud in zip(clouds, open3d_clouds)]
    result["clouds"] = len(clouds)
    result["volume_ratio_vs_open3d"] = summary(ratios)
    result["what"] = f"minimal OBB of {len(clouds)} object clouds"
    return result


def bench_rail_block(repeats: int) -> dict:
    """Segmentation + centroid of every detection in simulated rail-block frames (one thread).

    Ours: the default rail-block pipeline's segment and centroid stages (its StageTimer).
    Baseline: Open3D as a user would chain it per detection: the box's organized point
    cloud (``create_from_depth_image``), ``estimate_normals``, ``cluster_dbscan`` keeping the
    largest cluster, ``get_minimal_oriented_bounding_box``.
    """
    import cv2
    import open3d as o3d

    from manipercept.detect.oracle import OracleDetector
    from manipercept.core.timing import StageTimer
    from manipercept.pipelines.rail_block import RailBlockPipeline
    from manipercept.sim.noise import DepthNoiseConfig, ImageNoiseConfig
    from manipercept.sim.scenarios.rail_block import RailBlockSceneConfig, simulate_rail_block

    cv2.setNumThreads(1)
    scene = RailBlockSceneConfig(dwell_s=0.8, move_s=1.0)
    rng = np.random.default_rng(0)
    # Every 6th frame of a short episode: all views and moves, and the Open3D chain (seconds
    # per frame: DBSCAN over a rod's whole box) still finishes in a minute.
    records = list(simulate_rail_block(scene, DepthNoiseConfig(), ImageNoiseConfig(), seed=3))[::6]
    frames = [(r.frame, OracleDetector(lambda f, r=r: (r.part_mask, r.part_labels), rng).detect(r.frame))
              for r in records]

    def ours() -> float:
        timer = StageTimer()
        pipeline = RailBlockPipeline(timer=timer)
        for frame, detections in frames:
            pipeline.process(frame, detections)
        return sum(sum(timer.samples_ms[stage]) for stage in ("segment", "centroid"))

    def baseline() -> float:
        start = time.perf_counter_ns()
        for frame, detections in frames:
            K = frame.intrinsics
            for detection in detections:
                x0, y0 = (max(int(v), 0) for v in detection.box[:2])
                x1, y1 = min(int(np.ceil(detection.box[2])), K.width), min(int(np.ceil(detection.box[3])), K.height)
                if x1 - x0 < 2 or y1 - y0 < 2:
                    continue
                depth = np.ascontiguousarray(np.nan_to_num(frame.depth[y0:y1, x0:x1]), dtype=np.float32)
                intrinsic = o3d.camera.PinholeCameraIntrinsic(x1 - x0, y1 - y0, K.fx, K.fy, K.cx - x0, K.cy - y0)
                cloud = o3d.geometry.PointCloud.create_from_depth_image(o3d.geometry.Image(depth), intrinsic,
                                                                        depth_scale=1.0, depth_trunc=5.0)
                if len(cloud.points) < 10:
                    continue
                cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(20))
                labels = np.asarray(cloud.cluster_dbscan(eps=0.01, min_points=10))
                if labels.max() < 0:
                    continue
                largest = np.flatnonzero(labels == np.bincount(labels[labels >= 0]).argmax())
                part = cloud.select_by_index(largest)
                if len(part.points) >= 4:
                    try:
                        part.get_minimal_oriented_bounding_box()
                    except RuntimeError:
                        pass
        return (time.perf_counter_ns() - start) / 1e6

    ours(), baseline()  # warm up (numba caches, Open3D initialisation)
    ours_ms, baseline_ms = [], []
    for _ in range(repeats):
        ours_ms.append(ours())
        baseline_ms.append(baseline())
    ours_stats, baseline_stats = summary(ours_ms), summary(baseline_ms)
    return {"ours_ms": ours_stats, "baseline_ms": baseline_stats,
            "speedup": baseline_stats["median"] / ours_stats["median"], "frames": len(frames),
            "detections": sum(len(d) for _, d in frames),
            "per_frame_ms": {"ours": ours_stats["median"] / len(frames), "baseline": baseline_stats["median"] / len(frames)},
            "what": f"segmentation + centroid of all detections in {len(frames)} rail-block frames"}


def _tabletop_frames(config, episodes: int):
    """(frame, detections) of simulated tabletop views: rendered once, before any timing."""
    from manipercept.experiments.tabletop import simulate_views

    return [(frame, detections) for episode in range(episodes)
            for _, _, frame, _, _, detections in simulate_views(config, episode)]


def _bench_stereo(repeats: int) -> dict:
    from manipercept.eval.bench_stereo import bench_stereo  # it imports this module's timer

    return bench_stereo(repeats)


def _bench_pellet_bin(repeats: int) -> dict:
    from manipercept.eval.bench_pellets import bench_pellet_bin  # it imports this module's timer

    return bench_pellet_bin(repeats)


BENCHMARKS: dict[str, Callable[[int], dict]] = {"tabletop": bench_tabletop, "obb": bench_obb,
                                                "rail-block": bench_rail_block, "stereo": _bench_stereo,
                                                "pellet-bin": _bench_pellet_bin}


def run_benchmarks(names: list[str], out_dir: Path, repeats: int) -> dict:
    unknown = [name for name in names if name not in BENCHMARKS]
    if unknown:
        raise InputError("bench", f"unknown benchmark {unknown[0]!r}; choose from {', '.join(BENCHMARKS)}")
    import open3d as o3d

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)  # baselines warn on degenerate boxes
    results = {"machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "repeats": repeats}}
    for name in names or list(BENCHMARKS):
        result = BENCHMARKS[name](repeats)
        results[name] = result
        # A benchmark gives one comparison, or several by name (e.g. stereo: position, dense).
        parts = {name: result} if "ours_ms" in result else {f"{name}.{key}": value for key, value in result.items()
                                                            if isinstance(value, dict) and "ours_ms" in value}
        for label, part in parts.items():
            print(f"{label:16s} ours {part['ours_ms']['median']:9.2f} ms   baseline {part['baseline_ms']['median']:9.2f} ms"
                  f"   speedup x{part['speedup']:.2f}   ({part['what']})")
    atomic_write_json(out_dir / "bench.json", results)
    print(f"written: {out_dir / 'bench.json'}")
    return results
