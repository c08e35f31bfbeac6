"""``bench rail-block``: seed 000's segmentation + centroid stages against Open3D's chain.

Inputs: every 6th frame of one short rail-block episode (scene seed 3, default noise), with
oracle detections drawn from ``default_rng(0)``; rendered and detected once before timing,
one thread. Only the pipeline's segment and centroid stages count (its StageTimer).
"""

from __future__ import annotations

import time

import numpy as np

from manipercept.bench.timing import time_interleaved


def bench_rail_block(repeats: int) -> dict:
    """Segmentation + centroid of every detection in simulated rail-block frames (one thread).

    Ours: the default rail-block pipeline's segment and centroid stages (its StageTimer).
    Baseline: Open3D as a user would chain it per detection: the box's organized point
    cloud (``create_from_depth_image``), ``estimate_normals``, ``cluster_dbscan`` keeping the
    largest cluster, ``get_minimal_oriented_bounding_box``.
    """
    import cv2
    import open3d as o3d

    from manipercept.core.timing import StageTimer
    from manipercept.detect.oracle import OracleDetector, fixed_truth
    from manipercept.pipelines.rail_block import RailBlockPipeline
    from manipercept.sim.noise import DepthNoiseConfig, ImageNoiseConfig
    from manipercept.sim.scenarios.rail_block import RailBlockSceneConfig, simulate_rail_block

    cv2.setNumThreads(1)
    scene = RailBlockSceneConfig(dwell_s=0.8, move_s=1.0)
    rng = np.random.default_rng(0)
    # Every 6th frame of a short episode: all views and moves, and the Open3D chain (seconds
    # per frame: DBSCAN over a rod's whole box) still finishes in a minute.
    records = list(simulate_rail_block(scene, DepthNoiseConfig(), ImageNoiseConfig(), seed=3))[::6]
    frames = [(r.frame, OracleDetector(fixed_truth(r.part_mask, r.part_labels), rng).detect(r.frame)) for r in records]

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
                depth = np.ascontiguousarray(np.nan_to_num(frame.depth_image()[y0:y1, x0:x1]), dtype=np.float32)
                intrinsic = o3d.camera.PinholeCameraIntrinsic(x1 - x0, y1 - y0, K.fx, K.fy, K.cx - x0, K.cy - y0)
                cloud = o3d.geometry.PointCloud.create_from_depth_image(o3d.geometry.Image(depth),  # type: ignore[call-overload]  # stubs: any buffer
                                                                        intrinsic,
                                                                        depth_scale=1.0, depth_trunc=5.0)
                if len(cloud.points) < 10:
                    continue
                cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(20))
                labels = np.asarray(cloud.cluster_dbscan(eps=0.01, min_points=10))
                if labels.max() < 0:
                    continue
                largest = np.flatnonzero(labels == np.bincount(labels[labels >= 0]).argmax())
                part = cloud.select_by_index(largest)  # type: ignore[arg-type]  # stubs: int arrays are accepted
                if len(part.points) >= 4:
                    try:
                        part.get_minimal_oriented_bounding_box()
                    except RuntimeError:
                        pass
        return (time.perf_counter_ns() - start) / 1e6

    result = time_interleaved(ours, baseline, repeats, self_timed=True)
    result.update({"frames": len(frames), "detections": sum(len(d) for _, d in frames),
                   "per_frame_ms": {"ours": result["ours_ms"]["median"] / len(frames),
                                    "baseline": result["baseline_ms"]["median"] / len(frames)},
                   "what": f"segmentation + centroid of all detections in {len(frames)} rail-block frames"})
    return result
