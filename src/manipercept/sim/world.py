"""The PyBullet world: DIRECT mode, fixed time step, seeded, with labelled objects.

Only ``sim/`` imports PyBullet. Poses cross this boundary as 4x4 ``T_world_body`` matrices;
PyBullet's xyzw quaternions stay inside.
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pybullet as p
import pybullet_data

from manipercept.core.se3 import make_T


def pose_to_T(position, quat_xyzw) -> np.ndarray:
    """4x4 transform from a PyBullet position and xyzw quaternion."""
    R = np.asarray(p.getMatrixFromQuaternion(quat_xyzw), dtype=np.float64).reshape(3, 3)
    return make_T(R, position)


def T_to_pose(T: np.ndarray) -> tuple[list[float], list[float]]:
    """PyBullet (position, quat_xyzw) from a 4x4 transform."""
    from scipy.spatial.transform import Rotation

    return list(map(float, T[:3, 3])), list(map(float, Rotation.from_matrix(T[:3, :3]).as_quat()))


@dataclass
class SimObject:
    """An object the world knows the truth of.

    Attributes:
        body_id: PyBullet body unique id.
        name: unique name in the world.
        label: class label a detector should report.
        shape: "box", "cylinder", "sphere", "mesh" or "urdf".
        size: shape parameters in metres (half_extents, radius, height, ...).
        T_body_centroid: volumetric centroid in the body frame (identity for primitives).
        specular: shiny surface; simulated depth cameras drop many of its pixels.
    """

    body_id: int
    name: str
    label: str
    shape: str
    size: dict = field(default_factory=dict)
    T_body_centroid: np.ndarray = field(default_factory=lambda: np.eye(4))
    specular: bool = False


class World:
    """A seeded PyBullet world in DIRECT mode.

    Args:
        seed: seeds ``self.rng``, the generator every random draw of the world goes through.
        time_step: fixed physics step in seconds.
        gravity: z acceleration in m/s^2.
    """

    def __init__(self, seed: int = 0, time_step: float = 1.0 / 240.0, gravity: float = -9.81) -> None:
        self.client = p.connect(p.DIRECT)
        self.rng = np.random.default_rng(seed)
        self.time_step = time_step
        self.time = 0.0
        self.objects: dict[int, SimObject] = {}
        self._before_step: list[Callable[[World], None]] = []
        self._mesh_dir: Path | None = None  # OBJ files of generated meshes, removed on close
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=self.client)
        p.setTimeStep(time_step, physicsClientId=self.client)
        p.setGravity(0, 0, gravity, physicsClientId=self.client)
        p.setPhysicsEngineParameter(deterministicOverlappingPairs=1, physicsClientId=self.client)

    # -- building ---------------------------------------------------------------------------
    def add_plane(self) -> int:
        """The ground plane at z = 0 (not a labelled object)."""
        return p.loadURDF("plane.urdf", physicsClientId=self.client)

    def _add_primitive(self, shape: str, size: dict, T_world_body: np.ndarray, mass: float,
                       color: tuple[float, float, float, float], label: str, name: str | None) -> int:
        kwargs = {"physicsClientId": self.client}
        if shape == "box":
            col = p.createCollisionShape(p.GEOM_BOX, halfExtents=size["half_extents"], **kwargs)
            vis = p.createVisualShape(p.GEOM_BOX, halfExtents=size["half_extents"], rgbaColor=color, **kwargs)
        elif shape == "cylinder":
            col = p.createCollisionShape(p.GEOM_CYLINDER, radius=size["radius"], height=size["height"], **kwargs)
            vis = p.createVisualShape(p.GEOM_CYLINDER, radius=size["radius"], length=size["height"],
                                      rgbaColor=color, **kwargs)
        elif shape == "sphere":
            col = p.createCollisionShape(p.GEOM_SPHERE, radius=size["radius"], **kwargs)
            vis = p.createVisualShape(p.GEOM_SPHERE, radius=size["radius"], rgbaColor=color, **kwargs)
        else:
            raise ValueError(f"unknown primitive {shape!r}")
        position, quat = T_to_pose(T_world_body)
        body = p.createMultiBody(mass, col, vis, position, quat, **kwargs)
        return self.register(body, label, shape, size, name)

    def add_box(self, half_extents, T_world_body, mass=0.2, color=(0.8, 0.3, 0.2, 1), label="box", name=None) -> int:
        return self._add_primitive("box", {"half_extents": list(map(float, half_extents))}, T_world_body, mass,
                                   color, label, name)

    def add_cylinder(self, radius, height, T_world_body, mass=0.2, color=(0.2, 0.5, 0.8, 1), label="cylinder",
                     name=None) -> int:
        return self._add_primitive("cylinder", {"radius": float(radius), "height": float(height)}, T_world_body,
                                   mass, color, label, name)

    def add_sphere(self, radius, T_world_body, mass=0.2, color=(0.3, 0.8, 0.3, 1), label="sphere", name=None) -> int:
        return self._add_primitive("sphere", {"radius": float(radius)}, T_world_body, mass, color, label, name)

    def add_mesh(self, vertices, faces, T_world_body, mass=0.2, color=(0.6, 0.6, 0.6, 1), label="mesh",
                 name=None) -> int:
        """A body of a closed triangle mesh, written as an OBJ file that PyBullet loads.

        PyBullet collides a moving mesh as the convex hull of its vertices; the visual shape is
        the mesh itself, flat-shaded. The truth is the mesh's volumetric centroid
        (``T_body_centroid``), which is also the body's center of mass.

        Args:
            vertices: (V, 3) vertices in the body frame, metres.
            faces: (F, 3) vertex indices of each triangle, counter-clockwise seen from outside.
            T_world_body: 4x4 pose of the body frame.
            mass: kg (0 = static).
            color: RGBA in [0, 1].
            label / name: as for the primitives.
        """
        vertices = np.asarray(vertices, dtype=np.float64)
        faces = np.asarray(faces, dtype=np.int64)
        centroid = mesh_centroid(vertices, faces)
        if self._mesh_dir is None:
            self._mesh_dir = Path(tempfile.mkdtemp(prefix="manipercept_meshes_"))
        # A fresh name per mesh: PyBullet may cache meshes by file name.
        path = self._mesh_dir / f"mesh_{len(list(self._mesh_dir.iterdir()))}.obj"
        path.write_text(_obj_text(vertices, faces))
        kwargs = {"physicsClientId": self.client}
        col = p.createCollisionShape(p.GEOM_MESH, fileName=str(path), **kwargs)
        vis = p.createVisualShape(p.GEOM_MESH, fileName=str(path), rgbaColor=color, **kwargs)
        position, quat = T_to_pose(T_world_body)
        body = p.createMultiBody(mass, col, vis, position, quat, baseInertialFramePosition=centroid.tolist(),
                                 **kwargs)
        size = {"vertices": vertices.tolist(), "faces": faces.tolist()}
        return self.register(body, label, "mesh", size, name, make_T(None, centroid))

    def distance(self, body_a: int, body_b: int, max_distance: float = 1.0) -> float:
        """Smallest distance between two bodies' collision shapes in metres (negative when they
        overlap; ``inf`` when farther apart than ``max_distance``)."""
        points = p.getClosestPoints(body_a, body_b, max_distance, physicsClientId=self.client)
        return min((float(point[8]) for point in points), default=float("inf"))

    def register(self, body_id: int, label: str, shape: str, size: dict | None = None, name: str | None = None,
                 T_body_centroid: np.ndarray | None = None) -> int:
        """Makes a body a labelled object with ground truth; returns its id."""
        name = name or f"{label}_{body_id}"
        self.objects[body_id] = SimObject(body_id, name, label, shape, size or {},
                                          np.eye(4) if T_body_centroid is None else T_body_centroid)
        return body_id

    # -- time and state ---------------------------------------------------------------------
    def add_before_step(self, hook: Callable[[World], None]) -> None:
        """Runs ``hook(world)`` before every physics step (kinematic bodies, conveyors)."""
        self._before_step.append(hook)

    def remove_before_step(self, hook: Callable[[World], None]) -> None:
        self._before_step.remove(hook)

    def step(self, steps: int = 1) -> None:
        for _ in range(steps):
            for hook in list(self._before_step):  # a hook may remove itself
                hook(self)
            p.stepSimulation(physicsClientId=self.client)
            self.time += self.time_step

    def settle(self, seconds: float = 1.0) -> None:
        """Steps until objects come to rest (or ``seconds`` have passed)."""
        self.step(int(round(seconds / self.time_step)))

    def pose(self, body_id: int) -> np.ndarray:
        """T_world_body of a body's base frame."""
        position, quat = p.getBasePositionAndOrientation(body_id, physicsClientId=self.client)
        return pose_to_T(position, quat)

    def set_pose(self, body_id: int, T_world_body: np.ndarray) -> None:
        position, quat = T_to_pose(T_world_body)
        p.resetBasePositionAndOrientation(body_id, position, quat, physicsClientId=self.client)

    def centroid_world(self, body_id: int) -> np.ndarray:
        """Ground-truth volumetric centroid of a labelled object in the world frame."""
        T = self.pose(body_id) @ self.objects[body_id].T_body_centroid
        return T[:3, 3].copy()

    def close(self) -> None:
        if p.isConnected(self.client):
            p.disconnect(self.client)
        if self._mesh_dir is not None:
            shutil.rmtree(self._mesh_dir, ignore_errors=True)
            self._mesh_dir = None

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def mesh_centroid(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(3,) volumetric centroid of a closed, outward-oriented (V, 3) / (F, 3) triangle mesh.

    The signed tetrahedra from the origin to each face sum to the volume; their centroids,
    weighted by volume, to the solid's centroid.
    """
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    volumes = np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0
    return ((a + b + c) / 4.0 * volumes[:, None]).sum(axis=0) / volumes.sum()


def convex_hull_mesh(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The convex hull of (N, 3) ``points``: (V, 3) vertices centred on its volumetric centroid
    and (F, 3) int64 triangles, counter-clockwise seen from outside."""
    from scipy.spatial import ConvexHull

    hull = ConvexHull(points)
    used, faces = np.unique(hull.simplices, return_inverse=True)
    faces = faces.reshape(-1, 3).astype(np.int64)
    vertices = points[used]
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    inward = np.einsum("ij,ij->i", np.cross(b - a, c - a), hull.equations[:, :3]) < 0
    faces[inward] = faces[inward][:, ::-1]
    return vertices - mesh_centroid(vertices, faces), faces


def _obj_text(vertices: np.ndarray, faces: np.ndarray) -> str:
    """Wavefront OBJ of a triangle mesh with one normal per face (flat shading)."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    normals = np.cross(b - a, c - a)
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in vertices]
    lines += [f"vn {x:.6f} {y:.6f} {z:.6f}" for x, y, z in normals]
    lines += [f"f {i + 1}//{n + 1} {j + 1}//{n + 1} {k + 1}//{n + 1}" for n, (i, j, k) in enumerate(faces)]
    return "\n".join(lines) + "\n"
