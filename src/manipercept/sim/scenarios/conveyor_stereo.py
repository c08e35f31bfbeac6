"""Conveyor cell of seed 003: cubes ride a belt to a proximity sensor that stops it, a stereo
pair above the stop sees them, a 6-DoF arm with parallel jaws sorts them into one bin per class.

Layout (world frame, metres): the arm's base at the origin; the belt runs along +y at
x = ``belt_x``, its top at ``belt_z``; the sensor's beam crosses the belt at y = 0; the camera
pair looks straight down at the stop from ``camera_height`` above the belt, its baseline along
the belt; the bins stand on the floor beside the arm, out of the cameras' view.

The pair is real hardware, not an ideal one: the right camera has its own focal length and
principal point and sits a fraction of a degree off parallel (:class:`RigConfig`), so the
pipeline has to calibrate and rectify it (``calibrate/``, ``stereo/rectify.py``) and never
reads these numbers.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated

import numpy as np
import pybullet as p

from manipercept.core.camera import CameraIntrinsics
from manipercept.core.config import ConfigRule, Range, require_order
from manipercept.core.se3 import make_T, rotation_from_axis_angle
from manipercept.sim.camera import LightingConfig
from manipercept.sim.grippers import ParallelGripper, ParallelGripperConfig
from manipercept.sim.models.moving import Conveyor, ConveyorConfig
from manipercept.sim.noise import ImageNoiseConfig
from manipercept.sim.robot import Arm, ArmConfig, UnreachableError
from manipercept.sim.stereo import SimStereoCapture, StereoRig
from manipercept.sim.textures import apply_texture, texture_image
from manipercept.sim.world import World

# Class -> mean colour of the cubes' faces; a cube's class decides its bin.
CUBE_CLASSES: dict[str, tuple[float, float, float]] = {
    "red": (0.80, 0.16, 0.12),
    "green": (0.16, 0.62, 0.22),
    "blue": (0.14, 0.30, 0.82),
}
# Tool pointing down, jaws closing along world y: the grasp frame for a cube at yaw 0.
TOOL_DOWN = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])


@dataclass(frozen=True)
class RigConfig:
    """The stereo pair (fixed hardware, the same in every episode).

    Attributes:
        image_size: square images, pixels (the paper's cameras are 2048 x 2048).
        focal_px_2048: left focal length at 2048 px (Appendix A: 2472); scaled with the size.
        baseline: metres (Appendix A: 63.5 mm).
        right_focal_ratio: right focal length over the left's.
        principal_offset_px: principal points off the image center (left +, right -), at 2048 px.
        misalignment_deg: the right camera's rotation off parallel (about a tilted axis).
        camera_height: metres from the belt's top to the cameras.
        image_noise: shot and read noise of both imagers.
    """

    image_size: Annotated[int, Range(64, 8192)] = 2048
    focal_px_2048: Annotated[float, Range(100.0, 100000.0)] = 2472.0
    baseline: Annotated[float, Range(0.001, 10.0)] = 0.0635
    right_focal_ratio: Annotated[float, Range(0.5, 2.0)] = 1.0015
    principal_offset_px: Annotated[tuple[float, float], Range(-500.0, 500.0)] = (3.0, -2.0)
    misalignment_deg: Annotated[float, Range(-10.0, 10.0)] = 0.3
    camera_height: Annotated[float, Range(0.05, 10.0)] = 0.5
    image_noise: ImageNoiseConfig = field(default_factory=ImageNoiseConfig)

    def intrinsics(self) -> tuple[CameraIntrinsics, CameraIntrinsics]:
        """(left, right) true pinhole models."""
        scale = self.image_size / 2048.0
        center = (self.image_size - 1) / 2.0
        models = []
        for ratio, sign in ((1.0, 1.0), (self.right_focal_ratio, -1.0)):
            f = self.focal_px_2048 * scale * ratio
            cx = center + sign * self.principal_offset_px[0] * scale
            cy = center + sign * self.principal_offset_px[1] * scale
            models.append(CameraIntrinsics(np.array([[f, 0, cx], [0, f, cy], [0, 0, 1.0]]), self.image_size,
                                           self.image_size))
        return models[0], models[1]

    def R_left_right(self) -> np.ndarray:
        axis = np.array([0.3, 1.0, 0.5])
        return rotation_from_axis_angle(axis / np.linalg.norm(axis), np.radians(self.misalignment_deg))


@dataclass(frozen=True)
class ConveyorStereoSceneConfig:
    """Attributes:
    rig: the stereo pair.
    belt_x, belt_z: the belt's center line and top height in the world.
    belt_speed: m/s while running.
    spawn_distance: how far upstream of the sensor a cube is put on the belt.
    lateral_range: cubes land within +- this of the belt's center line.
    cube_edges: (min, max) cube edge, metres.
    cube_mass: kg.
    sensor_height: the beam's height above the belt (below the smallest cube's top).
    bins: class -> (x, y) of its bin's center on the floor.
    bin_size, bin_wall_height: inner side and wall height of the bins.
    light_elevation_deg: (min, max) elevation of the light per episode.
    ambient: (min, max) ambient coefficient per episode.
    home_position: where the jaws wait between picks, out of the cameras' view.
    arm: the arm model (a 6-DoF xArm6 with parallel jaws).
    gripper: jaw force and friction.
    """

    rig: RigConfig = field(default_factory=RigConfig)
    belt_x: float = 0.40
    belt_z: float = 0.08
    belt_speed: Annotated[float, Range(0.0, 10.0)] = 0.15
    spawn_distance: Annotated[float, Range(0.0, 10.0)] = 0.30
    lateral_range: Annotated[float, Range(0.0, 1.0)] = 0.04
    cube_edges: Annotated[tuple[float, float], Range(0.005, 0.5)] = (0.03, 0.05)
    cube_mass: Annotated[float, Range(0.001, 100.0)] = 0.06
    sensor_height: Annotated[float, Range(0.0, 1.0)] = 0.012
    bins: dict[str, tuple[float, float]] = field(default_factory=lambda: {
        "red": (0.08, 0.34), "green": (-0.16, 0.28), "blue": (0.08, -0.34)})
    bin_size: Annotated[float, Range(0.01, 1.0)] = 0.16
    bin_wall_height: Annotated[float, Range(0.001, 1.0)] = 0.07
    light_elevation_deg: Annotated[tuple[float, float], Range(0.0, 90.0)] = (50.0, 85.0)
    ambient: Annotated[tuple[float, float], Range(0.0, 1.0)] = (0.45, 0.65)
    home_position: tuple[float, float, float] = (0.12, -0.2, 0.32)
    arm: ArmConfig = field(default_factory=lambda: ArmConfig(model="xarm6_jaws"))
    gripper: ParallelGripperConfig = field(default_factory=lambda: ParallelGripperConfig(force_N=20.0))

    def __post_init__(self) -> None:
        require_order(self, "cube_edges", "light_elevation_deg", "ambient")
        if self.sensor_height >= self.cube_edges[0]:
            raise ConfigRule(("sensor_height", "cube_edges"), f"sensor_height ({self.sensor_height}) must lie "
                             f"below the smallest cube's top (cube_edges {self.cube_edges})")
        if set(self.bins) != set(CUBE_CLASSES):
            raise ConfigRule(("bins",), f"bins must name one bin per cube class ({', '.join(CUBE_CLASSES)}), "
                             f"got {', '.join(self.bins) or 'none'}")


@dataclass(frozen=True)
class CubeTruth:
    body_id: int
    cube_class: str
    edge: float


@dataclass(frozen=True)
class PickOutcome:
    """How one pick and place ended.

    Attributes:
        success: the cube lies inside its class's bin.
        reason: "" on success, else what went wrong ("unreachable", "missed", "dropped",
            "wrong bin").
        cycle_s: simulated seconds from the start of the approach to the arm back home.
    """

    success: bool
    reason: str
    cycle_s: float


def rig_pose(config: ConveyorStereoSceneConfig) -> np.ndarray:
    """T_world_left of the pair: above the stop, looking down, baseline along the belt."""
    # Image x along the belt (+y world), image y along +x world.
    R_world_left = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    return make_T(R_world_left, [config.belt_x, -config.rig.baseline / 2, config.belt_z + config.rig.camera_height])


class ConveyorCell:
    """The simulated cell of one episode; the world's seed draws the lighting and textures."""

    def __init__(self, world: World, config: ConveyorStereoSceneConfig) -> None:
        self.world, self.config = world, config
        rng = world.rng
        world.add_plane()
        cfg = config
        self.conveyor = Conveyor(world, ConveyorConfig(position=(cfg.belt_x, 0.0, cfg.belt_z), yaw_rad=np.pi / 2,
                                                       length=1.0, width=0.2, thickness=cfg.belt_z, speed=0.0))
        apply_texture(world, self.conveyor.body_id, texture_image(rng, (0.22, 0.22, 0.24), size=512, contrast=0.5))
        for cube_class, xy in cfg.bins.items():
            self._add_bin(np.array(xy), CUBE_CLASSES[cube_class])
        self.arm = Arm(world, cfg.arm)
        self.gripper = ParallelGripper(world, self.arm, cfg.gripper)
        home = self.arm.solve_ik(make_T(TOOL_DOWN, cfg.home_position), self.gripper.T_flange_tcp)
        if home is None:
            raise ValueError(f"the arm cannot reach its home position {cfg.home_position}")
        self.home = home
        self.arm.reset_joints(self.home)
        self.rig = self._build_rig(rng)
        self.stopped_at: float | None = None

    # -- scene -----------------------------------------------------------------------------------
    def _build_rig(self, rng: np.random.Generator) -> StereoRig:
        cfg = self.config
        rig_cfg = cfg.rig
        left, right = rig_cfg.intrinsics()
        elevation = np.radians(rng.uniform(*cfg.light_elevation_deg))
        azimuth = rng.uniform(-np.pi, np.pi)
        ambient = rng.uniform(*cfg.ambient)
        level = rng.uniform(0.85, 1.0)
        lighting = LightingConfig(direction=(np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
                                             np.sin(elevation)),
                                  color=(level, level, level), ambient=ambient, diffuse=0.9 - ambient, specular=0.05)
        return StereoRig(left, rig_pose(cfg), rig_cfg.baseline, near=0.1, far=2.0,
                         image_noise=rig_cfg.image_noise, lighting=lighting, intrinsics_right=right,
                         R_left_right=rig_cfg.R_left_right())

    def _add_bin(self, center_xy: np.ndarray, rgb: tuple[float, float, float]) -> None:
        cfg, world = self.config, self.world
        half, wall, height = cfg.bin_size / 2, 0.006, cfg.bin_wall_height
        color = (*rgb, 1.0)
        world.add_box([half + wall, half + wall, wall / 2], make_T(None, [*center_xy, wall / 2]), mass=0.0,
                      color=color, label="bin")
        for dx, dy, sx, sy in ((1, 0, wall / 2, half + wall), (-1, 0, wall / 2, half + wall),
                               (0, 1, half + wall, wall / 2), (0, -1, half + wall, wall / 2)):
            center = [center_xy[0] + dx * (half + wall / 2), center_xy[1] + dy * (half + wall / 2), height / 2]
            world.add_box([sx, sy, height / 2], make_T(None, center), mass=0.0, color=color, label="bin")
        for body in [b for b, o in world.objects.items() if o.label == "bin"]:
            del world.objects[body]  # scenery, not something to detect

    def spawn_cube(self, rng: np.random.Generator) -> CubeTruth:
        """A cube of a random class, size and yaw put on the belt upstream of the sensor."""
        cfg = self.config
        cube_class = str(rng.choice(list(CUBE_CLASSES)))
        edge = float(rng.uniform(*cfg.cube_edges))
        yaw = rotation_from_axis_angle([0.0, 0.0, 1.0], rng.uniform(-np.pi, np.pi))
        position = [cfg.belt_x + rng.uniform(-cfg.lateral_range, cfg.lateral_range), -cfg.spawn_distance,
                    cfg.belt_z + edge / 2 + 0.001]
        body = self.world.add_box([edge / 2] * 3, make_T(yaw, position), mass=cfg.cube_mass, label="cube",
                                  name=f"cube_{cube_class}")
        apply_texture(self.world, body, texture_image(rng, CUBE_CLASSES[cube_class], grain_px=1.2, contrast=0.3))
        p.changeDynamics(body, -1, lateralFriction=0.8, physicsClientId=self.world.client)
        self.world.settle(0.1)
        return CubeTruth(body, cube_class, edge)

    # -- belt and sensor -------------------------------------------------------------------------
    def run_belt_until_stop(self, timeout_s: float = 6.0) -> bool:
        """Runs the belt until the proximity sensor's beam is cut, then stops it and lets the
        cube come to rest (it slides on a little, as on a real belt); False on a timeout."""
        cfg, world = self.config, self.world
        start = (cfg.belt_x - 0.15, 0.0, cfg.belt_z + cfg.sensor_height)
        end = (cfg.belt_x + 0.15, 0.0, cfg.belt_z + cfg.sensor_height)
        self.conveyor.set_speed(cfg.belt_speed)
        cut = False
        for _ in range(int(timeout_s / world.time_step)):
            world.step()
            if p.rayTest(start, end, physicsClientId=world.client)[0][0] in world.objects:
                cut = True
                break
        self.conveyor.set_speed(0.0)
        self.stopped_at = world.time
        world.settle(0.6)
        return cut

    def capture(self, rng: np.random.Generator) -> SimStereoCapture:
        """Both cameras' images with the arm at home (out of view)."""
        return self.rig.capture(self.world, rng)

    # -- manipulation ----------------------------------------------------------------------------
    def pick_and_place(self, cube: CubeTruth, centroid_world: np.ndarray, yaw_world: float,
                       bin_class: str) -> PickOutcome:
        """Grasps at the estimated centroid with the jaws across two faces (estimated yaw),
        lifts, drops the cube over the bin of ``bin_class`` (the estimated class) and returns
        home; a success when the cube lies in the bin of its true class."""
        world, arm, gripper = self.world, self.arm, self.gripper
        tcp = gripper.T_flange_tcp
        t0 = world.time
        # Jaws across the faces: the grasp frame's closing axis turned by the yaw; the cube
        # looks the same every 90 deg, so take the turn nearest the arm's natural wrist.
        yaw = (yaw_world + np.pi / 4) % (np.pi / 2) - np.pi / 4
        R_grasp = rotation_from_axis_angle([0.0, 0.0, 1.0], yaw) @ TOOL_DOWN
        grasp = make_T(R_grasp, centroid_world)
        above = make_T(R_grasp, centroid_world + [0.0, 0.0, 0.12])
        bin_xy = np.array(self.config.bins[bin_class])
        over_bin = make_T(TOOL_DOWN, [*bin_xy, self.config.bin_wall_height + 0.15])
        try:
            gripper.open(world)
            arm.move_to(world, above, 1.2, tcp)
            arm.move_to(world, grasp, 0.6, tcp)
            gripper.close(world)
            arm.move_to(world, above, 0.6, tcp)
            holding = gripper.is_holding(cube.body_id)
            arm.move_to(world, over_bin, 1.2, tcp)
            gripper.open(world)
            arm.move_joints(world, self.home, 1.0)
        except UnreachableError:
            arm.move_joints(world, self.home, 1.0)
            return PickOutcome(False, "unreachable", world.time - t0)
        world.settle(0.3)
        position = world.pose(cube.body_id)[:3, 3]
        in_bin = {name: bool(np.all(np.abs(position[:2] - np.array(xy)) < self.config.bin_size / 2)
                             and position[2] < self.config.bin_wall_height) for name, xy in self.config.bins.items()}
        if in_bin[cube.cube_class]:
            return PickOutcome(True, "", world.time - t0)
        reason = "wrong bin" if any(in_bin.values()) else ("dropped" if holding else "missed")
        return PickOutcome(False, reason, world.time - t0)
