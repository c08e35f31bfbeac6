"""Kitchen-fronts scene (seed 002): a row of kitchen units with drawers, doors and optional
flaps, their handles, walls, a counter with clutter, optional PartNet-Mobility models, and a
Kinect-like RGB-D camera in front (see ``docs/kitchen-fronts.md``).

World layout: the base units' fronts lie in the plane x = 0 facing +x, the row runs along y
centred on y = 0, the back wall behind them; the floor in front (x > 0) is free for a robot.
Everything is drawn from the generator passed in; :func:`simulate_kitchen` derives them from
one seed. Truth (:class:`FrontTruth`) is read from the link poses whenever asked, so it follows
a front a robot has opened.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Annotated, Literal

import cv2
import numpy as np
import pybullet as p

from manipercept.core.camera import CameraIntrinsics
from manipercept.core.config import ConfigRule, Range, require_order
from manipercept.core.records import RGBDFrame
from manipercept.core.se3 import apply, invert, look_at, make_T, rotation_from_axis_angle
from manipercept.sim.camera import LightingConfig, RGBDCamera, link_frame_pose
from manipercept.sim.models.articulated import ArticulatedModel
from manipercept.sim.models.kitchen import (
    FrontSpec,
    HandleSpec,
    UnitSpec,
    grip_center_in_joint,
    joint_frame,
    kitchen_unit,
    panel_corners_in_joint,
)
from manipercept.sim.models.partnet import load_partnet
from manipercept.sim.noise import DepthNoiseConfig, ImageNoiseConfig
from manipercept.sim.textures import apply_texture, texture_image
from manipercept.sim.world import World

# Kinect v1 colour camera (OpenNI defaults): f = 525 px, principal point at the image center.
KINECT_K = np.array([[525.0, 0.0, 319.5], [0.0, 525.0, 239.5], [0.0, 0.0, 1.0]])
FRONT_LABELS = {"prismatic": "front_translational", "revolute": "front_rotational"}
HANDLE_LABEL = "handle"
WALL_HEIGHT = 2.6
_FRONT_PALETTE = ((0.93, 0.93, 0.9), (0.75, 0.76, 0.78), (0.35, 0.36, 0.4), (0.62, 0.45, 0.3),
                  (0.78, 0.62, 0.42), (0.45, 0.55, 0.5), (0.55, 0.2, 0.18), (0.25, 0.3, 0.45))


@dataclass(frozen=True)
class KitchenSceneConfig:
    """Attributes:
    units_min / units_max: base units side by side, drawn uniformly.
    unit_width_min / unit_width_max: width of each unit, metres.
    base_height_min / base_height_max: carcass height of the base units (one per kitchen).
    base_depth_min / base_depth_max: carcass depth of the base units.
    wall_unit_probability: chance of a wall unit above each base unit (stacked units).
    wall_unit_height_min / wall_unit_height_max: carcass height of the wall units.
    wall_unit_depth: carcass depth of the wall units.
    wall_unit_gap: vertical distance from the counter top to the wall units' underside.
    counter_thickness: of the counter top over the base units (overhangs the fronts by 2 cm).
    front_gap_min / front_gap_max: gap between neighbouring fronts, drawn per kitchen.
    front_thickness: of the fronts and the carcass panels.
    drawers_min / drawers_max: drawers in a unit whose layout is a drawer stack.
    flaps: allow horizontal flaps (revolute, hinge at the bottom or top) on wall units; the
        paper skipped them, so they are off by default.
    flap_probability: chance a wall unit is a flap (only with ``flaps``).
    handle_weights: relative chance of a (bar, knob, recess) handle.
    mixed_handles: draw the handle kind per front (else once per kitchen, as real kitchens are).
    hinge_side_handle_probability: chance a door's or flap's handle sits near its hinge side
        (the paper's failure case) instead of the opposite edge.
    textured_probability: chance the fronts carry a generated texture (else flat colour).
    drawer_travel_fraction: drawer joint range as a fraction of the carcass depth.
    door_max_angle_deg: upper limit of the door joints.
    flap_max_angle_deg: upper limit of the flap joints.
    joint_friction: resisting force (N) or torque (N m) of every front's joint.
    joint_damping: joint damping of every front (N s/m or N m s/rad).
    walls: back wall and two side walls (else only the floor).
    side_wall_distance_min / side_wall_distance_max: horizontal distance of each side wall from
        the row's ends.
    clutter_min / clutter_max: boxes and cylinders standing on the counter.
    standoff_min / standoff_max: camera distance from its look-at point on the fronts.
    yaw_deg_max: largest horizontal angle of the camera from the fronts' normal, either side.
    pitch_deg_min / pitch_deg_max: camera looking down by this angle (negative: up).
    camera_height_min / camera_height_max: camera height is kept within these.
    views: frames per episode.
    camera_moves: each further view draws a new camera pose (else all views share the first).
    width / height: image size; K is the Kinect v1's, scaled to it.
    near / far: depth range, metres (Kinect-like: nothing nearer than 0.4 m).
    light_jitter: random spread of the light direction per episode.
    brightness_min / brightness_max: range of the light's intensity per episode.
    depth_noise / image_noise: sensor noise (``enabled=False`` for perfect images).
    min_visible_pixels / min_visible_fraction: a front is in ``visible_fronts`` when at least
        this many of its pixels show and at least this fraction of the area it would cover
        unoccluded and uncropped (the convex hull of its projected corners), so a front cut
        off by the image border or hidden behind another does not count; nor does one whose
        handle's grasp point is outside the image.
    extra_models: folders in the PartNet-Mobility layout (``mobility.urdf`` + OBJ meshes),
        each stood on the floor at the end of the row, facing +x.
    extra_model_scale: global scale of the extra models (they are size-normalised) ...
    extra_model_height: ... or, when > 0, the height in metres each is scaled to instead.
    extra_model_yaw_deg: rotation about z applied to each extra model before it is placed.
    """

    units_min: Annotated[int, Range(1, 8)] = 2
    units_max: Annotated[int, Range(1, 8)] = 3
    unit_width_min: Annotated[float, Range(0.2, 2.0)] = 0.4
    unit_width_max: Annotated[float, Range(0.2, 2.0)] = 0.9
    base_height_min: Annotated[float, Range(0.3, 1.5)] = 0.72
    base_height_max: Annotated[float, Range(0.3, 1.5)] = 0.88
    base_depth_min: Annotated[float, Range(0.2, 1.0)] = 0.5
    base_depth_max: Annotated[float, Range(0.2, 1.0)] = 0.6
    wall_unit_probability: Annotated[float, Range(0.0, 1.0)] = 0.5
    wall_unit_height_min: Annotated[float, Range(0.2, 1.2)] = 0.5
    wall_unit_height_max: Annotated[float, Range(0.2, 1.2)] = 0.75
    wall_unit_depth: Annotated[float, Range(0.1, 0.6)] = 0.33
    wall_unit_gap: Annotated[float, Range(0.2, 1.2)] = 0.55
    counter_thickness: Annotated[float, Range(0.005, 0.1)] = 0.035
    front_gap_min: Annotated[float, Range(0.0005, 0.02)] = 0.002
    front_gap_max: Annotated[float, Range(0.0005, 0.02)] = 0.004
    front_thickness: Annotated[float, Range(0.005, 0.05)] = 0.018
    drawers_min: Annotated[int, Range(1, 6)] = 2
    drawers_max: Annotated[int, Range(1, 6)] = 4
    flaps: bool = False
    flap_probability: Annotated[float, Range(0.0, 1.0)] = 0.4
    handle_weights: Annotated[tuple[float, float, float], Range(0.0, 100.0)] = (0.6, 0.25, 0.15)
    mixed_handles: bool = False
    hinge_side_handle_probability: Annotated[float, Range(0.0, 1.0)] = 0.1
    textured_probability: Annotated[float, Range(0.0, 1.0)] = 0.5
    drawer_travel_fraction: Annotated[float, Range(0.05, 1.0)] = 0.75
    door_max_angle_deg: Annotated[float, Range(1.0, 180.0)] = 110.0
    flap_max_angle_deg: Annotated[float, Range(1.0, 180.0)] = 85.0
    joint_friction: Annotated[float, Range(0.0, 1000.0)] = 1.0
    joint_damping: Annotated[float, Range(0.0, 1000.0)] = 0.5
    walls: bool = True
    side_wall_distance_min: Annotated[float, Range(0.0, 10.0)] = 0.3
    side_wall_distance_max: Annotated[float, Range(0.0, 10.0)] = 1.5
    clutter_min: Annotated[int, Range(0, 30)] = 0
    clutter_max: Annotated[int, Range(0, 30)] = 5
    standoff_min: Annotated[float, Range(0.3, 6.0)] = 0.8
    standoff_max: Annotated[float, Range(0.3, 6.0)] = 2.0
    yaw_deg_max: Annotated[float, Range(0.0, 80.0)] = 35.0
    pitch_deg_min: Annotated[float, Range(-60.0, 80.0)] = -10.0
    pitch_deg_max: Annotated[float, Range(-60.0, 80.0)] = 35.0
    camera_height_min: Annotated[float, Range(0.05, 3.0)] = 0.4
    camera_height_max: Annotated[float, Range(0.05, 3.0)] = 2.0
    views: Annotated[int, Range(1, 64)] = 1
    camera_moves: bool = True
    width: Annotated[int, Range(16, 4096)] = 640
    height: Annotated[int, Range(16, 4096)] = 480
    near: Annotated[float, Range(0.01, 10.0)] = 0.4
    far: Annotated[float, Range(0.1, 50.0)] = 6.0
    light_jitter: Annotated[float, Range(0.0, 10.0)] = 0.5
    brightness_min: Annotated[float, Range(0.0, 2.0)] = 0.75
    brightness_max: Annotated[float, Range(0.0, 2.0)] = 1.0
    depth_noise: DepthNoiseConfig = field(default_factory=DepthNoiseConfig)
    image_noise: ImageNoiseConfig = field(default_factory=ImageNoiseConfig)
    min_visible_pixels: Annotated[int, Range(1, 10**7)] = 200
    min_visible_fraction: Annotated[float, Range(0.0, 1.0)] = 0.5
    extra_models: tuple[str, ...] = ()
    extra_model_scale: Annotated[float, Range(0.001, 100.0)] = 1.0
    extra_model_height: Annotated[float, Range(0.0, 5.0)] = 0.0
    extra_model_yaw_deg: Annotated[float, Range(-360.0, 360.0)] = 0.0

    def __post_init__(self) -> None:
        require_order(self, ("units_min", "units_max"), ("unit_width_min", "unit_width_max"),
                      ("base_height_min", "base_height_max"), ("base_depth_min", "base_depth_max"),
                      ("wall_unit_height_min", "wall_unit_height_max"), ("front_gap_min", "front_gap_max"),
                      ("drawers_min", "drawers_max"), ("side_wall_distance_min", "side_wall_distance_max"),
                      ("clutter_min", "clutter_max"), ("standoff_min", "standoff_max"),
                      ("pitch_deg_min", "pitch_deg_max"), ("camera_height_min", "camera_height_max"),
                      ("brightness_min", "brightness_max"), ("near", "far"))
        if sum(self.handle_weights) <= 0:
            raise ConfigRule(("handle_weights",), f"handle_weights {self.handle_weights} must not all be 0")


@dataclass(frozen=True)
class FrontTruth:
    """Ground truth of one front at the moment it was read.

    Attributes:
        name: the front's name (unique in the scene).
        body_id: PyBullet body it belongs to.
        joint_index: PyBullet index of its joint (also the front's link index).
        joint_name: the joint's name.
        kind: "prismatic" or "revolute".
        axis_point_world: (3,) a point on the joint axis (the joint frame origin: for a door on
            the hinge line at the front's outer face; for a drawer the outer face center).
        axis_direction_world: (3,) unit axis; a positive joint motion opens the front (moves
            out along it, or turns right-handed about it).
        limits: (lower, upper) joint limits; lower is closed. In the front's joint coordinate
            (what ``joint_position`` / ``set_joint`` use): PyBullet's joint position, negated for
            a PartNet joint whose URDF upper limit is its closed state.
        front_center_world: (3,) center of the front's outer face.
        front_normal_world: (3,) unit outward normal of the front (toward the room).
        front_size: (width, height) of the front in its plane (height along the world's up).
        handle_center_world: (3,) where a hand grasps: bar axis midpoint, knob center, slot
            center; for a model without a handle part see ``docs/kitchen-fronts.md``.
        handle_kind: "bar", "knob", "recess", "mesh" (a PartNet handle part) or "none".
        hinge_side: edge of the rotation axis seen from the front ("left", "right", "bottom",
            "top"), None for a drawer.
        front_label: "front_translational" or "front_rotational".
        front_link_index: link index of the front (for masks).
        handle_link_index: link index of its handle, None when it has none.
        front_instance_id: id of the front in every view's ``instance_mask``.
        handle_instance_id: id of its handle there, None when it has none.
        source: "generated" or the PartNet-Mobility folder it came from.
    """

    name: str
    body_id: int
    joint_index: int
    joint_name: str
    kind: Literal["prismatic", "revolute"]
    axis_point_world: np.ndarray
    axis_direction_world: np.ndarray
    limits: tuple[float, float]
    front_center_world: np.ndarray
    front_normal_world: np.ndarray
    front_size: tuple[float, float]
    handle_center_world: np.ndarray
    handle_kind: str
    hinge_side: Literal["left", "right", "bottom", "top"] | None
    front_label: str
    front_link_index: int
    handle_link_index: int | None
    front_instance_id: int
    handle_instance_id: int | None
    source: str


@dataclass(frozen=True)
class _FrontModel:
    """What truth is computed from: a front's geometry in its link (= joint) frame."""

    name: str
    body_id: int
    joint_index: int
    joint_name: str
    kind: Literal["prismatic", "revolute"]
    limits: tuple[float, float]
    axis_link: np.ndarray
    normal_link: np.ndarray
    front_points_link: np.ndarray
    handle_link: np.ndarray
    handle_kind: str
    handle_link_index: int | None
    front_instance_id: int
    handle_instance_id: int | None
    source: str
    joint_sign: float = 1.0  # front joint coordinate = joint_sign * PyBullet's joint position
    handle_box_link: np.ndarray | None = None  # (2, 3) low, high of a visual-only handle (PartNet)


@dataclass
class KitchenScene:
    """A built kitchen.

    Attributes:
        fronts: every front's truth as built (all closed).
        units: the generated units (their joints by name, part specs).
        unit_specs: what they were generated from.
        extra_bodies: body ids of the PartNet-Mobility models.
        scenery: walls, counter and clutter (static, unlabelled).
        lighting: the episode's light.
        room_y: (min, max) world y between the side walls (infinite without walls); cameras
            stay 10 cm inside.
    """

    fronts: list[FrontTruth]
    units: list[ArticulatedModel]
    unit_specs: list[UnitSpec]
    extra_bodies: list[int]
    scenery: list[int]
    lighting: LightingConfig
    room_y: tuple[float, float] = (-np.inf, np.inf)
    _models: dict[str, _FrontModel] = field(default_factory=dict, repr=False)

    def joint_position(self, world: World, front: FrontTruth | str) -> float:
        """The front's joint position now (metres or radians)."""
        model = self._models[_name(front)]
        return model.joint_sign * float(p.getJointState(model.body_id, model.joint_index,
                                                        physicsClientId=world.client)[0])

    def set_joint(self, world: World, front: FrontTruth | str, position: float) -> None:
        """Teleports the front's joint to ``position`` at rest (clipped to its limits)."""
        model = self._models[_name(front)]
        position = model.joint_sign * float(np.clip(position, *model.limits))
        p.resetJointState(model.body_id, model.joint_index, position, 0.0, physicsClientId=world.client)

    def truth(self, world: World) -> list[FrontTruth]:
        """Every front's truth now (after a robot moved some)."""
        return [_truth_now(world, model) for model in self._models.values()]

    def distance_to_handle(self, world: World, front: FrontTruth | str, point: np.ndarray) -> float:
        """Metres from ``point`` (world) to the front's handle now: to its link's bounding box
        (a bar is grasped anywhere along it), or without a handle link to the grasp point."""
        model = self._models[_name(front)]
        point = np.asarray(point, dtype=np.float64)
        T_world_link = link_frame_pose(world, model.body_id, model.joint_index)
        if model.handle_box_link is not None:  # PartNet handles are visuals: no collision AABB
            local = apply(invert(T_world_link), point[None])[0]
            return float(np.linalg.norm(local - np.clip(local, *model.handle_box_link)))
        if model.handle_link_index is None:
            return float(np.linalg.norm(point - apply(T_world_link, model.handle_link[None])[0]))
        low, high = p.getAABB(model.body_id, model.handle_link_index, physicsClientId=world.client)
        return float(np.linalg.norm(point - np.clip(point, low, high)))


@dataclass(frozen=True)
class KitchenView:
    """One rendered view with its truth.

    Attributes:
        frame: noisy colour + depth, Kinect K, ``T_world_camera`` set.
        depth_true: (H, W) float32 noise-free depth.
        instance_mask: (H, W) int32: each front's and each handle's instance id, -1 elsewhere
            (what ``detect/oracle.py`` ``fixed_truth`` takes).
        labels: instance id -> "front_translational", "front_rotational" or "handle", for every
            front and handle of the scene.
        front_of_handle: handle instance id -> its front's instance id.
        visible_fronts: names of the fronts in view: enough of it shows (see
            ``min_visible_pixels``) and its handle's grasp point lies inside the image.
        fronts: every front's truth at the time of the view.
    """

    frame: RGBDFrame
    depth_true: np.ndarray
    instance_mask: np.ndarray
    labels: dict[int, str]
    front_of_handle: dict[int, int]
    visible_fronts: tuple[str, ...]
    fronts: list[FrontTruth]


def _name(front: FrontTruth | str) -> str:
    return front if isinstance(front, str) else front.name


# -- truth ----------------------------------------------------------------------------------
def _front_plane(points: np.ndarray, normal: np.ndarray) -> tuple[np.ndarray, tuple[float, float]]:
    """Center of the outer face and (width, height) of a front's points, given its normal:
    height along the world's up projected onto the plane, width across it."""
    up = np.array([0.0, 0.0, 1.0]) - normal[2] * normal
    if np.linalg.norm(up) < 1e-6:  # a front facing up or down: its "height" runs along x
        up = np.array([1.0, 0.0, 0.0]) - normal[0] * normal
    up /= np.linalg.norm(up)
    right = np.cross(up, normal)
    coords = points @ np.column_stack([right, up, normal])
    low, high = coords.min(axis=0), coords.max(axis=0)
    mid = (low + high) / 2
    center = mid[0] * right + mid[1] * up + high[2] * normal
    return center, (float(high[0] - low[0]), float(high[1] - low[1]))


def _hinge_side(kind: str, axis_point: np.ndarray, axis: np.ndarray, center: np.ndarray,
                normal: np.ndarray) -> Literal["left", "right", "bottom", "top"] | None:
    if kind == "prismatic":
        return None
    up = np.array([0.0, 0.0, 1.0])
    offset = axis_point - center
    if abs(float(axis @ up)) > 0.7:
        return "left" if float(offset @ np.cross(up, normal)) < 0 else "right"
    return "bottom" if float(offset @ up) < 0 else "top"


def _truth_now(world: World, model: _FrontModel) -> FrontTruth:
    T_world_link = link_frame_pose(world, model.body_id, model.joint_index)
    R = T_world_link[:3, :3]
    axis_point, axis = T_world_link[:3, 3].copy(), R @ model.axis_link
    normal = R @ model.normal_link
    center, size = _front_plane(apply(T_world_link, model.front_points_link), normal)
    handle_link_index = model.handle_link_index
    return FrontTruth(
        model.name, model.body_id, model.joint_index, model.joint_name, model.kind, axis_point, axis, model.limits,
        center, normal, size, apply(T_world_link, model.handle_link), model.handle_kind,
        _hinge_side(model.kind, axis_point, axis, center, normal), FRONT_LABELS[model.kind], model.joint_index,
        handle_link_index, model.front_instance_id, model.handle_instance_id, model.source)


def _outward_normal(kind: str, axis: np.ndarray, points: np.ndarray) -> np.ndarray:
    """A front's outward normal in its link frame, closed: a drawer moves out along its axis; a
    door's normal is perpendicular to its axis and its width, on the side its center moves to
    when it opens (axis x r, r from the axis to the center)."""
    if kind == "prismatic":
        return axis / np.linalg.norm(axis)
    radial = points - np.outer(points @ axis, axis)
    # The plane holds the axis and the front's widest direction across it (a panel's width).
    across = np.linalg.svd(radial - radial.mean(axis=0), full_matrices=False)[2][0]
    normal = np.cross(axis, across)
    if normal @ np.cross(axis, radial.mean(axis=0)) < 0:
        normal = -normal
    return normal / np.linalg.norm(normal)


# -- building -------------------------------------------------------------------------------
def _handle(rng: np.random.Generator, kind: str, front_kind: str, hinge_side: str | None, size, near_hinge: bool
            ) -> HandleSpec:
    """A handle for a front of ``size`` (w, h): drawers centred, doors and flaps at the edge
    opposite the hinge (or, ``near_hinge``, at the hinge's edge)."""
    w, h = size
    vertical = front_kind == "door"
    across = h if vertical else w
    if kind == "knob":
        radius, standoff = float(rng.uniform(0.012, 0.018)), float(rng.uniform(0.025, 0.035))
        length = 2 * radius
    elif kind == "recess":
        length, radius, standoff = float(min(rng.uniform(0.1, 0.25), 0.7 * across)), 0.012, 0.0
    else:
        length = float(min(rng.uniform(0.1, 0.3), 0.7 * across))
        radius, standoff = float(rng.uniform(0.006, 0.01)), float(rng.uniform(0.025, 0.035))
    margin = float(rng.uniform(0.035, 0.07)) + (0.0 if kind == "knob" else radius)
    if front_kind == "drawer":
        z = 0.0 if rng.random() < 0.5 else max(h / 2 - margin - 0.02, 0.0)
        return HandleSpec(kind, (0.0, z), length, False, standoff, radius)  # type: ignore[arg-type]
    side = {"left": -1.0, "right": 1.0, "bottom": -1.0, "top": 1.0}[str(hinge_side)]
    edge = (1.0 if near_hinge else -1.0) * side
    if front_kind == "door":
        z = float(rng.uniform(-0.3, 0.3)) * max(h - length, 0.0)
        offset = (edge * (w / 2 - margin), z)
    else:
        offset = (0.0, edge * (h / 2 - margin))
    return HandleSpec(kind, offset, length, vertical, standoff, radius)  # type: ignore[arg-type]


def _handle_kind(rng: np.random.Generator, config: KitchenSceneConfig) -> str:
    weights = np.asarray(config.handle_weights, dtype=np.float64)
    return ("bar", "knob", "recess")[int(rng.choice(3, p=weights / weights.sum()))]


def _unit_fronts(rng: np.random.Generator, config: KitchenSceneConfig, name: str, size, gap: float,
                 handle_kind: str, wall_unit: bool) -> tuple[FrontSpec, ...]:
    """The fronts covering a unit's face (width, height = size[1:]) in one of its layouts."""
    depth, width, height = size
    if wall_unit and config.flaps and rng.random() < config.flap_probability:
        layout = "flap"
    elif wall_unit:
        layout = ("door", "double_door")[int(rng.integers(2))]
    else:
        layout = ("drawers", "door", "double_door", "drawer_over_door")[int(rng.integers(4))]
        if layout == "double_door" and width < 0.6:
            layout = "door"
    cells: list[tuple[str, float, float, float, float, str | None]] = []  # kind, y0, y1, z0, z1, hinge
    if layout == "drawers":
        count = int(rng.integers(config.drawers_min, config.drawers_max + 1))
        shares = rng.uniform(0.7, 1.3, count)
        edges = np.concatenate([[0.0], np.cumsum(shares) / shares.sum()]) * height
        cells += [("drawer", -width / 2, width / 2, edges[k], edges[k + 1], None) for k in range(count)]
    elif layout == "drawer_over_door":
        split = height - float(rng.uniform(0.14, 0.2))
        cells += [("drawer", -width / 2, width / 2, split, height, None),
                  ("door", -width / 2, width / 2, 0.0, split, ("left", "right")[int(rng.integers(2))])]
    elif layout == "double_door":
        cells += [("door", -width / 2, 0.0, 0.0, height, "left"), ("door", 0.0, width / 2, 0.0, height, "right")]
    elif layout == "flap":
        cells.append(("flap", -width / 2, width / 2, 0.0, height, ("bottom", "top")[int(rng.integers(2))]))
    else:
        cells.append(("door", -width / 2, width / 2, 0.0, height, ("left", "right")[int(rng.integers(2))]))
    travel = {"drawer": config.drawer_travel_fraction * depth, "door": np.radians(config.door_max_angle_deg),
              "flap": np.radians(config.flap_max_angle_deg)}
    fronts = []
    for k, (kind, y0, y1, z0, z1, hinge) in enumerate(cells):
        front_size = (y1 - y0 - gap, z1 - z0 - gap)
        near_hinge = kind != "drawer" and rng.random() < config.hinge_side_handle_probability
        front_handle = _handle_kind(rng, config) if config.mixed_handles else handle_kind
        handle = _handle(rng, front_handle, kind, hinge, front_size, near_hinge)
        fronts.append(FrontSpec(f"{name}_{kind}{k}", kind, ((y0 + y1) / 2, (z0 + z1) / 2), front_size,  # type: ignore[arg-type]
                                hinge, handle, float(travel[kind])))  # type: ignore[arg-type]
    return tuple(fronts)


def _static_box(world: World, half_extents, center, rgba) -> int:
    body = world.add_box(half_extents, make_T(None, center), mass=0.0, color=tuple(rgba), label="scenery")
    del world.objects[body]  # scenery, not an object to detect
    return body


def build_kitchen(world: World, config: KitchenSceneConfig, rng: np.random.Generator) -> KitchenScene:
    """Adds the floor, the units (base row, wall units above some), counter, clutter, walls and
    the extra models to ``world``; every draw from ``rng``."""
    world.add_plane()
    count = int(rng.integers(config.units_min, config.units_max + 1))
    widths = rng.uniform(config.unit_width_min, config.unit_width_max, count)
    base_height = float(rng.uniform(config.base_height_min, config.base_height_max))
    base_depth = float(rng.uniform(config.base_depth_min, config.base_depth_max))
    wall_height = float(rng.uniform(config.wall_unit_height_min, config.wall_unit_height_max))
    gap = float(rng.uniform(config.front_gap_min, config.front_gap_max))
    handle_kind = _handle_kind(rng, config)
    front_rgb = np.asarray(_FRONT_PALETTE[int(rng.integers(len(_FRONT_PALETTE)))]) * rng.uniform(0.9, 1.05)
    front_rgba = (*np.clip(front_rgb, 0, 1), 1.0)
    handle_grey = float(rng.choice([0.08, 0.35, 0.6]))
    handle_rgba = (handle_grey, handle_grey, handle_grey * 1.05, 1.0)
    textured = rng.random() < config.textured_probability
    texture = texture_image(rng, tuple(front_rgb.clip(0, 1)), size=128, grain_px=2.0, contrast=0.12) if textured \
        else None
    row = float(widths.sum() + gap * (count - 1))
    wall_bottom = base_height + config.counter_thickness + config.wall_unit_gap
    specs: list[UnitSpec] = []

    def add_unit(name: str, size: tuple[float, float, float], T_world_unit: np.ndarray, wall_unit: bool) -> None:
        fronts = _unit_fronts(rng, config, name, size, gap, handle_kind, wall_unit)
        specs.append(UnitSpec(name, size, T_world_unit, fronts, config.front_thickness, front_rgba=front_rgba,
                              handle_rgba=handle_rgba, friction=config.joint_friction))

    y = -row / 2
    for k, width in enumerate(widths):
        center_y = y + width / 2
        y += width + gap
        add_unit(f"base{k}", (base_depth, float(width), base_height), make_T(None, [0.0, center_y, 0.0]), False)
        if rng.random() < config.wall_unit_probability:
            T = make_T(None, [config.wall_unit_depth - base_depth, center_y, wall_bottom])
            add_unit(f"wall{k}", (config.wall_unit_depth, float(width), wall_height), T, True)
    scene = KitchenScene([], [], specs, [], [], _lighting(rng, config))
    next_id = 1
    for spec in specs:
        model = kitchen_unit(world, spec)
        scene.units.append(model)
        for front in spec.fronts:
            T_unit_joint, axis = joint_frame(front, spec.thickness)
            index = model.joint_index[f"{front.name}_joint"]
            if texture is not None:
                apply_texture(world, model.body_id, texture, link_index=index)
            kind = "prismatic" if front.kind == "drawer" else "revolute"
            scene._models[front.name] = _FrontModel(
                front.name, model.body_id, index, f"{front.name}_joint", kind, (0.0, front.travel),  # type: ignore[arg-type]
                np.asarray(axis), np.array([1.0, 0.0, 0.0]), panel_corners_in_joint(front, spec.thickness),
                grip_center_in_joint(front, spec.thickness), front.handle.kind,
                model.link_index[f"{front.name}_handle"], next_id, next_id + 1, "generated")
            next_id += 2
    y_end = row / 2
    for path in config.extra_models:
        body, y_end, next_id = _add_extra_model(world, scene, config, path, y_end + 0.15, next_id)
        scene.extra_bodies.append(body)
    for front_model in scene._models.values():
        p.changeDynamics(front_model.body_id, front_model.joint_index, jointDamping=config.joint_damping,
                         physicsClientId=world.client)
    scene.scenery += _counter_and_clutter(world, rng, config, row, base_depth, base_height)
    if config.walls:
        walls, scene.room_y = _walls(world, rng, config, base_depth, -row / 2, y_end)
        scene.scenery += walls
    scene.fronts = scene.truth(world)
    return scene


def _add_extra_model(world: World, scene: KitchenScene, config: KitchenSceneConfig, path: str, y_start: float,
                     next_id: int) -> tuple[int, float, int]:
    """Loads one PartNet-Mobility model standing on the floor at y >= ``y_start``, its front at
    x = 0; returns (body, its far end in y, the next free instance id)."""
    yaw = rotation_from_axis_angle([0.0, 0.0, 1.0], np.radians(config.extra_model_yaw_deg))
    scale = config.extra_model_scale
    if config.extra_model_height > 0:
        probe = load_partnet(world, path, 1.0, make_T(yaw))
        scale = config.extra_model_height / max(float(np.ptp(probe.points_world(world)[:, 2])), 1e-9)
        p.removeBody(probe.body_id, physicsClientId=world.client)
    model = load_partnet(world, path, scale, make_T(yaw))
    points = model.points_world(world)
    low, high = points.min(axis=0), points.max(axis=0)
    T_world_base = make_T(yaw, [-high[0], y_start - low[1], -low[2]])
    world.set_pose(model.body_id, T_world_base)
    name = Path(path).name
    for part in model.parts:
        p.setJointMotorControl2(model.body_id, part.joint_index, p.VELOCITY_CONTROL, targetVelocity=0.0,
                                force=config.joint_friction, physicsClientId=world.client)
        axis = part.axis_link
        normal = _outward_normal(part.kind, axis, part.front_points_link)
        if part.handle_points_link.shape[0]:
            handle = (part.handle_points_link.min(axis=0) + part.handle_points_link.max(axis=0)) / 2
            handle_kind = "mesh"
        elif part.kind == "revolute":  # no handle part: the front's point farthest from the axis
            radial = part.front_points_link - np.outer(part.front_points_link @ axis, axis)
            distance = np.linalg.norm(radial, axis=1)
            handle = part.front_points_link[distance >= distance.max() - 0.005].mean(axis=0)
            handle_kind = "none"
        else:  # a drawer without a handle part: the center of its outer face
            handle = part.front_points_link.mean(axis=0)
            handle = handle + (float((part.front_points_link @ normal).max()) - float(handle @ normal)) * normal
            handle_kind = "none"
        handle_id = next_id + 1 if part.handle_link_index is not None else None
        scene._models[f"{name}:{part.joint_name}"] = _FrontModel(
            f"{name}:{part.joint_name}", model.body_id, part.joint_index, part.joint_name, part.kind,  # type: ignore[arg-type]
            part.limits, axis, normal, part.front_points_link, handle, handle_kind, part.handle_link_index, next_id,
            handle_id, str(path), part.sign,
            np.stack([part.handle_points_link.min(axis=0), part.handle_points_link.max(axis=0)])
            if part.handle_points_link.shape[0] else None)
        next_id += 2
    return model.body_id, y_start + float(high[1] - low[1]), next_id


def _counter_and_clutter(world: World, rng: np.random.Generator, config: KitchenSceneConfig, row: float,
                         depth: float, height: float) -> list[int]:
    t = config.counter_thickness
    stone = rng.uniform(0.2, 0.9) * np.array([1.0, 0.97, 0.93])
    bodies = [_static_box(world, [(depth + 0.02) / 2, row / 2 + 0.01, t / 2],
                          [(0.02 - depth) / 2, 0.0, height + t / 2], (*stone, 1.0))]
    top = height + t
    for _ in range(int(rng.integers(config.clutter_min, config.clutter_max + 1))):
        dims = rng.uniform([0.05, 0.05, 0.05], [0.2, 0.2, 0.3])
        x = float(rng.uniform(-depth + 0.05 + dims[0] / 2, -0.06 - dims[0] / 2))
        y = float(rng.uniform(-row / 2 + dims[1] / 2, row / 2 - dims[1] / 2))
        rgba = (*rng.uniform(0.1, 0.95, 3), 1.0)
        if rng.random() < 0.5:
            bodies.append(_static_box(world, dims / 2, [x, y, top + dims[2] / 2], rgba))
        else:
            body = world.add_cylinder(dims[0] / 2, dims[2], make_T(None, [x, y, top + dims[2] / 2]), mass=0.0,
                                      color=rgba, label="scenery")
            del world.objects[body]
            bodies.append(body)
    return bodies


def _walls(world: World, rng: np.random.Generator, config: KitchenSceneConfig, depth: float, y_min: float,
           y_max: float) -> tuple[list[int], tuple[float, float]]:
    """A back wall behind the units and a side wall beyond each end of the row, to x = 4 m;
    returns the bodies and the y range between the side walls."""
    grey = rng.uniform(0.6, 0.92)
    rgba = (grey, grey * 0.98, grey * 0.93, 1.0)
    left = y_min - float(rng.uniform(config.side_wall_distance_min, config.side_wall_distance_max))
    right = y_max + float(rng.uniform(config.side_wall_distance_min, config.side_wall_distance_max))
    back = -depth - 0.025
    reach = 4.0
    return [
        _static_box(world, [0.025, (right - left) / 2 + 0.05, WALL_HEIGHT / 2],
                    [back, (left + right) / 2, WALL_HEIGHT / 2], rgba),
        *(_static_box(world, [(reach - back) / 2, 0.025, WALL_HEIGHT / 2],
                      [(reach + back) / 2, y + sign * 0.025, WALL_HEIGHT / 2], rgba)
          for y, sign in ((left, -1.0), (right, 1.0))),
    ], (left, right)


def _lighting(rng: np.random.Generator, config: KitchenSceneConfig) -> LightingConfig:
    """A light from in front and above the units, at a random intensity."""
    direction = np.array([1.0, 0.2, 1.0]) + rng.normal(0.0, config.light_jitter, 3) * [0.5, 1.0, 0.3]
    direction[0], direction[2] = abs(direction[0]) + 0.2, abs(direction[2]) + 0.3
    level = float(rng.uniform(config.brightness_min, config.brightness_max))
    return LightingConfig(direction=tuple(direction), color=(level, level, level))


# -- views ----------------------------------------------------------------------------------
def kinect_intrinsics(width: int, height: int) -> CameraIntrinsics:
    """The Kinect v1 K, scaled from 640 x 480 to ``width`` x ``height``."""
    K = KINECT_K * np.array([[width / 640.0], [height / 480.0], [1.0]])
    return CameraIntrinsics(K, width, height)


def sample_camera_pose(rng: np.random.Generator, config: KitchenSceneConfig, scene: KitchenScene) -> np.ndarray:
    """T_world_camera looking at a random front's center (jittered by up to 10 cm), from a
    random standoff, yaw and pitch (camera height kept within its range, and inside the room)."""
    target = scene.fronts[int(rng.integers(len(scene.fronts)))].front_center_world + rng.uniform(-0.1, 0.1, 3)
    standoff = rng.uniform(config.standoff_min, config.standoff_max)
    yaw = np.radians(rng.uniform(-config.yaw_deg_max, config.yaw_deg_max))
    pitch = np.radians(rng.uniform(config.pitch_deg_min, config.pitch_deg_max))
    eye = target + standoff * np.array([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)])
    eye[2] = np.clip(eye[2], config.camera_height_min, config.camera_height_max)
    eye[1] = np.clip(eye[1], scene.room_y[0] + 0.1, scene.room_y[1] - 0.1)
    return look_at(eye, target)


def render_view(world: World, scene: KitchenScene, config: KitchenSceneConfig, rng: np.random.Generator,
                camera_pose: np.ndarray | None = None) -> KitchenView:
    """Renders one view (a camera pose drawn from ``rng`` unless given) with sensor noise from
    ``rng``, and the instance mask of fronts and handles from PyBullet's body + link segmentation."""
    T_world_camera = sample_camera_pose(rng, config, scene) if camera_pose is None else camera_pose
    depth_noise = config.depth_noise if config.depth_noise.enabled else None
    image_noise = config.image_noise if config.image_noise.enabled else None
    camera = RGBDCamera(kinect_intrinsics(config.width, config.height), T_world_camera, near=config.near,
                        far=config.far, noise=depth_noise, image_noise=image_noise, lighting=scene.lighting)
    capture = camera.capture(world, rng)
    assert capture.instance_mask is not None and capture.link_mask is not None  # captured with segmentation
    bodies, links = capture.instance_mask, capture.link_mask
    instance_mask = np.full(bodies.shape, -1, dtype=np.int32)
    labels: dict[int, str] = {}
    front_of_handle: dict[int, int] = {}
    visible = []
    for model in scene._models.values():
        on_body = bodies == model.body_id
        front_pixels = on_body & (links == model.joint_index)
        instance_mask[front_pixels] = model.front_instance_id
        labels[model.front_instance_id] = FRONT_LABELS[model.kind]
        if model.handle_instance_id is not None:
            instance_mask[on_body & (links == model.handle_link_index)] = model.handle_instance_id
            labels[model.handle_instance_id] = HANDLE_LABEL
            front_of_handle[model.handle_instance_id] = model.front_instance_id
        shown = int(np.count_nonzero(front_pixels))
        if (shown >= config.min_visible_pixels and _handle_in_image(world, model, capture.frame)
                and shown >= config.min_visible_fraction * _projected_area(world, model, capture.frame)):
            visible.append(model.name)
    return KitchenView(capture.frame, capture.depth_true, instance_mask, labels, front_of_handle, tuple(visible),
                       scene.truth(world))


def _handle_in_image(world: World, model: _FrontModel, frame: RGBDFrame) -> bool:
    """Whether the front's grasp point projects into the image (True without a handle part)."""
    if model.handle_instance_id is None:
        return True
    assert frame.T_world_camera is not None  # simulated frames know their pose
    T_camera_link = invert(frame.T_world_camera) @ link_frame_pose(world, model.body_id, model.joint_index)
    point = apply(T_camera_link, model.handle_link[None])
    u, v = frame.intrinsics.project(point)[0]
    return bool(point[0, 2] > 0 and 0 <= u < frame.intrinsics.width and 0 <= v < frame.intrinsics.height)


def _projected_area(world: World, model: _FrontModel, frame: RGBDFrame) -> float:
    """Pixels the front would cover with nothing in front and no image border (its projected
    points' convex hull); infinite when part of it lies behind the camera."""
    assert frame.T_world_camera is not None  # simulated frames know their pose
    T_camera_link = invert(frame.T_world_camera) @ link_frame_pose(world, model.body_id, model.joint_index)
    points = apply(T_camera_link, model.front_points_link)
    if np.any(points[:, 2] <= 1e-3):
        return float("inf")
    pixels = frame.intrinsics.project(points).astype(np.float32)
    return float(cv2.contourArea(cv2.convexHull(pixels)))


def simulate_kitchen(config: KitchenSceneConfig, seed: int = 0) -> tuple[World, KitchenScene, list[KitchenView]]:
    """Builds one episode and renders its ``config.views`` views; the caller closes the world.

    The scene is drawn from the first child of ``SeedSequence(seed).spawn(3)``, camera poses and
    sensor noise from the second (the third is left to a detector).
    """
    scene_seed, view_seed, _ = np.random.SeedSequence(seed).spawn(3)
    world = World(seed)
    try:
        scene = build_kitchen(world, config, np.random.default_rng(scene_seed))
    except BaseException:
        world.close()  # a bad extra model: no connection left open
        raise
    rng = np.random.default_rng(view_seed)
    views: list[KitchenView] = []
    for k in range(config.views):
        pose = None if config.camera_moves or not views else views[0].frame.T_world_camera
        view = render_view(world, scene, config, rng, pose)
        views.append(replace(view, frame=replace(view.frame, name=f"{k:04d}")))
    return world, scene, views
