"""Point-cloud registration baselines of seed 001's Table 2, on the same clouds.

Each registers a sequence of one body's clouds (camera frame; segmented, or not for the
"ICP on unsegmented clouds" baseline) into per-frame poses and fuses them with the same
``fuse_model`` as the factor graph, so the same registration RMSE applies to all:

- "open_loop": incremental open-loop registration, each frame registered to the previous
  one (point-to-plane ICP, Open3D) and the motions chained;
- "icp": each frame registered to the model fused so far (point-to-plane ICP, Open3D);
- "gicp": each frame registered to the model fused so far (GICP, small_gicp).

Every registration starts from the previous motion repeated (constant velocity); one that
matches too few of the frame's points (degenerate, diverging) is replaced by that guess.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Annotated, Literal

import numpy as np
import open3d as o3d
import small_gicp
from scipy.spatial.transform import Rotation

from manipercept.core.config import Range
from manipercept.core.se3 import apply, invert
from manipercept.errors import InputError
from manipercept.reconstruct.model import ModelConfig, fuse_model

RegistrationMethod = Literal["open_loop", "icp", "gicp"]


@dataclass(frozen=True)
class RegistrationConfig:
    """Baseline registration settings.

    Attributes:
        method: "open_loop", "icp" or "gicp" (see the module docstring).
        voxel_size: metres, the clouds are down-sampled to this before registration.
        max_distance: metres, correspondence distance.
        iterations: registration iterations per frame, at most.
        normal_neighbors: neighbours of the normal (and GICP covariance) estimate.
        min_fitness: fraction of the frame's points that must find a correspondence for a
            registration to be accepted.
    """

    method: RegistrationMethod = "icp"
    voxel_size: Annotated[float, Range(1e-5, 0.1)] = 0.001
    max_distance: Annotated[float, Range(1e-5, 1.0)] = 0.004
    iterations: Annotated[int, Range(1, 1000)] = 50
    normal_neighbors: Annotated[int, Range(3, 100)] = 20
    min_fitness: Annotated[float, Range(0.0, 1.0)] = 0.3


@dataclass(frozen=True)
class SequenceRegistration:
    """A baseline's result.

    Attributes:
        T_camera_object: (F, 4, 4) per-frame pose of the body in the camera.
        model_points: (M, 3) the fused model in the body frame.
    """

    T_camera_object: np.ndarray
    model_points: np.ndarray


def register_sequence(
    clouds_camera: Sequence[np.ndarray],
    config: RegistrationConfig | None = None,
    model: ModelConfig | None = None,
    T_camera_object_first: np.ndarray | None = None,
) -> SequenceRegistration:
    """Registers a body's clouds frame by frame and fuses them.

    Args:
        clouds_camera: per frame, (N_k, 3) points in the camera frame.
        config: method and its settings.
        model: fusion of the registered clouds.
        T_camera_object_first: the body frame, as its pose in the first frame (identity:
            the first camera frame), so that the result compares with another method's.

    Returns:
        Per-frame poses and the fused model.
    """
    config = config or RegistrationConfig()
    if len(clouds_camera) == 0:
        raise InputError("registration", "no clouds")
    clouds = [_downsample(c, config.voxel_size) for c in clouds_camera]
    if any(len(c) < config.normal_neighbors for c in clouds):
        raise InputError("registration", f"a cloud has fewer than {config.normal_neighbors} points after down-sampling")
    poses = [np.eye(4) if T_camera_object_first is None else np.asarray(T_camera_object_first, dtype=np.float64)]
    model_cloud = apply(invert(poses[0]), clouds[0])
    for k in range(1, len(clouds)):
        motion = poses[-1] @ invert(poses[-2]) if k > 1 else np.eye(4)  # camera frame, k-1 -> k
        guess = motion @ poses[-1]
        if config.method == "open_loop":
            T_prev_current = _register(clouds[k - 1], clouds[k], invert(motion), config)
            poses.append(invert(T_prev_current) @ poses[-1])
        else:
            T_object_camera = _register(model_cloud, clouds[k], invert(guess), config)
            poses.append(invert(T_object_camera))
            model_cloud = _downsample(np.vstack([model_cloud, apply(T_object_camera, clouds[k])]), config.voxel_size)
    return SequenceRegistration(np.array(poses), fuse_model(list(clouds_camera), poses, model))


def _downsample(points: np.ndarray, voxel_size: float) -> np.ndarray:
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64).reshape(-1, 3)))
    return np.asarray(cloud.voxel_down_sample(voxel_size).points)


def _register(target: np.ndarray, source: np.ndarray, T_init: np.ndarray, config: RegistrationConfig) -> np.ndarray:
    """T_target_source by the configured method; T_init where too few points match."""
    if config.method == "gicp":
        found = small_gicp.align(
            target, source, init_T_target_source=T_init, registration_type="GICP",
            downsampling_resolution=config.voxel_size, max_correspondence_distance=config.max_distance,
            max_iterations=config.iterations, rotation_epsilon=1e-5, translation_epsilon=1e-6)
        accepted = found.num_inliers >= config.min_fitness * len(source)
        return _rigid(found.T_target_source) if accepted else T_init
    target_cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(target))
    target_cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(config.normal_neighbors))
    source_cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(source))
    result = o3d.pipelines.registration.registration_icp(
        source_cloud, target_cloud, config.max_distance, T_init,
        o3d.pipelines.registration.TransformationEstimationPointToPlane(),
        o3d.pipelines.registration.ICPConvergenceCriteria(relative_fitness=1e-9, relative_rmse=1e-9,
                                                          max_iteration=config.iterations))
    return _rigid(result.transformation) if result.fitness >= config.min_fitness else T_init


def _rigid(T: np.ndarray) -> np.ndarray:
    """T with its rotation re-orthonormalised: the chained poses would amplify a drift of det R."""
    T = np.array(T, dtype=np.float64)
    T[:3, :3] = Rotation.from_matrix(T[:3, :3]).as_matrix()
    return T
