"""A synthetic turntable sequence for the reconstruct tests, without rendering.

A box (40 x 30 x 36 mm) with textured landmarks turns on a tilted turntable axis in front of
a static rectified stereo pair; a ball-shaped tool (its own landmarks) moves between camera and
box and hides the landmarks behind it. Observations: per frame and body, track ids (a new id
each time a landmark comes back into view, as a front end's tracks break), noisy stereo
pixels and ORB-like 32-byte descriptors with a few flipped bits; plus dense noisy clouds of
the visible surfaces (the segmented clouds of the baselines). ``frame_motion`` plays the
segmentation's frame-to-frame PnP (T_curr_prev), the tracker's T_init.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import open3d as o3d

from manipercept.core.camera import CameraIntrinsics
from manipercept.core.se3 import apply, invert, make_T, rotation_from_axis_angle
from manipercept.reconstruct.model import sample_surface

INTRINSICS = CameraIntrinsics(np.array([[1400.0, 0, 640], [0, 1400.0, 400], [0, 0, 1]]), 1280, 800)
BASELINE = 0.12
TOOL_RADIUS = 0.012


@dataclass
class BodyObservation:
    ids: np.ndarray
    left: np.ndarray
    right: np.ndarray
    descriptors: np.ndarray


@dataclass
class TurntableSequence:
    T_camera_object: list[np.ndarray]  # truth, box
    T_camera_tool: list[np.ndarray]  # truth, tool
    box: list[BodyObservation]
    tool: list[BodyObservation]
    box_clouds: list[np.ndarray]  # dense, camera frame, box only
    scene_clouds: list[np.ndarray]  # dense, box and tool together
    mesh_vertices: np.ndarray
    mesh_faces: np.ndarray


def box_mesh() -> tuple[np.ndarray, np.ndarray]:
    mesh = o3d.geometry.TriangleMesh.create_box(0.040, 0.030, 0.036)
    vertices = np.asarray(mesh.vertices) - np.array([0.020, 0.015, 0.018])
    return vertices, np.asarray(mesh.triangles)


def _sphere_hits(origins_to: np.ndarray, center: np.ndarray, radius: float, camera: np.ndarray) -> np.ndarray:
    """Whether the segment camera -> point passes through the sphere (before the point)."""
    direction = origins_to - camera
    length = np.linalg.norm(direction, axis=1)
    unit = direction / length[:, None]
    along = (center - camera) @ unit.T
    closest = camera + along[:, None] * unit
    return (np.linalg.norm(closest - center, axis=1) < radius) & (along > 0) & (along < length - radius * 0.5)


def _project(points_camera: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    K = INTRINSICS.K
    z = points_camera[:, 2]
    u = K[0, 0] * points_camera[:, 0] / z + K[0, 2]
    v = K[1, 1] * points_camera[:, 1] / z + K[1, 2]
    ur = u - K[0, 0] * BASELINE / z
    return np.column_stack([u, v]), np.column_stack([ur, v])


class _Tracks:
    """New track id whenever a landmark comes back into view."""

    def __init__(self, count: int, first_id: int) -> None:
        self.current = np.full(count, -1, dtype=np.int64)
        self.next_id = first_id

    def ids(self, visible: np.ndarray) -> np.ndarray:
        self.current[~visible] = -1
        new = visible & (self.current < 0)
        self.current[new] = np.arange(self.next_id, self.next_id + new.sum())
        self.next_id += int(new.sum())
        return self.current[visible]


def turntable_sequence(
    frames: int = 76, degrees_per_frame: float = 5.0, landmarks: int = 700, pixel_sigma: float = 0.3,
    dense_points: int = 4000, seed: int = 0,
) -> TurntableSequence:
    rng = np.random.default_rng(seed)
    vertices, faces = box_mesh()
    points_object, normals_object = sample_surface(vertices, faces, landmarks, rng)
    box_descriptors = rng.integers(0, 256, size=(landmarks, 32), dtype=np.uint8)
    tool_count = 200
    tool_points = rng.normal(size=(tool_count, 3))
    tool_points = TOOL_RADIUS * tool_points / np.linalg.norm(tool_points, axis=1, keepdims=True)
    tool_descriptors = rng.integers(0, 256, size=(tool_count, 32), dtype=np.uint8)
    axis = np.array([0.0, -1.0, -0.35])
    axis /= np.linalg.norm(axis)
    T_camera_axis = make_T(t=[0.005, 0.01, 0.36])
    T_axis_object = make_T(rotation_from_axis_angle([1.0, 0.3, 0.0], 0.3), [0.004, -0.002, 0.0])
    box_tracks, tool_tracks = _Tracks(landmarks, 0), _Tracks(tool_count, 0)
    camera_left, camera_right = np.zeros(3), np.array([BASELINE, 0.0, 0.0])
    sequence = TurntableSequence([], [], [], [], [], [], vertices, faces)
    for k in range(frames):
        turn = make_T(rotation_from_axis_angle(axis, np.radians(degrees_per_frame * k)))
        T_box = T_camera_axis @ turn @ T_axis_object
        tool_center = np.array([0.03 * np.sin(2 * np.pi * k / 23.0), 0.01 * np.cos(2 * np.pi * k / 17.0), 0.31])
        T_tool = make_T(rotation_from_axis_angle([0.0, 0.0, 1.0], 0.1 * k), tool_center)
        sequence.T_camera_object.append(T_box)
        sequence.T_camera_tool.append(T_tool)
        box_camera, box_normals = apply(T_box, points_object), normals_object @ T_box[:3, :3].T
        view = -box_camera / np.linalg.norm(box_camera, axis=1, keepdims=True)
        facing = np.einsum("ij,ij->i", box_normals, view) > 0.15
        hidden = _sphere_hits(box_camera, tool_center, TOOL_RADIUS, camera_left) | _sphere_hits(
            box_camera, tool_center, TOOL_RADIUS, camera_right)
        sequence.box.append(_observe(box_camera[facing & ~hidden], box_descriptors[facing & ~hidden],
                                     box_tracks.ids(facing & ~hidden), pixel_sigma, rng))
        tool_camera = apply(T_tool, tool_points)
        tool_view = -tool_camera / np.linalg.norm(tool_camera, axis=1, keepdims=True)
        tool_facing = np.einsum("ij,ij->i", (tool_camera - tool_center) / TOOL_RADIUS, tool_view) > 0.15
        sequence.tool.append(_observe(tool_camera[tool_facing], tool_descriptors[tool_facing],
                                      tool_tracks.ids(tool_facing), pixel_sigma, rng))
        # Dense clouds: fresh surface samples, depth noise of a 0.3 px disparity error.
        surface, surface_normals = sample_surface(vertices, faces, dense_points, rng)
        surface_camera, surface_normals = apply(T_box, surface), surface_normals @ T_box[:3, :3].T
        seen = (np.einsum("ij,ij->i", surface_normals, -surface_camera) > 0) & ~_sphere_hits(
            surface_camera, tool_center, TOOL_RADIUS, camera_left)
        box_cloud = _depth_noise(surface_camera[seen], rng)
        tool_surface = rng.normal(size=(dense_points // 4, 3))
        tool_surface = tool_center + TOOL_RADIUS * tool_surface / np.linalg.norm(tool_surface, axis=1, keepdims=True)
        tool_seen = np.einsum("ij,ij->i", tool_surface - tool_center, -tool_surface) > 0
        tool_cloud = _depth_noise(tool_surface[tool_seen], rng)
        sequence.box_clouds.append(box_cloud)
        sequence.scene_clouds.append(np.vstack([box_cloud, tool_cloud]))
    return sequence


def _depth_noise(points: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    z = points[:, 2]
    sigma = z**2 / (INTRINSICS.K[0, 0] * BASELINE) * 0.3
    return points * (1.0 + rng.normal(size=len(z)) * sigma / z)[:, None]


def _observe(points_camera: np.ndarray, descriptors: np.ndarray, ids: np.ndarray, pixel_sigma: float,
             rng: np.random.Generator) -> BodyObservation:
    left, right = _project(points_camera)
    left = left + rng.normal(scale=pixel_sigma, size=left.shape)
    right = np.column_stack([right[:, 0] + rng.normal(scale=pixel_sigma, size=len(right)), left[:, 1]])
    flips = rng.random(descriptors.shape + (8,)) < 0.03
    noisy = descriptors ^ np.packbits(flips, axis=-1).reshape(descriptors.shape)
    return BodyObservation(ids, left, right, noisy)


def triangulate(observation: BodyObservation) -> np.ndarray:
    K = INTRINSICS.K
    z = K[0, 0] * BASELINE / (observation.left[:, 0] - observation.right[:, 0])
    u, v = observation.left[:, 0], observation.left[:, 1]
    return np.column_stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z])


def frame_motion(previous: BodyObservation, current: BodyObservation) -> np.ndarray:
    """T_curr_prev from the previous frame's 3-D points and the current pixels (PnP)."""
    _, at_prev, at_curr = np.intersect1d(previous.ids, current.ids, return_indices=True)
    points = triangulate(previous)[at_prev]
    found, rvec, tvec = cv2.solvePnP(points, current.left[at_curr], INTRINSICS.K, None, flags=cv2.SOLVEPNP_SQPNP)
    assert found
    return make_T(cv2.Rodrigues(rvec)[0], tvec.ravel())


def relative_errors(estimated: list[np.ndarray], truth: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Per frame, rotation (deg) and translation (mm) error of the motion since frame 0."""
    rotation, translation = [], []
    for T_est, T_true in zip(estimated, truth):
        motion_est, motion_true = T_est @ invert(estimated[0]), T_true @ invert(truth[0])
        error = invert(motion_true) @ motion_est
        rotation.append(np.degrees(np.arccos(np.clip((np.trace(error[:3, :3]) - 1) / 2, -1, 1))))
        # Translation error of the body's center, the quantity a model's placement shows.
        center = truth[0][:3, 3]
        offset = apply(motion_est, center[None])[0] - apply(motion_true, center[None])[0]
        translation.append(1000 * np.linalg.norm(offset))
    return np.array(rotation), np.array(translation)
