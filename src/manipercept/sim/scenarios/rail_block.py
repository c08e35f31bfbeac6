"""rail-block scene (seed 000): a block on two rods in front of a Panda with a wrist RGB-D camera.

The arm visits the paper's three views of the block (Table I; planned in rail_block_views.py):
positive isometric, straight, negative isometric, dwelling ``dwell_s`` at each and moving
``move_s`` between them, starting at positive isometric. Every camera frame comes with a part
mask (one id per block, bearing and rod) and the ground truth seed 000 measures against: part
centroids, rail directions and the motion constraint lambda of Eq. 10.

The arm base stands at the world origin (x, y) on the table top, x forward; the first block is
``distance`` in front of it (0.62-0.72 m: nearer, the straight view puts the camera almost
above the base and the Panda cannot fold that far; the paper's Kinova had its block at 0.915 m).
The views look down at the block from ``elevation`` above the horizontal at ``standoff``
metres; the straight view must see all five parts of the first assembly.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Annotated

import numpy as np
import pybullet as p

from manipercept.core.camera import CameraIntrinsics
from manipercept.core.config import PIXEL_COUNT, Range, require_order
from manipercept.core.records import RGBDFrame
from manipercept.core.se3 import invert, make_T, rotation_from_axis_angle
from manipercept.sim.camera import LightingConfig, RGBDCamera, SimCapture
from manipercept.sim.models.articulated import ArticulatedModel, parts_by_link
from manipercept.sim.models.rail_block import RailBlockConfig, rail_block, rail_block_travel
from manipercept.sim.noise import DepthNoiseConfig, ImageNoiseConfig
from manipercept.sim.robot import Arm, ArmConfig
from manipercept.sim.scenarios.background import add_background
from manipercept.sim.scenarios.rail_block_views import VIEW_NAMES, ViewPose, part_pixels, plan_views
from manipercept.sim.world import World

MOVING = "moving"
"""Phase of frames captured while the arm travels between two views."""
PART_NAMES = ("block", "bearing_left", "bearing_right", "rod_left", "rod_right")
"""The labelled parts of one assembly, in the order their ids are given."""


@dataclass(frozen=True)
class RailBlockSceneConfig:
    """Attributes (lengths in metres, angles in degrees; a pair of ``*_min`` / ``*_max`` is a
    range drawn uniformly per episode):

    num_assemblies: block-on-rails assemblies on the table (1 or 2); the views look at the first,
        a second stands beside it, clear of it and of the straight view's line of sight.
    neighbour_gap_max: largest gap between the footprints of the two assemblies (so the views
        catch some of the second).
    num_distractors: primitives (box, cylinder, sphere) on the table near the first assembly,
        clear of the rails and of the line of sight.
    label_distractors: give distractors their shape names as part labels (classes a rail-block
        pipeline does not know); False leaves them out of the part mask.
    distance_min / distance_max: horizontal distance of the first block from the arm base.
    bearing_deg_max: direction of the first block from the base x axis, drawn in +-this.
    rail_yaw_deg_min / rail_yaw_deg_max: rail direction in the table plane from the world x axis
        (the full circle by default; 0 / 0 is the paper's rail along the arm's x axis).
    rod_length_min / rod_length_max, rod_spacing_min / rod_spacing_max: the rods.
    rod_radius_min / rod_radius_max: the rods' radius.
    rod_height_min / rod_height_max: height of the rod axes above the table.
    block_length_min / block_length_max: block length along the rail.
    block_height_min / block_height_max: block height.
    block_margin_min / block_margin_max: how far the block reaches past the bearings across the rail.
    bearing_radius_min / bearing_radius_max: the bearings' radius.
    bearing_overhang_min / bearing_overhang_max: how far each bearing sticks out in front of and
        behind the block (so the bearings show from above, as on the paper's rig).
    travel_fraction_min / travel_fraction_max: |block position| from the rail middle as a
        fraction of its travel, side drawn at random; kept off the middle, where the direction
        from a rod's centroid to its bearing's is undefined.
    standoff_min / standoff_max: camera distance to the block centroid.
    elevation_deg_min / elevation_deg_max: camera elevation above the table plane, seen from the block.
    iso_azimuth_deg_min / iso_azimuth_deg_max: azimuth of the isometric views from the straight one.
    min_straight_pixels: each of the five parts of the first assembly must show at least this
        many pixels in the straight view (else a nearby view is used).
    colour_jitter: each colour channel is drawn within +-this of its base value.
    block_rgb, bearing_rgb, rod_rgb, support_rgb, table_rgb: base colours (RGB in [0, 1]).
    light_jitter: spread of the light direction per episode (0 = fixed).
    brightness_min / brightness_max: light intensity per episode.
    shadows: render shadows (slower).
    camera_hz: frame rate of the wrist camera.
    dwell_s: time the arm holds each view.
    move_s: time of each move between views (minimum-jerk in joint space).
    width / height / fov_y_deg: image size and vertical field of view.
    near_m / far_m: clipping planes of the renderer (depth limits of the sensor are in the
        depth noise config).
    camera_offset_m: the camera sits this far from the gripper axis, beside the hand, across the
        fingers' opening direction (so the fingers stay out of view).
    camera_forward_m: ... and this far along the gripper axis from the flange.
    table_height: table top above the floor; the arm base stands on it.
    table_size: (x, y) extent of the table top.
    table_center_x: x of the table center in the arm base frame.
    background_walls: four walls around the table, each ``background_distance_min`` to
        ``background_distance_max`` metres from its center (never nearer than the table's edge
        plus a shelf), and ``background_shelves`` shelves with boxes against them (see
        ``sim/scenarios/background.py``). Off by default: drawn after everything else, so on
        or off the rest of an episode is the same.
    """

    num_assemblies: Annotated[int, Range(1, 2)] = 1
    neighbour_gap_max: Annotated[float, Range(0.0, 2.0)] = 0.15
    num_distractors: Annotated[int, Range(0, 20)] = 0
    label_distractors: bool = True
    distance_min: Annotated[float, Range(0.1, 2.0)] = 0.62
    distance_max: Annotated[float, Range(0.1, 2.0)] = 0.72
    bearing_deg_max: Annotated[float, Range(0.0, 180.0)] = 12.0
    rail_yaw_deg_min: Annotated[float, Range(-360.0, 360.0)] = -180.0
    rail_yaw_deg_max: Annotated[float, Range(-360.0, 360.0)] = 180.0
    rod_length_min: Annotated[float, Range(0.01, 2.0)] = 0.30
    rod_length_max: Annotated[float, Range(0.01, 2.0)] = 0.42
    rod_spacing_min: Annotated[float, Range(0.005, 1.0)] = 0.08
    rod_spacing_max: Annotated[float, Range(0.005, 1.0)] = 0.12
    rod_radius_min: Annotated[float, Range(0.0005, 0.1)] = 0.004
    rod_radius_max: Annotated[float, Range(0.0005, 0.1)] = 0.006
    rod_height_min: Annotated[float, Range(0.0, 1.0)] = 0.04
    rod_height_max: Annotated[float, Range(0.0, 1.0)] = 0.06
    block_length_min: Annotated[float, Range(0.005, 1.0)] = 0.06
    block_length_max: Annotated[float, Range(0.005, 1.0)] = 0.10
    block_height_min: Annotated[float, Range(0.005, 1.0)] = 0.03
    block_height_max: Annotated[float, Range(0.005, 1.0)] = 0.05
    block_margin_min: Annotated[float, Range(0.0, 0.5)] = 0.005
    block_margin_max: Annotated[float, Range(0.0, 0.5)] = 0.02
    bearing_radius_min: Annotated[float, Range(0.0005, 0.1)] = 0.011
    bearing_radius_max: Annotated[float, Range(0.0005, 0.1)] = 0.015
    bearing_overhang_min: Annotated[float, Range(0.0, 0.5)] = 0.012
    bearing_overhang_max: Annotated[float, Range(0.0, 0.5)] = 0.025
    travel_fraction_min: Annotated[float, Range(0.0, 1.0)] = 0.25
    travel_fraction_max: Annotated[float, Range(0.0, 1.0)] = 0.85
    standoff_min: Annotated[float, Range(0.05, 5.0)] = 0.35
    standoff_max: Annotated[float, Range(0.05, 5.0)] = 0.43
    elevation_deg_min: Annotated[float, Range(0.0, 90.0)] = 35.0
    elevation_deg_max: Annotated[float, Range(0.0, 90.0)] = 50.0
    iso_azimuth_deg_min: Annotated[float, Range(-180.0, 180.0)] = 25.0
    iso_azimuth_deg_max: Annotated[float, Range(-180.0, 180.0)] = 35.0
    min_straight_pixels: Annotated[int, PIXEL_COUNT] = 400
    colour_jitter: Annotated[float, Range(0.0, 1.0)] = 0.08
    block_rgb: Annotated[tuple[float, float, float], Range(0.0, 1.0)] = (0.80, 0.55, 0.30)
    bearing_rgb: Annotated[tuple[float, float, float], Range(0.0, 1.0)] = (0.30, 0.30, 0.34)
    rod_rgb: Annotated[tuple[float, float, float], Range(0.0, 1.0)] = (0.75, 0.75, 0.78)
    support_rgb: Annotated[tuple[float, float, float], Range(0.0, 1.0)] = (0.20, 0.22, 0.45)
    table_rgb: Annotated[tuple[float, float, float], Range(0.0, 1.0)] = (0.55, 0.52, 0.48)
    light_jitter: Annotated[float, Range(0.0, 10.0)] = 0.4
    brightness_min: Annotated[float, Range(0.0, 2.0)] = 0.75
    brightness_max: Annotated[float, Range(0.0, 2.0)] = 1.0
    shadows: bool = False
    camera_hz: Annotated[float, Range(0.1, 1000.0)] = 15.0
    dwell_s: Annotated[float, Range(0.0, 3600.0)] = 4.0
    move_s: Annotated[float, Range(0.01, 3600.0)] = 10.0
    width: Annotated[int, Range(16, 8192)] = 640
    height: Annotated[int, Range(16, 8192)] = 480
    fov_y_deg: Annotated[float, Range(10.0, 170.0)] = 45.0
    near_m: Annotated[float, Range(0.001, 10.0)] = 0.05
    far_m: Annotated[float, Range(0.01, 1000.0)] = 3.0
    camera_offset_m: Annotated[float, Range(-1.0, 1.0)] = 0.06
    camera_forward_m: Annotated[float, Range(-1.0, 1.0)] = 0.07
    table_height: Annotated[float, Range(0.0, 2.0)] = 0.4
    table_size: Annotated[tuple[float, float], Range(0.1, 10.0)] = (1.5, 1.6)
    table_center_x: Annotated[float, Range(-5.0, 5.0)] = 0.4
    background_walls: bool = False
    background_distance_min: Annotated[float, Range(0.1, 20.0)] = 1.0
    background_distance_max: Annotated[float, Range(0.1, 20.0)] = 2.0
    background_shelves: Annotated[int, Range(0, 4)] = 2

    def __post_init__(self) -> None:
        require_order(self, *((f"{name}_min", f"{name}_max") for name in (
            "distance", "rail_yaw_deg", "rod_length", "rod_spacing", "rod_radius", "rod_height", "block_length",
            "block_height", "block_margin", "bearing_radius", "bearing_overhang", "travel_fraction", "standoff",
            "elevation_deg", "iso_azimuth_deg", "brightness", "background_distance")), ("near_m", "far_m"))


# -- records ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ScenePart:
    """One part the scenario gives an id in the part mask.

    Attributes:
        part_id: id in ``part_mask``.
        name: unique name ("a0/block", "a1/rod_left", "distractor_0", ...).
        label: class ("block", "bearing", "rod"; a distractor's shape name).
        assembly: index of the assembly it belongs to, -1 for a distractor.
        body_id, link_index: what PyBullet's segmentation reports for its pixels.
    """

    part_id: int
    name: str
    label: str
    assembly: int
    body_id: int
    link_index: int


@dataclass(frozen=True)
class AssemblyTruth:
    """Ground truth of one block-on-rails assembly.

    Attributes:
        index: assembly index (0 is the one the views look at).
        config: the rig as drawn for the episode.
        rail_direction_world: (3,) unit direction of the prismatic joint (the block's only motion).
        rail_direction_base: (3,) the same in the robot base frame.
        motion_lambda: (6,) diagonal of lambda, Eq. 10 of seed 000, from ``rail_direction_base``:
            (1 - |v1|, 1 - |v2|, 1 - |v3|, 1, 1, 1); 0 = free, 1 = constrained.
        block_position_m: joint position of the block from the rail middle.
        block_ids, bearing_ids, rod_ids: part ids of its parts.
    """

    index: int
    config: RailBlockConfig
    rail_direction_world: np.ndarray
    rail_direction_base: np.ndarray
    motion_lambda: np.ndarray
    block_position_m: float
    block_ids: tuple[int, ...]
    bearing_ids: tuple[int, ...]
    rod_ids: tuple[int, ...]


@dataclass(frozen=True)
class RailBlockRecord:
    """One wrist-camera frame of a rail-block episode with the truth of that instant.

    Attributes:
        frame: the noisy RGB-D frame; ``stamp`` = ``t``, ``name`` = frame counter ("000000"),
            ``T_world_camera`` set.
        capture: the simulator's capture (noise-free depth and colour, body and link masks).
        part_mask: (H, W) int32 part id per pixel, -1 elsewhere (table, supports, arm, ...).
        part_labels: class of every part id (what ``OracleDetector`` takes with ``part_mask``).
        part_names: unique name of every part id.
        phase: the view being held ("pos_iso", "straight", "neg_iso") or "moving".
        view: the view held, or while moving the view the arm is heading to.
        t: time since the episode's first frame, seconds.
        centroids_world: (3,) volumetric centroid of every part id, world frame.
        assemblies: truth of each assembly.
        T_world_base: (4, 4) pose of the robot base.
    """

    frame: RGBDFrame
    capture: SimCapture
    part_mask: np.ndarray
    part_labels: dict[int, str]
    part_names: dict[int, str]
    phase: str
    view: str
    t: float
    centroids_world: dict[int, np.ndarray]
    assemblies: tuple[AssemblyTruth, ...]
    T_world_base: np.ndarray


@dataclass
class RailBlockScene:
    """A built rail-block world: arm, wrist camera, assemblies, distractors and reachable views.

    Attributes:
        world: the world it lives in.
        config: what it was drawn from.
        arm: the Panda; its base is at ``T_world_base``.
        camera: the wrist camera, attached to the flange at ``T_flange_camera``.
        T_world_base: (4, 4) robot base pose.
        T_flange_camera: (4, 4) camera mount.
        models: the assemblies' articulated models.
        rigs: the rig config of each assembly.
        parts: every part with an id, by id.
        views: the three views by name.
        distractors: body ids of the distractor primitives.
        background: body ids of the walls, shelves and their boxes (``background_walls``).
    """

    world: World
    config: RailBlockSceneConfig
    arm: Arm
    camera: RGBDCamera
    T_world_base: np.ndarray
    T_flange_camera: np.ndarray
    models: list[ArticulatedModel]
    rigs: list[RailBlockConfig]
    parts: dict[int, ScenePart]
    views: dict[str, ViewPose] = field(default_factory=dict)
    distractors: list[int] = field(default_factory=list)
    background: list[int] = field(default_factory=list)

    @property
    def part_labels(self) -> dict[int, str]:
        return {part_id: part.label for part_id, part in self.parts.items()}

    def part_mask(self, capture: SimCapture) -> np.ndarray:
        """(H, W) int32 part id per pixel of a capture (-1 where no part shows)."""
        if capture.instance_mask is None or capture.link_mask is None:
            raise ValueError("the capture has no segmentation; capture with segmentation=True")
        mask = np.full(capture.instance_mask.shape, -1, dtype=np.int32)
        for part in self.parts.values():
            mask[(capture.instance_mask == part.body_id) & (capture.link_mask == part.link_index)] = part.part_id
        return mask

    def centroids_world(self) -> dict[int, np.ndarray]:
        """(3,) volumetric centroid of every part id in the world, now."""
        by_model = [model.part_centroids_world(self.world) for model in self.models]
        centroids = {}
        for part in self.parts.values():
            if part.assembly >= 0:
                centroids[part.part_id] = by_model[part.assembly][part.name.split("/", 1)[1]]
            else:
                centroids[part.part_id] = self.world.centroid_world(part.body_id)
        return centroids

    def assembly_truths(self) -> tuple[AssemblyTruth, ...]:
        """Rail direction, lambda and part ids of every assembly, now."""
        R_base_world = invert(self.T_world_base)[:3, :3]
        truths = []
        for index, (model, rig) in enumerate(zip(self.models, self.rigs)):
            direction = model.joint_axis_world(self.world, "slide").direction_world
            direction_base = R_base_world @ direction
            ids = {label: tuple(part.part_id for part in self.parts.values()
                                if part.assembly == index and part.label == label)
                   for label in ("block", "bearing", "rod")}
            truths.append(AssemblyTruth(index, rig, direction, direction_base, motion_lambda(direction_base),
                                        model.joint_position(self.world, "slide"), ids["block"], ids["bearing"],
                                        ids["rod"]))
        return tuple(truths)


def motion_lambda(direction_base: np.ndarray) -> np.ndarray:
    """(6,) diagonal of seed 000's lambda (Eq. 10) for a translation along a unit direction."""
    v = np.asarray(direction_base, dtype=np.float64)
    v = v / np.linalg.norm(v)
    return np.concatenate([1.0 - np.abs(v), np.ones(3)])


# -- building -----------------------------------------------------------------------------------
def build_rail_block_scene(world: World, config: RailBlockSceneConfig,
                           depth_noise: DepthNoiseConfig | None = None,
                           image_noise: ImageNoiseConfig | None = None) -> RailBlockScene:
    """Draws an episode's scene from ``world.rng`` and builds it: table, arm, assemblies,
    distractors, wrist camera, and the three views (reachable; the straight one sees all five
    parts of the first assembly). The arm is left at the positive isometric view.

    Raises:
        ValueError: the config asks for something impossible (no room on the table).
        UnreachableError: no view near one of the drawn views could be reached.
    """
    if config.num_assemblies not in (1, 2):
        raise ValueError(f"num_assemblies must be 1 or 2, got {config.num_assemblies}")
    rng = world.rng
    table_z = config.table_height
    world.add_plane()
    table_center = np.array([config.table_center_x, 0.0])
    half_table = np.asarray(config.table_size, dtype=np.float64) / 2
    table = world.add_box([*half_table, table_z / 2], make_T(None, [*table_center, table_z / 2]), mass=0.0,
                          color=(*_jitter(rng, config.table_rgb, config.colour_jitter), 1.0), label="table")
    del world.objects[table]  # scenery, not a part
    T_world_base = make_T(None, [0.0, 0.0, table_z])
    arm = Arm(world, ArmConfig(settle_s=0.0), T_world_base)  # no settling: moves take exactly move_s

    rigs = _draw_rigs(rng, config, table_center, half_table, table_z)
    models = [rail_block(world, rig, name=f"rail_block_{index}") for index, rig in enumerate(rigs)]
    parts: dict[int, ScenePart] = {}
    for index, model in enumerate(models):
        link_of = {part.name: link for link, part in parts_by_link(model).items()}
        for name in PART_NAMES:
            part_id = len(parts)
            parts[part_id] = ScenePart(part_id, f"a{index}/{name}", name.split("_")[0], index, model.body_id,
                                       link_of[name])
    distractors = _add_distractors(world, rng, config, rigs, table_center, half_table, table_z)
    if config.label_distractors:
        for body in distractors:
            part_id = len(parts)
            parts[part_id] = ScenePart(part_id, world.objects[body].name, world.objects[body].label, -1, body, -1)

    intrinsics = CameraIntrinsics.from_fov(config.width, config.height, np.radians(config.fov_y_deg))
    camera = RGBDCamera(intrinsics, np.eye(4), near=config.near_m, far=config.far_m, noise=depth_noise,
                        image_noise=image_noise, lighting=_draw_lighting(rng, config))
    T_flange_camera = _camera_mount(arm, config)
    camera.attach(arm.body_id, arm.flange_link, T_flange_camera)
    scene = RailBlockScene(world, config, arm, camera, T_world_base, T_flange_camera, models, rigs, parts,
                           distractors=distractors)
    scene.views = _plan_views(scene, rng)
    arm.reset_joints(scene.views[VIEW_NAMES[0]].q)
    if config.background_walls:  # last, from the same rng: the scene before it is unchanged
        scene.background = add_background(world, rng, table_center, half_table, config.background_distance_min,
                                          config.background_distance_max, config.background_shelves)
    return scene


def _jitter(rng: np.random.Generator, rgb: tuple[float, ...], spread: float) -> tuple[float, float, float]:
    r, g, b = (float(c) for c in np.clip(np.asarray(rgb[:3]) + rng.uniform(-spread, spread, 3), 0.0, 1.0))
    return r, g, b


def _draw_lighting(rng: np.random.Generator, config: RailBlockSceneConfig) -> LightingConfig:
    default = LightingConfig()
    direction = np.asarray(default.direction) + rng.normal(0.0, config.light_jitter, 3) * [1, 1, 0.3]
    direction[2] = abs(direction[2]) + 0.3  # always from above the table
    level = float(rng.uniform(config.brightness_min, config.brightness_max))
    return LightingConfig(direction=(float(direction[0]), float(direction[1]), float(direction[2])),
                          color=(level, level, level),
                          shadows=config.shadows)


def _camera_mount(arm: Arm, config: RailBlockSceneConfig) -> np.ndarray:
    """T_flange_camera: beside the hand, looking along the gripper axis.

    The camera's image y axis points from the camera to the gripper axis and its x axis along
    the fingers' opening direction, so the fingers are below the image, out of the (narrower)
    vertical field of view.
    """
    # The grasp frame carries the hand's orientation (the Panda's is turned -45 deg on the flange).
    R_flange_hand = arm.T_flange_link(arm.model.grasp_link)[:3, :3] if arm.model.grasp_link else np.eye(3)
    x_hand, y_hand, z_hand = R_flange_hand.T
    R_flange_camera = np.column_stack([-y_hand, x_hand, z_hand])
    return make_T(R_flange_camera, -config.camera_offset_m * x_hand + config.camera_forward_m * z_hand)


# -- layout ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Footprint:
    """A rectangle on the table: center (2,), yaw, half extents (2,)."""

    center: np.ndarray
    yaw: float
    half: np.ndarray

    def corners(self) -> np.ndarray:
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        R = np.array([[c, -s], [s, c]])
        signs = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]], dtype=np.float64)
        return self.center + (signs * self.half) @ R.T

    def distance_to_point(self, point: np.ndarray) -> float:
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        local = np.array([[c, s], [-s, c]]) @ (np.asarray(point, dtype=np.float64) - self.center)
        return float(np.linalg.norm(np.maximum(np.abs(local) - self.half, 0.0)))

    def overlaps(self, other: _Footprint, clearance: float = 0.0) -> bool:
        """Separating-axis test of the two rectangles grown by ``clearance`` / 2 each."""
        grown = [_Footprint(f.center, f.yaw, f.half + clearance / 2) for f in (self, other)]
        corners = [f.corners() for f in grown]
        for f in grown:
            for axis in (np.array([np.cos(f.yaw), np.sin(f.yaw)]), np.array([-np.sin(f.yaw), np.cos(f.yaw)])):
                a, b = corners[0] @ axis, corners[1] @ axis
                if a.max() < b.min() or b.max() < a.min():
                    return False
        return True

    def inside(self, center: np.ndarray, half: np.ndarray, margin: float) -> bool:
        return bool(np.all(np.abs(self.corners() - center) <= half - margin))


def _rig_footprint(rig: RailBlockConfig) -> _Footprint:
    width = rig.rod_spacing + 2 * rig.bearing_radius + 0.02  # the supports are the widest part
    width = max(width, rig.block_size[1])
    return _Footprint(np.asarray(rig.position[:2]), rig.rail_yaw_rad, np.array([rig.rod_length / 2, width / 2]))


def _sight_corridor(block_xy: np.ndarray, width: float = 0.24) -> _Footprint:
    """The strip between the arm base and the first block, where the straight view looks."""
    return _Footprint(block_xy / 2, float(np.arctan2(block_xy[1], block_xy[0])),
                      np.array([np.linalg.norm(block_xy) / 2, width / 2]))


def _draw_rig(rng: np.random.Generator, config: RailBlockSceneConfig, block_xy: np.ndarray | None,
              table_z: float) -> RailBlockConfig:
    """One rig with drawn sizes, colours and yaw; centered so the block is at ``block_xy``
    (or at the table origin when None, for the caller to move)."""
    c = config
    rod_length = rng.uniform(c.rod_length_min, c.rod_length_max)
    rod_spacing = rng.uniform(c.rod_spacing_min, c.rod_spacing_max)
    rod_radius = rng.uniform(c.rod_radius_min, c.rod_radius_max)
    bearing_radius = max(rng.uniform(c.bearing_radius_min, c.bearing_radius_max), rod_radius + 0.003)
    rod_height = max(rng.uniform(c.rod_height_min, c.rod_height_max), bearing_radius + 0.01)
    block_length = rng.uniform(c.block_length_min, c.block_length_max)
    block_width = rod_spacing + 2 * bearing_radius + 2 * rng.uniform(c.block_margin_min, c.block_margin_max)
    block_height = rng.uniform(c.block_height_min, c.block_height_max)
    bearing_length = block_length + 2 * rng.uniform(c.bearing_overhang_min, c.bearing_overhang_max)
    yaw = float(np.radians(rng.uniform(c.rail_yaw_deg_min, c.rail_yaw_deg_max)))
    rig = RailBlockConfig(rod_length=rod_length, rod_spacing=rod_spacing, rod_radius=rod_radius,
                          rod_height=rod_height, block_size=(block_length, block_width, block_height),
                          bearing_radius=bearing_radius, bearing_length=bearing_length, rail_yaw_rad=yaw,
                          block_rgba=(*_jitter(rng, c.block_rgb, c.colour_jitter), 1.0),
                          bearing_rgba=(*_jitter(rng, c.bearing_rgb, c.colour_jitter), 1.0),
                          rod_rgba=(*_jitter(rng, c.rod_rgb, c.colour_jitter), 1.0),
                          support_rgba=(*_jitter(rng, c.support_rgb, c.colour_jitter), 1.0))
    travel = rail_block_travel(rig)
    if travel <= 0:
        raise ValueError(f"rods of {rod_length:.3f} m leave the block no travel; lengthen the rods or shorten "
                         "block and bearings")
    block_position = float(rng.choice([-1.0, 1.0]) * rng.uniform(c.travel_fraction_min, c.travel_fraction_max)
                           * travel)
    direction = np.array([np.cos(yaw), np.sin(yaw)])
    block_xy = np.zeros(2) if block_xy is None else block_xy
    center = block_xy - block_position * direction
    return dataclasses.replace(rig, position=(float(center[0]), float(center[1]), table_z),
                               block_position=block_position)


def _draw_rigs(rng: np.random.Generator, config: RailBlockSceneConfig, table_center: np.ndarray,
               half_table: np.ndarray, table_z: float, tries: int = 200) -> list[RailBlockConfig]:
    """The first rig in front of the arm, a second (if asked for) elsewhere on the table."""
    base_clearance, table_margin, rig_clearance = 0.20, 0.03, 0.05
    first = None
    for _ in range(tries):
        distance = rng.uniform(config.distance_min, config.distance_max)
        bearing = np.radians(rng.uniform(-config.bearing_deg_max, config.bearing_deg_max))
        rig = _draw_rig(rng, config, distance * np.array([np.cos(bearing), np.sin(bearing)]), table_z)
        footprint = _rig_footprint(rig)
        if footprint.distance_to_point(np.zeros(2)) > base_clearance and \
                footprint.inside(table_center, half_table, table_margin):
            first = rig
            break
    if first is None:
        raise ValueError("no room for the rail in front of the arm; check the distance and table settings")
    rigs = [first]
    if config.num_assemblies == 2:
        keep_out = [_rig_footprint(first), _sight_corridor(np.asarray(first.position[:2])
                                                           + first.block_position * np.array(
                                                               [np.cos(first.rail_yaw_rad),
                                                                np.sin(first.rail_yaw_rad)]))]
        for _ in range(tries):
            rig = _draw_rig(rng, config, None, table_z)
            # Near the first, so that the views catch some of it.
            angle, distance = rng.uniform(-np.pi, np.pi), rng.uniform(0.2, 0.7)
            center = np.asarray(first.position[:2]) + distance * np.array([np.cos(angle), np.sin(angle)])
            rig = dataclasses.replace(rig, position=(float(center[0]), float(center[1]), table_z))
            footprint = _rig_footprint(rig)
            if (footprint.inside(table_center, half_table, table_margin)
                    and footprint.distance_to_point(np.zeros(2)) > base_clearance
                    and footprint.overlaps(keep_out[0], config.neighbour_gap_max)
                    and not any(footprint.overlaps(other, rig_clearance) for other in keep_out)):
                rigs.append(rig)
                break
        else:
            raise ValueError("no room for a second assembly on the table; enlarge table_size")
    return rigs


_DISTRACTOR_SHAPES = ("box", "cylinder", "sphere")


def _add_distractors(world: World, rng: np.random.Generator, config: RailBlockSceneConfig,
                     rigs: list[RailBlockConfig], table_center: np.ndarray, half_table: np.ndarray,
                     table_z: float, tries: int = 100) -> list[int]:
    """Static primitives near the first assembly, clear of every rig and of the line of sight."""
    first = rigs[0]
    block_xy = np.asarray(first.position[:2]) + first.block_position * np.array(
        [np.cos(first.rail_yaw_rad), np.sin(first.rail_yaw_rad)])
    keep_out = [_rig_footprint(rig) for rig in rigs] + [_sight_corridor(block_xy)]
    reach = float(np.linalg.norm(_rig_footprint(first).half)) + 0.2
    placed: list[tuple[np.ndarray, float]] = []
    bodies = []
    for index in range(config.num_distractors):
        shape = _DISTRACTOR_SHAPES[int(rng.integers(len(_DISTRACTOR_SHAPES)))]
        dims = rng.uniform(0.03, 0.07, 3)
        radius = float(np.linalg.norm(dims[:2])) / 2
        for _ in range(tries):
            angle, distance = rng.uniform(-np.pi, np.pi), rng.uniform(0.1, reach)
            xy = block_xy + distance * np.array([np.cos(angle), np.sin(angle)])
            clear = all(f.distance_to_point(xy) > radius + 0.03 for f in keep_out) and \
                all(np.linalg.norm(xy - other) > radius + r + 0.02 for other, r in placed) and \
                bool(np.all(np.abs(xy - table_center) < half_table - radius))
            if clear:
                break
        else:
            continue  # no room for this one; the episode goes on with fewer
        placed.append((xy, radius))
        color = (*rng.uniform(0.15, 0.95, 3), 1.0)
        R = rotation_from_axis_angle([0.0, 0.0, 1.0], rng.uniform(-np.pi, np.pi))
        name = f"distractor_{index}"
        # Static (mass 0): nothing in this scene pushes them, and frames are rendered by replay.
        if shape == "box":
            bodies.append(world.add_box(dims / 2, make_T(R, [*xy, table_z + dims[2] / 2]), mass=0.0, color=color,
                                        label="box", name=name))
        elif shape == "cylinder":
            bodies.append(world.add_cylinder(dims[0] / 2, dims[2], make_T(R, [*xy, table_z + dims[2] / 2]), mass=0.0,
                                             color=color, label="cylinder", name=name))
        else:
            bodies.append(world.add_sphere(dims[0] / 2, make_T(R, [*xy, table_z + dims[0] / 2]), mass=0.0,
                                           color=color, label="sphere", name=name))
    return bodies


# -- views ----------------------------------------------------------------------------------------
def _plan_views(scene: RailBlockScene, rng: np.random.Generator) -> dict[str, ViewPose]:
    """Draws the episode's views and finds reachable ones near them; the straight one must show
    every part of the first assembly."""
    config = scene.config
    standoff = rng.uniform(config.standoff_min, config.standoff_max)
    elevation = np.radians(rng.uniform(config.elevation_deg_min, config.elevation_deg_max))
    azimuth = np.radians(rng.uniform(config.iso_azimuth_deg_min, config.iso_azimuth_deg_max))

    def sees_all_parts(name: str, q: np.ndarray) -> bool:
        if name != "straight":
            return True
        pixels = part_pixels(scene.world, scene.arm, scene.camera, q, scene.part_mask, len(PART_NAMES))
        return bool(np.all(pixels >= config.min_straight_pixels))

    target = scene.centroids_world()[0]  # part 0 is the first block
    return plan_views(scene.arm, scene.T_world_base, scene.T_flange_camera, target, standoff, elevation, azimuth,
                      sees_all_parts)


# -- episode --------------------------------------------------------------------------------------
def episode_schedule(config: RailBlockSceneConfig) -> list[tuple[str, str, float]]:
    """(phase, view, duration_s) of each segment: dwell, move, dwell, move, dwell."""
    schedule = []
    for index, view in enumerate(VIEW_NAMES):
        if index > 0:
            schedule.append((MOVING, view, config.move_s))
        schedule.append((view, view, config.dwell_s))
    return schedule


def frames_per_segment(duration_s: float, camera_hz: float, time_step: float = 1.0 / 240.0) -> int:
    """Frames a segment of ``duration_s`` yields at ``camera_hz``: the arm's ticks over
    [start, end), the first at the start, each at the first physics step not half a step
    before its time."""
    steps = int(round(duration_s / time_step))
    steps_per_frame = 1.0 / (camera_hz * time_step)
    if steps == 0:
        return 0
    return min(steps, int(np.floor((steps - 0.5) / steps_per_frame)) + 1)  # at most one tick a step


def run_episode(scene: RailBlockScene, sensor_rng: np.random.Generator) -> Iterator[RailBlockRecord]:
    """Drives the arm through the views and yields a record per camera frame.

    The arm runs each segment (``Arm.move_joints`` to the view's planned joint angles, a
    minimum-jerk path as ``Arm.move_to`` takes but without solving the IK again, so the arm
    arrives in the configuration the straight view was checked in; ``Arm.dwell``) with a
    callback at ``camera_hz`` that notes the joint angles at every tick; the segment's frames
    are then rendered from those angles. Only the arm moves in this scene (distractors are
    static, the blocks are held by their joint friction; checked per segment), so the images
    and the truth are those of the tick, and a generator can yield them without holding a
    whole segment's images in memory.

    Raises:
        RuntimeError: a part moved during a segment (its replayed frames would be wrong).
    """
    world, arm, config = scene.world, scene.arm, scene.config
    client = world.client
    t0 = world.time
    counter = 0
    for phase, view, duration in episode_schedule(config):
        ticks: list[tuple[float, np.ndarray]] = []

        def note(t: float, ticks: list[tuple[float, np.ndarray]] = ticks) -> None:
            ticks.append((t, arm.joint_positions()))

        before = scene.centroids_world()
        if phase == MOVING:
            arm.move_joints(world, scene.views[view].q, duration, callback=note, callback_hz=config.camera_hz)
        else:
            arm.dwell(world, duration, callback=note, callback_hz=config.camera_hz)
        moved = max((np.linalg.norm(c - before[i]) for i, c in scene.centroids_world().items()), default=0.0)
        if moved > 1e-5:
            raise RuntimeError(f"a part moved {moved:.2g} m during a {phase} segment; frames are rendered by "
                               "replaying the arm alone")
        end_state = p.getJointStates(arm.body_id, arm.arm_joints, physicsClientId=client)
        for t, q in ticks:
            _set_arm_angles(arm, client, q)
            capture = scene.camera.capture(world, sensor_rng, segmentation=True)
            t_episode = round(t - t0, 6)  # world time is a running sum of steps
            frame = dataclasses.replace(capture.frame, stamp=t_episode, name=f"{counter:06d}")
            capture = dataclasses.replace(capture, frame=frame)
            yield RailBlockRecord(frame, capture, scene.part_mask(capture), scene.part_labels,
                                  {i: part.name for i, part in scene.parts.items()}, phase, view, t_episode,
                                  scene.centroids_world(), scene.assembly_truths(), scene.T_world_base.copy())
            counter += 1
        # Back to the state the segment ended in (positions and velocities; motor targets untouched).
        for joint, state in zip(arm.arm_joints, end_state):
            p.resetJointState(arm.body_id, joint, state[0], state[1], physicsClientId=client)


def _set_arm_angles(arm: Arm, client: int, q: np.ndarray) -> None:
    # resetJointState leaves the motor targets alone, unlike Arm.reset_joints.
    for joint, value in zip(arm.arm_joints, q):
        p.resetJointState(arm.body_id, joint, float(value), 0.0, physicsClientId=client)


def simulate_rail_block(config: RailBlockSceneConfig | None = None, depth_noise: DepthNoiseConfig | None = None,
                        image_noise: ImageNoiseConfig | None = None, seed: int = 0) -> Iterator[RailBlockRecord]:
    """Yields every wrist-camera frame of one rail-block episode (see :class:`RailBlockRecord`).

    A seed reproduces the episode: the scene is drawn from ``World(seed).rng``, sensor noise
    from the first child of ``SeedSequence(seed).spawn(2)`` (the second is left to the
    detector). The world closes when the generator finishes or is closed.

    Args:
        config: scene, schedule and camera settings.
        depth_noise: depth noise of the wrist camera (None = perfect depth).
        image_noise: colour noise (None = perfect colour).
        seed: episode seed.
    """
    config = config or RailBlockSceneConfig()
    sensor_rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(2)[0])
    with World(seed) as world:
        scene = build_rail_block_scene(world, config, depth_noise, image_noise)
        yield from run_episode(scene, sensor_rng)
