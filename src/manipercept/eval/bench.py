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
from manipercept.eval.metrics import summary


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


def _tabletop_frames(config, episodes: int):
    """(frame, detections) of simulated tabletop views: rendered once, before any timing."""
    from manipercept.experiments.tabletop import simulate_views

    return [(frame, detections) for episode in range(episodes)
            for _, _, frame, _, _, detections in simulate_views(config, episode)]


BENCHMARKS: dict[str, Callable[[int], dict]] = {"tabletop": bench_tabletop, "obb": bench_obb}


def run_benchmarks(names: list[str], out_dir: Path, repeats: int) -> dict:
    unknown = [name for name in names if name not in BENCHMARKS]
    if unknown:
        raise InputError("bench", f"unknown benchmark {unknown[0]!r}; choose from {', '.join(BENCHMARKS)}")
    results = {"machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "repeats": repeats}}
    for name in names or list(BENCHMARKS):
        result = BENCHMARKS[name](repeats)
        results[name] = result
        print(f"{name:12s} ours {result['ours_ms']['median']:9.2f} ms   baseline {result['baseline_ms']['median']:9.2f} ms"
              f"   speedup x{result['speedup']:.2f}   ({result['what']})")
    atomic_write_json(out_dir / "bench.json", results)
    print(f"written: {out_dir / 'bench.json'}")
    return results
