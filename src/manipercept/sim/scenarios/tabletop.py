"""Tabletop scene: a few primitives of random size and pose on a table, seen by an RGB-D camera.

:func:`simulate_views` renders one episode's views; the episode seed draws the scene, the
camera poses and the sensor noise. Detections are left to the caller (the oracle detector).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from manipercept.core.camera import CameraIntrinsics
from manipercept.core.records import RGBDFrame
from manipercept.core.se3 import look_at, make_T
from manipercept.sim.camera import LightingConfig, RGBDCamera, SimCapture
from manipercept.sim.noise import DepthNoiseConfig, ImageNoiseConfig
from manipercept.sim.world import World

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
    """

    num_objects_min: int = 2
    num_objects_max: int = 5
    size_min: float = 0.04
    size_max: float = 0.12
    area: tuple[float, float] = (0.22, 0.16)
    standoff_min: float = 0.6
    standoff_max: float = 1.1
    elevation_deg_min: float = 35.0
    elevation_deg_max: float = 75.0
    views: int = 4
    width: int = 640
    height: int = 480
    fov_y_deg: float = 45.0
    light_jitter: float = 0.5
    brightness_min: float = 0.7
    brightness_max: float = 1.0


SHAPES = ("box", "cylinder", "sphere")


def build_tabletop(world: World, config: TabletopSceneConfig) -> list[int]:
    """Adds a table and drops random primitives on it; returns the labelled body ids."""
    rng = world.rng
    world.add_plane()
    world.add_box([0.6, 0.45, TABLE_TOP_Z / 2], make_T(t=[0, 0, TABLE_TOP_Z / 2]), mass=0.0,
                  color=(0.55, 0.45, 0.35, 1), label="table")
    table_id = max(world.objects)
    del world.objects[table_id]  # the table is scenery, not an object to detect
    bodies = []
    count = int(rng.integers(config.num_objects_min, config.num_objects_max + 1))
    placed: list[tuple[np.ndarray, float]] = []
    for index in range(count):
        shape = SHAPES[int(rng.integers(len(SHAPES)))]
        dims = rng.uniform(config.size_min, config.size_max, 3)
        footprint = float(np.linalg.norm(dims[:2])) / 2
        xy = _free_spot(rng, config.area, footprint, placed)
        placed.append((xy, footprint))
        color = (*rng.uniform(0.15, 0.95, 3), 1.0)
        yaw = Rotation.from_euler("z", rng.uniform(-np.pi, np.pi)).as_matrix()
        if shape == "box":
            T = make_T(yaw, [*xy, TABLE_TOP_Z + dims[2] / 2 + 0.002])
            bodies.append(world.add_box(dims / 2, T, color=color, label="box", name=f"box_{index}"))
        elif shape == "cylinder":
            radius, height = dims[0] / 2, dims[2]
            T = make_T(yaw, [*xy, TABLE_TOP_Z + height / 2 + 0.002])
            bodies.append(world.add_cylinder(radius, height, T, color=color, label="cylinder",
                                             name=f"cylinder_{index}"))
        else:
            radius = dims[0] / 2
            T = make_T(yaw, [*xy, TABLE_TOP_Z + radius + 0.002])
            bodies.append(world.add_sphere(radius, T, color=color, label="sphere", name=f"sphere_{index}"))
    world.settle(0.5)
    return bodies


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
        bodies = build_tabletop(world, scene)
        labels = {body: world.objects[body].label for body in bodies}
        lighting = sample_lighting(world.rng, scene)
        for view in range(scene.views):
            camera = RGBDCamera(intrinsics, sample_camera_pose(world.rng, scene), noise=depth_noise,
                                image_noise=image_noise, lighting=lighting)
            capture = camera.capture(world, sensor_rng)
            yield view, world, dataclasses.replace(capture.frame, name=f"{view:04d}"), capture, labels
