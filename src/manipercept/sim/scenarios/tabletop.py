"""Tabletop scene: a few objects of random size and pose on a table, seen by an RGB-D camera.

The objects are primitives (box, cylinder, sphere) and irregular generated meshes (the convex
hull of random points); some stand in contact with a neighbour, and walls and shelves stand
1-3 m behind the table, as in real table-top frames (see ``docs/tabletop.md``).
:func:`simulate_views` renders one episode's views; the episode seed draws the scene, the
camera poses and the sensor noise. Detections are left to the caller (the oracle detector).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Annotated

import numpy as np
from scipy.spatial.transform import Rotation

from manipercept.core.camera import CameraIntrinsics
from manipercept.core.config import ConfigRule, Range, require_order
from manipercept.core.records import RGBDFrame
from manipercept.core.se3 import look_at, make_T
from manipercept.sim.camera import LightingConfig, RGBDCamera, SimCapture
from manipercept.sim.noise import DepthNoiseConfig, ImageNoiseConfig
from manipercept.sim.scenarios.background import add_background
from manipercept.sim.world import World, convex_hull_mesh

TABLE_TOP_Z = 0.4  # a table standing on the ground plane


@dataclass(frozen=True)
class TabletopSceneConfig:
    """Attributes:
    num_objects_min / num_objects_max: objects per episode, drawn uniformly.
    size_min / size_max: smallest and largest object dimension in metres.
    area: half extents (x, y) of the table area objects are dropped on.
    standoff_min / standoff_max: camera distance to the look-at point in metres.
    elevation_deg_min / elevation_deg_max: camera elevation above the table plane.
    views: camera poses per episode (each a frame).
    width / height / fov_y_deg: camera image size and vertical field of view.
    light_jitter: random spread of the light direction per episode (0 = fixed).
    brightness_min / brightness_max: range of the light's intensity per episode.
    table_half_extents: (x, y) half extents of the table top; the default is small enough that
        objects near its edge show the floor and the background past their silhouettes
        ((0.6, 0.45) is the table of the scene before the background cases).
    background_walls: four walls around the table, each ``background_distance_min`` to
        ``background_distance_max`` metres from its center (so every view sees one behind the
        table, 1-3 m from the camera), drawn per wall.
    background_shelves: shelves with boxes on their boards, standing against distinct walls
        (0-4; only with ``background_walls``).
    touching_fraction: chance that an object is placed in contact with an earlier one (0.5 mm
        apart before the scene settles) instead of clear of the others; spheres, which roll
        apart at the least push, never touch.
    mesh_fraction: chance that an object is an irregular generated mesh (the convex hull of
        random points inside its size) instead of a primitive.
    With ``table_half_extents=(0.6, 0.45)`` and each of the last four set to False / 0, an
    episode is exactly the scene before these cases (no extra draws).
    """

    num_objects_min: Annotated[int, Range(1, 20)] = 2
    num_objects_max: Annotated[int, Range(1, 20)] = 5
    size_min: Annotated[float, Range(0.005, 1.0)] = 0.04
    size_max: Annotated[float, Range(0.005, 1.0)] = 0.12
    area: Annotated[tuple[float, float], Range(0.01, 2.0)] = (0.22, 0.16)
    standoff_min: Annotated[float, Range(0.1, 5.0)] = 0.6
    standoff_max: Annotated[float, Range(0.1, 5.0)] = 1.1
    elevation_deg_min: Annotated[float, Range(0.0, 90.0)] = 35.0
    elevation_deg_max: Annotated[float, Range(0.0, 90.0)] = 75.0
    views: Annotated[int, Range(1, 64)] = 4
    width: Annotated[int, Range(16, 8192)] = 640
    height: Annotated[int, Range(16, 8192)] = 480
    fov_y_deg: Annotated[float, Range(10.0, 170.0)] = 45.0
    light_jitter: Annotated[float, Range(0.0, 10.0)] = 0.5
    brightness_min: Annotated[float, Range(0.0, 2.0)] = 0.7
    brightness_max: Annotated[float, Range(0.0, 2.0)] = 1.0
    table_half_extents: Annotated[tuple[float, float], Range(0.05, 5.0)] = (0.4, 0.3)
    background_walls: bool = True
    background_distance_min: Annotated[float, Range(0.1, 20.0)] = 1.0
    background_distance_max: Annotated[float, Range(0.1, 20.0)] = 2.0
    background_shelves: Annotated[int, Range(0, 4)] = 2
    touching_fraction: Annotated[float, Range(0.0, 1.0)] = 0.3
    mesh_fraction: Annotated[float, Range(0.0, 1.0)] = 0.25

    def __post_init__(self) -> None:
        require_order(self, ("num_objects_min", "num_objects_max"), ("size_min", "size_max"),
                      ("standoff_min", "standoff_max"), ("elevation_deg_min", "elevation_deg_max"),
                      ("brightness_min", "brightness_max"), ("background_distance_min", "background_distance_max"))
        if any(a > t for a, t in zip(self.area, self.table_half_extents)):
            raise ConfigRule(("area", "table_half_extents"), f"the drop area {self.area} must lie on the table "
                             f"{self.table_half_extents} (both half extents)")


SHAPES = ("box", "cylinder", "sphere")
CONTACT_GAP = 0.0005  # touching objects start this far apart: in contact, not overlapping


@dataclass(frozen=True)
class TabletopScene:
    """Body ids of a built tabletop scene.

    Attributes:
        objects: the labelled objects on the table.
        background: walls, shelves and their boxes (scenery).
        touching: (object, neighbour) pairs placed in contact.
    """

    objects: list[int]
    background: list[int]
    touching: list[tuple[int, int]]


def build_tabletop(world: World, config: TabletopSceneConfig) -> TabletopScene:
    """Adds a table, drops random objects on it (some touching) and the background behind it."""
    rng = world.rng
    world.add_plane()
    table_half = config.table_half_extents
    world.add_box([*table_half, TABLE_TOP_Z / 2], make_T(t=[0, 0, TABLE_TOP_Z / 2]), mass=0.0,
                  color=(0.55, 0.45, 0.35, 1), label="table")
    table_id = max(world.objects)
    del world.objects[table_id]  # the table is scenery, not an object to detect
    bodies: list[int] = []
    touching: list[tuple[int, int]] = []
    count = int(rng.integers(config.num_objects_min, config.num_objects_max + 1))
    placed: list[tuple[np.ndarray, float]] = []
    for index in range(count):
        # Draws for the optional cases only when they are on: off, the episode is as before.
        mesh = config.mesh_fraction > 0 and rng.random() < config.mesh_fraction
        shape = "mesh" if mesh else SHAPES[int(rng.integers(len(SHAPES)))]
        dims = rng.uniform(config.size_min, config.size_max, 3)
        footprint = float(np.linalg.norm(dims[:2])) / 2
        # Spheres neither touch nor are touched: the least push and they roll apart.
        candidates = [k for k, body in enumerate(bodies) if world.objects[body].shape != "sphere"]
        touch = (config.touching_fraction > 0 and shape != "sphere" and bool(candidates)
                 and rng.random() < config.touching_fraction)
        neighbour = candidates[int(rng.integers(len(candidates)))] if touch else -1  # index into placed, bodies
        xy = placed[neighbour][0] if touch else _free_spot(rng, config.area, footprint, placed)
        color = (*rng.uniform(0.15, 0.95, 3), 1.0)
        yaw = Rotation.from_euler("z", rng.uniform(-np.pi, np.pi)).as_matrix()
        name = f"{shape}_{index}"
        if shape == "box":
            T = make_T(yaw, [*xy, TABLE_TOP_Z + dims[2] / 2 + 0.002])
            body = world.add_box(dims / 2, T, color=color, label="box", name=name)
        elif shape == "cylinder":
            radius, height = dims[0] / 2, dims[2]
            T = make_T(yaw, [*xy, TABLE_TOP_Z + height / 2 + 0.002])
            body = world.add_cylinder(radius, height, T, color=color, label="cylinder", name=name)
        elif shape == "sphere":
            radius = dims[0] / 2
            T = make_T(yaw, [*xy, TABLE_TOP_Z + radius + 0.002])
            body = world.add_sphere(radius, T, color=color, label="sphere", name=name)
        else:
            vertices, faces = irregular_mesh(rng, dims)
            T = make_T(yaw, [*xy, TABLE_TOP_Z - vertices[:, 2].min() + 0.002])
            body = world.add_mesh(vertices, faces, T, color=color, label="irregular", name=name)
        if touch:
            room = np.asarray(table_half) - footprint  # the object's center stays this far inside
            contact = _place_in_contact(world, rng, body, bodies[neighbour], bodies, footprint + placed[neighbour][1],
                                        room)
            if contact is None:  # no contact spot clear of the others: stand it apart
                xy = _free_spot(rng, config.area, footprint, placed)
                world.set_pose(body, make_T(T[:3, :3], [*xy, T[2, 3]]))
            else:
                xy = contact
                touching.append((body, bodies[neighbour]))
        placed.append((np.asarray(xy, dtype=np.float64), footprint))
        bodies.append(body)
    world.settle(0.5)
    background: list[int] = []
    if config.background_walls:
        background = add_background(world, rng, (0.0, 0.0), table_half, config.background_distance_min,
                                    config.background_distance_max, config.background_shelves)
    return TabletopScene(bodies, background, touching)


def irregular_mesh(rng: np.random.Generator, dims: np.ndarray, points: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """An irregular solid: the convex hull of random points inside the ellipsoid of ``dims``,
    cut flat at the bottom.

    Args:
        rng: draws the points.
        dims: (3,) extents of the ellipsoid the points lie in, metres.
        points: points drawn (the hull keeps those on its surface).

    Returns:
        (V, 3) vertices centered on the solid's volumetric centroid and (F, 3) triangles,
        counter-clockwise seen from outside.
    """
    directions = rng.normal(size=(points, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    cloud = directions * rng.uniform(0.6, 1.0, (points, 1)) * np.asarray(dims) / 2
    # A flat base, as most things on a table have: a hull of random points alone rocks and rolls.
    base = -0.2 * dims[2]
    cloud[:, 2] = np.maximum(cloud[:, 2], base)
    return convex_hull_mesh(cloud)


def _place_in_contact(world: World, rng: np.random.Generator, body: int, neighbour: int, others: list[int],
                      reach: float, room: np.ndarray, tries: int = 6) -> np.ndarray | None:
    """Slides ``body`` toward ``neighbour`` from a random side until they are CONTACT_GAP apart,
    clear of every other object and with its (x, y) within +-``room``; returns that (x, y), or
    None when no side gives it."""
    T = world.pose(body)
    center = world.pose(neighbour)[:2, 3]
    for _ in range(tries):
        angle = rng.uniform(-np.pi, np.pi)
        direction = np.array([np.cos(angle), np.sin(angle)])
        T[:2, 3] = center + (reach + 0.02) * direction
        for _ in range(8):  # the gap shrinks about as the body moves on a convex pair
            world.set_pose(body, T)
            gap = world.distance(body, neighbour)
            if abs(gap - CONTACT_GAP) < 2e-4:
                break
            T[:2, 3] -= (gap - CONTACT_GAP) * direction
        clear = all(world.distance(body, other) > CONTACT_GAP for other in others if other != neighbour)
        if abs(gap - CONTACT_GAP) < 2e-4 and clear and bool(np.all(np.abs(T[:2, 3]) <= room)):
            return T[:2, 3].copy()
    return None


def _free_spot(rng: np.random.Generator, area, footprint: float, placed) -> np.ndarray:
    """A table position clear of the objects placed so far (best of a few tries)."""
    best, best_clearance = None, -np.inf
    for _ in range(30):
        xy = rng.uniform(-np.asarray(area), np.asarray(area))
        clearance = min((np.linalg.norm(xy - other) - footprint - r for other, r in placed), default=np.inf)
        if clearance > 0.01:
            return xy
        if clearance > best_clearance:
            best, best_clearance = xy, clearance
    assert best is not None  # every try beats -inf
    return best


def sample_camera_pose(rng: np.random.Generator, config: TabletopSceneConfig) -> np.ndarray:
    """T_world_camera looking at the table area from a random standoff, azimuth and elevation."""
    standoff = rng.uniform(config.standoff_min, config.standoff_max)
    elevation = np.radians(rng.uniform(config.elevation_deg_min, config.elevation_deg_max))
    azimuth = rng.uniform(-np.pi, np.pi)
    target = np.array([*rng.uniform(-0.05, 0.05, 2), TABLE_TOP_Z + 0.03])
    eye = target + standoff * np.array([np.cos(elevation) * np.cos(azimuth),
                                        np.cos(elevation) * np.sin(azimuth), np.sin(elevation)])
    return look_at(eye, target)


def sample_lighting(rng: np.random.Generator, config: TabletopSceneConfig) -> LightingConfig:
    """A light above the table from a random direction, at a random intensity."""
    default = LightingConfig()
    direction = np.asarray(default.direction) + rng.normal(0.0, config.light_jitter, 3) * [1, 1, 0.3]
    direction[2] = abs(direction[2]) + 0.3  # always from above the table
    level = rng.uniform(config.brightness_min, config.brightness_max)
    return LightingConfig(direction=tuple(direction), color=(level, level, level))


def simulate_views(scene: TabletopSceneConfig, depth_noise: DepthNoiseConfig | None = None,
                   image_noise: ImageNoiseConfig | None = None,
                   seed: int = 0) -> Iterator[tuple[int, World, RGBDFrame, SimCapture, dict[int, str]]]:
    """Yields (view, world, frame, capture, labels) for each camera view of one episode.

    A seed reproduces the episode: the scene, lighting and camera poses are drawn from
    ``World(seed).rng``, sensor noise from the first child of ``SeedSequence(seed).spawn(2)``
    (the second is left to the detector). ``frame.name`` is the view ("0000"); ``labels`` gives
    the label of every object body id in ``capture.instance_mask``. The world is open while the
    caller handles a view (for ground truth) and closed after.

    Args:
        scene: objects, camera and lighting settings.
        depth_noise: depth noise of the camera (None = perfect depth).
        image_noise: colour noise (None = perfect colour).
        seed: episode seed.
    """
    sensor_rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(2)[0])
    intrinsics = CameraIntrinsics.from_fov(scene.width, scene.height, np.radians(scene.fov_y_deg))
    with World(seed) as world:
        bodies = build_tabletop(world, scene).objects
        labels = {body: world.objects[body].label for body in bodies}
        lighting = sample_lighting(world.rng, scene)
        for view in range(scene.views):
            camera = RGBDCamera(intrinsics, sample_camera_pose(world.rng, scene), noise=depth_noise,
                                image_noise=image_noise, lighting=lighting)
            capture = camera.capture(world, sensor_rng)
            yield view, world, dataclasses.replace(capture.frame, name=f"{view:04d}"), capture, labels
