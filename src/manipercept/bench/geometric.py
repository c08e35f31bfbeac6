"""``bench geometric``: objects on a table without training, our detector against Open3D's chain.

Frames: every view of tabletop episodes 0 and 1 (``simulate_views`` seeds 0 and 1, the default
scene and noise: 8 frames of 640x480), rendered once before any timing.
"""

from __future__ import annotations

import numpy as np

from manipercept.bench.timing import time_interleaved

VOXEL_M = 0.005
"""The baseline's voxel grid: DBSCAN on a whole 640x480 cloud takes seconds."""


def bench_geometric(repeats: int) -> dict:
    """Two comparisons, each over all frames (``frames`` in the result; divide for per frame).

    ``detector``: ``GeometricDetector.detect`` (support plane, folds and steps on the organized
    point map, components) against the chain a user would write with Open3D: cloud from the
    depth image, 5 mm voxel grid, ``segment_plane`` (8 mm, 100 hypotheses), the plane's
    inliers removed, ``cluster_dbscan`` (eps 2 cm, 10 points).

    ``plane``: the support plane fit alone on the detector's own samples (1000 points with
    depth per frame): ``core.planes.fit_plane_ransac`` (numpy, seeded) against Open3D's
    ``segment_plane`` (threaded: its plane can differ from run to run), 100 hypotheses each.
    """
    import open3d as o3d

    from manipercept.core.camera import depth_to_point_map
    from manipercept.core.planes import fit_plane_ransac
    from manipercept.detect.geometric import PLANE_DRAWS, GeometricConfig, GeometricDetector
    from manipercept.sim.noise import DepthNoiseConfig, ImageNoiseConfig
    from manipercept.sim.scenarios.tabletop import TabletopSceneConfig, simulate_views

    scene, depth_noise, image_noise = TabletopSceneConfig(), DepthNoiseConfig(), ImageNoiseConfig()
    frames = [frame for seed in (0, 1) for _, _, frame, _, _ in simulate_views(scene, depth_noise, image_noise, seed)]
    detector = GeometricDetector()
    config = GeometricConfig()

    def ours():
        for frame in frames:
            detector.detect(frame)

    def baseline():
        for frame in frames:
            K = frame.intrinsics
            intrinsic = o3d.camera.PinholeCameraIntrinsic(K.width, K.height, K.fx, K.fy, K.cx, K.cy)
            cloud = o3d.geometry.PointCloud.create_from_depth_image(
                o3d.geometry.Image(np.nan_to_num(frame.depth_image())), intrinsic, depth_scale=1.0, depth_trunc=10.0)
            cloud = cloud.voxel_down_sample(VOXEL_M)
            _, inliers = cloud.segment_plane(config.plane_distance_m, 3, config.plane_iterations)
            cloud.select_by_index(inliers, invert=True).cluster_dbscan(eps=0.02, min_points=10)

    samples = []
    for index, frame in enumerate(frames):
        points = depth_to_point_map(frame.depth_image(), frame.intrinsics).reshape(-1, 3)
        draws = points[np.random.default_rng(index).integers(0, len(points), PLANE_DRAWS * config.plane_sample_points)]
        samples.append(draws[np.isfinite(draws[:, 2])][:config.plane_sample_points].astype(np.float64))
    clouds = [o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)) for points in samples]
    distances = [float(np.maximum(config.plane_distance_m * np.median(p[:, 2]) ** 2, 0.004)) for p in samples]

    def ours_plane():
        rng = np.random.default_rng(config.seed)
        for points in samples:
            fit_plane_ransac(points, config.plane_distance_m, config.plane_iterations, rng, 0.0)

    def open3d_plane():
        for cloud, distance in zip(clouds, distances):
            cloud.segment_plane(distance, 3, config.plane_iterations)

    detection = time_interleaved(ours, baseline, repeats)
    detection["what"] = f"objects on the table in {len(frames)} frames of 640x480 (vs voxel+plane+DBSCAN)"
    plane = time_interleaved(ours_plane, open3d_plane, repeats)
    plane["what"] = f"support plane on {config.plane_sample_points} points x {len(frames)} frames (numpy vs Open3D)"
    return {"frames": len(frames), "detector": detection, "plane": plane}
