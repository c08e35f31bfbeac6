"""The fused 3-D model of a body and what is measured with it (seed 001, Sec. 3.3-3.4).

``fuse_model`` moves each frame's points into the body frame by the frame's optimised pose,
fuses them on a voxel grid (Open3D averages the points of a voxel), removes statistical
outliers and projects each point onto the plane of its neighbourhood (a one-step moving
least squares: the stereo depth noise is across the surface, the surface is smooth at the
scale of a millimetre). ``registration_rmse`` is Table 2's error: the model aligned to the true surface,
then the RMSE of its points' distances to that surface. ``measure_relative_pose`` and
``pose_measurement_stats`` are Table 3: a second model registered to the first gives the
body's relative pose, summarised as Euler angles and translations.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import numpy as np
import open3d as o3d
from scipy.sparse import coo_matrix
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from manipercept.core.config import Range
from manipercept.core.se3 import apply, invert
from manipercept.errors import InputError
from manipercept.io.clouds import write_cloud

# Points on each side of registration_rmse's alignment (mesh samples, model subset).
_ALIGN_POINTS = 30000


@dataclass(frozen=True)
class ModelConfig:
    """Model fusion settings.

    Attributes:
        voxel_size: metres; the points of a voxel are averaged into one.
        outlier_neighbors: neighbours of the statistical outlier test (0: no outlier removal).
        outlier_std: a point whose mean neighbour distance exceeds the mean by this many
            standard deviations is removed.
        plane_radius: metres; each point is projected onto the least-squares plane of the
            points within this of it (0: no projection). It rounds edges and corners within
            about this radius.
        plane_neighbors: a point with fewer neighbours than this within ``plane_radius`` is
            left where it is.
    """

    voxel_size: Annotated[float, Range(1e-5, 0.1)] = 0.0005
    outlier_neighbors: Annotated[int, Range(0, 1000)] = 16
    outlier_std: Annotated[float, Range(0.1, 100.0)] = 2.0
    # 1.2 mm (about 20 neighbours at the 0.5 mm voxel): on seed 0's turn the model's RMSE to
    # the mesh 0.163 -> 0.095 mm (0.8 mm: 0.115; 1.6 mm: 0.094, rounder edges).
    plane_radius: Annotated[float, Range(0.0, 0.1)] = 0.0012
    plane_neighbors: Annotated[int, Range(3, 1000)] = 8


def fuse_model(
    points_camera: Sequence[np.ndarray], T_camera_object: Sequence[np.ndarray], config: ModelConfig | None = None
) -> np.ndarray:
    """The body's model in its own frame from the points of several frames.

    Args:
        points_camera: per frame, (N_k, 3) points of the body in that frame's camera frame.
        T_camera_object: per frame, the body's pose in the camera.
        config: voxel size and outlier removal.

    Returns:
        (M, 3) model points in the body frame.
    """
    config = config or ModelConfig()
    if len(points_camera) != len(T_camera_object):
        raise InputError("model", f"{len(points_camera)} clouds for {len(T_camera_object)} poses")
    clouds = [apply(invert(T), np.asarray(p, dtype=np.float64).reshape(-1, 3))
              for p, T in zip(points_camera, T_camera_object)]
    points = np.concatenate(clouds) if clouds else np.zeros((0, 3))
    if len(points) == 0:
        raise InputError("model", "no points to fuse")
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)).voxel_down_sample(config.voxel_size)
    if config.outlier_neighbors and len(cloud.points) > config.outlier_neighbors:
        cloud, _ = cloud.remove_statistical_outlier(config.outlier_neighbors, config.outlier_std)
    fused = np.asarray(cloud.points)
    return _onto_local_planes(fused, config) if config.plane_radius > 0 else fused


def _onto_local_planes(points: np.ndarray, config: ModelConfig) -> np.ndarray:
    """Each point projected onto the plane through its neighbourhood's centroid with the
    neighbourhood's PCA normal (Open3D's normals; the centroids by a sparse neighbour sum)."""
    radius = config.plane_radius
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamRadius(radius))
    normals = np.asarray(cloud.normals)
    pairs = cKDTree(points).query_pairs(radius, output_type="ndarray")
    count = len(points)
    rows = np.concatenate([pairs[:, 0], pairs[:, 1], np.arange(count)])
    cols = np.concatenate([pairs[:, 1], pairs[:, 0], np.arange(count)])
    neighbours = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(count, count)).tocsr()
    size = np.asarray(neighbours.sum(axis=1)).ravel()
    centroid = (neighbours @ points) / size[:, None]
    offset = np.einsum("ij,ij->i", points - centroid, normals)
    offset[size < config.plane_neighbors] = 0.0
    return points - offset[:, None] * normals


def write_model(path: str | Path, model_points: np.ndarray) -> None:
    """Writes the model as PLY (or PCD by the suffix)."""
    write_cloud(path, model_points)


def sample_surface(
    vertices: np.ndarray, faces: np.ndarray, count: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Points uniform over a triangle mesh's area, with the faces' normals.

    Args:
        vertices: (V, 3) mesh vertices.
        faces: (F, 3) vertex indices, counter-clockwise seen from outside.
        count: points to draw.
        rng: the random source.

    Returns:
        (count, 3) points and (count, 3) unit normals.
    """
    triangles = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
    cross = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    area = np.linalg.norm(cross, axis=1)
    chosen = rng.choice(len(triangles), size=count, p=area / area.sum())
    r1, r2 = np.sqrt(rng.random(count)), rng.random(count)
    weights = np.column_stack([1 - r1, r1 * (1 - r2), r1 * r2])
    points = np.einsum("ni,nij->nj", weights, triangles[chosen])
    return points, cross[chosen] / area[chosen, None]


def _surface_scene(vertices: np.ndarray, faces: np.ndarray) -> o3d.t.geometry.RaycastingScene:
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor.from_numpy(np.ascontiguousarray(vertices, dtype=np.float32)),
                        o3d.core.Tensor.from_numpy(np.ascontiguousarray(faces, dtype=np.uint32)))
    return scene


def registration_rmse(
    model_points: np.ndarray,
    mesh_vertices: np.ndarray,
    mesh_faces: np.ndarray,
    T_mesh_model: np.ndarray | None = None,
    max_distance: float = 0.003,
) -> float:
    """Table 2's registration error: RMSE of the model's distances to the true surface.

    As in the paper, the model is first aligned with the truth: point-to-plane ICP (Open3D)
    of the model (a regular subset of at most 30000 points) onto 30000 points sampled on the
    mesh, from T_mesh_model. The distances of all model points are then
    exact point-to-triangle distances (Open3D RaycastingScene.compute_distance).

    Args:
        model_points: (N, 3) model points in the model's frame.
        mesh_vertices, mesh_faces: the true surface in the mesh frame.
        T_mesh_model: initial alignment (identity if None), e.g. from the first frame's truth.
        max_distance: metres, ICP correspondence distance.

    Returns:
        The RMSE in metres.
    """
    points = np.asarray(model_points, dtype=np.float64).reshape(-1, 3)
    if len(points) == 0:
        raise InputError("model", "no model points")
    T_init = np.eye(4) if T_mesh_model is None else np.asarray(T_mesh_model, dtype=np.float64)
    surface, normals = sample_surface(mesh_vertices, mesh_faces, _ALIGN_POINTS, np.random.default_rng(0))
    target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(surface))
    target.normals = o3d.utility.Vector3dVector(normals)
    # The alignment needs no more than a regular subset of a large model; the RMSE takes all.
    source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points[:: max(1, len(points) // _ALIGN_POINTS)]))
    result = o3d.pipelines.registration.registration_icp(
        source, target, max_distance, T_init, o3d.pipelines.registration.TransformationEstimationPointToPlane(),
        o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=50))
    aligned = apply(result.transformation, points)
    distance = _surface_scene(mesh_vertices, mesh_faces).compute_distance(
        o3d.core.Tensor.from_numpy(aligned.astype(np.float32))).numpy()
    return float(np.sqrt(np.mean(distance.astype(np.float64) ** 2)))


def measure_relative_pose(
    points_a: np.ndarray, points_b: np.ndarray, T_init: np.ndarray | None = None, max_distance: float = 0.003,
    voxel_size: float = 0.0005,
) -> np.ndarray:
    """The body's motion between two acquisitions, from their models (Table 3).

    Model B is registered to model A by point-to-plane ICP (Open3D); both are in the same
    (camera) frame, each at its acquisition's pose.

    Args:
        points_a, points_b: (N, 3) models at the first and the second position.
        T_init: initial guess of the motion (identity if None).
        max_distance: metres, ICP correspondence distance.
        voxel_size: metres, the normal estimation radius is four of these.

    Returns:
        T (4, 4) with points_b ~ T points_a: the motion from position A to position B.
    """
    target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points_a, dtype=np.float64)))
    source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points_b, dtype=np.float64)))
    target.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=4 * voxel_size, max_nn=30))
    T_motion = np.eye(4) if T_init is None else np.asarray(T_init, dtype=np.float64)
    result = o3d.pipelines.registration.registration_icp(
        source, target, max_distance, invert(T_motion),
        o3d.pipelines.registration.TransformationEstimationPointToPlane(),
        o3d.pipelines.registration.ICPConvergenceCriteria(relative_fitness=1e-9, relative_rmse=1e-9, max_iteration=100))
    return invert(np.asarray(result.transformation))


def pose_measurement_stats(measured: Sequence[np.ndarray], truth: np.ndarray) -> dict[str, list[float] | float]:
    """Table 3's statistics of repeated measurements of one relative pose.

    Euler angles are extrinsic x, y, z in degrees, translations in millimetres, both per axis.

    Args:
        measured: the measured 4x4 motions.
        truth: the true 4x4 motion.

    Returns:
        euler_{mean,std,median}_deg, euler_abs_error_{max,mean}_deg, translation_{mean,std,
        median}_mm, translation_abs_error_{max,mean}_mm (per axis), and the scalars
        rotation_error_deg_mean and translation_error_mm_mean (means over the axes).
    """
    if len(measured) == 0:
        raise InputError("pose measurement", "no measurements")
    euler = np.array([Rotation.from_matrix(np.asarray(T)[:3, :3]).as_euler("xyz", degrees=True) for T in measured])
    euler_truth = Rotation.from_matrix(np.asarray(truth)[:3, :3]).as_euler("xyz", degrees=True)
    translation = np.array([np.asarray(T)[:3, 3] for T in measured]) * 1000.0
    euler_error = np.abs((euler - euler_truth + 180.0) % 360.0 - 180.0)
    translation_error = np.abs(translation - np.asarray(truth)[:3, 3] * 1000.0)
    stats: dict[str, list[float] | float] = {}
    for name, values, error, unit in (("euler", euler, euler_error, "deg"),
                                      ("translation", translation, translation_error, "mm")):
        stats[f"{name}_mean_{unit}"] = values.mean(axis=0).tolist()
        stats[f"{name}_std_{unit}"] = values.std(axis=0).tolist()
        stats[f"{name}_median_{unit}"] = np.median(values, axis=0).tolist()
        stats[f"{name}_abs_error_max_{unit}"] = error.max(axis=0).tolist()
        stats[f"{name}_abs_error_mean_{unit}"] = error.mean(axis=0).tolist()
    stats["rotation_error_deg_mean"] = float(euler_error.mean())
    stats["translation_error_mm_mean"] = float(translation_error.mean())
    return stats
