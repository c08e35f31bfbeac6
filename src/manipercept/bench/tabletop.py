"""``bench tabletop`` and ``bench obb``: centroids of primitives in simulated tabletop frames.

Seed 000's centroid from the minimal oriented box, ours against Open3D, on frames of
episodes 0 and 1 of the tabletop scene (``simulate_views`` seeds 0 and 1, default noise, the
oracle detector's default errors), rendered once before any timing.
"""

from __future__ import annotations

import numpy as np

from manipercept.bench.timing import time_interleaved
from manipercept.core.stats import summary
from manipercept.sim.scenarios.tabletop import TabletopSceneConfig


def bench_tabletop(repeats: int) -> dict:
    """Segmentation + centroid of every detection in simulated tabletop frames.

    Ours: organized point map + masked points + minimal OBB (TabletopPipeline). Baseline:
    Open3D as a user would chain it: per detection, mask the depth image,
    ``PointCloud.create_from_depth_image``, ``get_minimal_oriented_bounding_box``.
    """
    import open3d as o3d

    from manipercept.pipelines.tabletop import TabletopPipeline

    frames = _tabletop_frames(TabletopSceneConfig(views=4, num_objects_min=4, num_objects_max=6), episodes=2)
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

    result = time_interleaved(ours, baseline, repeats)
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
    from manipercept.segment.detection_points import object_points

    clouds = []
    for frame, detections in _tabletop_frames(TabletopSceneConfig(), episodes=2):
        point_map = depth_to_point_map(frame.depth, frame.intrinsics)
        for detection in detections:
            points, reason = object_points(point_map, detection)
            if reason is None:
                clouds.append(points.astype(np.float64))
    open3d_clouds = [o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)) for points in clouds]
    result = time_interleaved(lambda: [minimal_obb(points) for points in clouds],
                              lambda: [cloud.get_minimal_oriented_bounding_box() for cloud in open3d_clouds], repeats)
    ratios = [np.prod(minimal_obb(points).extent) / np.prod(cloud.get_minimal_oriented_bounding_box().extent)
              for points, cloud in zip(clouds, open3d_clouds)]
    result["clouds"] = len(clouds)
    result["volume_ratio_vs_open3d"] = summary(ratios)
    result["what"] = f"minimal OBB of {len(clouds)} object clouds"
    return result


def _tabletop_frames(scene: TabletopSceneConfig, episodes: int) -> list:
    """[(frame, detections)] of every view of episodes 0 .. ``episodes`` - 1, default noise and detector.

    The oracle is applied as the tabletop experiment applies it (the second child of
    ``SeedSequence(seed)``, one detector across the views), so the frames are the experiment's.
    """
    from manipercept.detect.oracle import OracleDetector, fixed_truth
    from manipercept.sim.noise import DepthNoiseConfig, ImageNoiseConfig
    from manipercept.sim.scenarios.tabletop import simulate_views

    frames = []
    for seed in range(episodes):
        detector_rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(2)[1])
        for _, _, frame, capture, labels in simulate_views(scene, DepthNoiseConfig(), ImageNoiseConfig(), seed):
            mask = capture.instance_mask
            assert mask is not None  # simulated views render segmentation
            frames.append((frame, OracleDetector(fixed_truth(mask, labels), detector_rng).detect(frame)))
    return frames
