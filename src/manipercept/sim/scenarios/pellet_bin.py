"""Bin-picking cell of seed 004: black cylindrical pellets heaped in a stainless-steel bin, a
KUKA iiwa carrying a laser profile scanner, a camera and a suction rod, an output tray.

Layout (world frame, metres): the arm's base at the origin; the bin stands on the floor in
front of it, centered at ``bin_center_xy``, its long inner side along x (far enough that the arm can still
lean the rod towards itself over the middle of the bin); the tray stands on the
floor to the arm's left (+y). The sensors ride on the flange (eye in hand), both looking along
the flange z like the suction rod between them: the scanner ``laser_offset`` to one side, the
camera ``camera_offset`` to the other, along the flange y (:attr:`PelletBinCell.T_flange_laser`,
:attr:`PelletBinCell.T_flange_camera`: the true mounting, a degree or so off nominal, for
calibration ground truth only; a pipeline must calibrate them).

- :meth:`PelletBinCell.scan` sweeps the laser line (along world x) across the bin along y,
  moving the arm kinematically, and reports each profile's flange pose from the arm's
  kinematics with the points in the laser frame.
- :meth:`PelletBinCell.photo` images the bin from one fixed pose above it (the arm's home).
- :meth:`PelletBinCell.pick` approaches along an estimated surface normal, seals (or fails to,
  :class:`~manipercept.sim.grippers.SuctionGripper`), lifts out, places oriented in a tray slot.
- :meth:`PelletBinCell.truth` gives each pellet's pose and its visible fraction in the photo.

Rays on pellets are cast exactly (:class:`~manipercept.sim.rays.ExactRays`): PyBullet's ray
test on a convex shape stops when GJK comes within 1 mm of it, so on a 6 mm cylinder its hits
lie 0-1 mm off the surface depending on the angle, ten times the scanner's noise, and the
receiver check and the cup's seal test would inherit the error. The sweep, the visibility truth
and the cup's probe rays all cast on :attr:`PelletBinCell.rays`.

Settled pellets are put to sleep (PyBullet never deactivates bodies itself here): a heap that
keeps being simulated costs about 6 ms a step at 125 pellets, a sleeping one under 1 ms, and
anything that touches a sleeping pellet wakes it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated

import numpy as np
import pybullet as p
from scipy.spatial.transform import Rotation

from manipercept.core.camera import CameraIntrinsics
from manipercept.core.config import Range, require_order
from manipercept.core.se3 import apply, invert, make_T
from manipercept.sim.camera import LightingConfig, RGBDCamera
from manipercept.sim.grippers import SuctionConfig, SuctionGripper, SuctionResult
from manipercept.sim.laser import LaserProfileScanner
from manipercept.sim.noise import ImageNoiseConfig
from manipercept.sim.rays import EXACT_GROUP, ExactRays
from manipercept.sim.robot import Arm, ArmConfig, UnreachableError
from manipercept.sim.textures import apply_texture, texture_image
from manipercept.sim.world import T_to_pose, World

PELLET_RGBA = (0.05, 0.05, 0.055, 1.0)
STEEL_RGB = (0.62, 0.63, 0.66)
TRAY_RGBA = (0.25, 0.35, 0.55, 1.0)
# Flange (and tool) z pointing down, x along the world -x: the iiwa's own rest orientation, which
# leaves its last joint mid-range (with x along +x it sits near its limit).
TOOL_DOWN = np.diag([-1.0, 1.0, -1.0])
_STILL_SPEED = 0.01  # m/s: a heap whose pellets all move slower than this has settled
_STILL_CHECK_STEPS = 12  # how often (physics steps) to check whether the pellets are still
_JOINT_SPEED = 1.5  # rad/s: the fastest any joint turns in a pick's motions


@dataclass(frozen=True)
class PelletBinSceneConfig:
    """Attributes (lengths in metres, angles in degrees; a pair is a (min, max) range drawn
    uniformly per episode or per pellet):

    num_pellets: pellets dropped into the bin (the paper's bins hold 125).
    pellet_radius, pellet_radius_spread: radius 6 mm, each pellet within +- 0.5 mm of it.
    pellet_height: (min, max) pellet height (14-17 mm).
    pellet_density: kg/m^3 (a plastic pellet weighs about 2 g).
    pellet_friction, pellet_rolling_friction: PyBullet lateral and rolling friction; rolling
        friction keeps lying pellets from rolling off the heap.
    solver_iterations: PyBullet's constraint solver iterations. At its default 50 a woken heap
        creeps (solver jitter, 0.42 mm mean and 3.9 mm at most in 0.5 s): the rod's approach
        wakes the pellets near it and the target slides 1 mm or more from under the cup. 100
        cut that to 0.10 / 0.60 mm, for 37 % more time per step of an awake heap.
    bin_center_xy: center of the bin on the floor.
    bin_inner_size: inner (x, y) size of the bin.
    bin_wall_height: wall height above the bin's inner floor.
    bin_wall_thickness, bin_floor_thickness: sheet thicknesses (thick enough that falling
        pellets do not tunnel through in one 1/240 s step).
    drop_radius: pellets are dropped within this radius of the drop center, so they heap.
    drop_center_jitter: the drop center lies within +- this of the bin center (per episode).
    drop_gap: each layer is released this far above the heap's top.
    pellets_per_layer: pellets dropped together before the heap settles briefly.
    camera_width, camera_height: image size in pixels (the paper's Basler: 2448 x 2048).
    camera_focal_px_2448: focal length at 2448 px width, scaled with the width; at
        ``photo_height`` the bin's rim fills about 90 % of the image.
    photo_height: the camera above the bin's inner floor in the photo pose (the arm's home).
    light_elevation_deg, light_level, ambient, specular: per-episode lighting ranges.
    image_noise: shot and read noise of the camera.
    scanner: the laser profile scanner's configuration (beams per profile, fan, baseline,
        noise, receiver check); the sweep casts its rays on :attr:`PelletBinCell.rays`.
    scan_profiles: profiles in one sweep across the bin.
    scan_height: the laser above the bin's rim during the sweep.
    scan_margin: the sweep starts and ends this far beyond the inner walls.
    scan_sweeps: 1 sweeps across the bin once (the paper); 2 sweeps back with the head turned
        half round, so the scanner's receiver looks from the other side: a triangulation
        sensor's receiver shadows (beside the walls, in the heap's pits) fall on opposite sides
        in the two sweeps.
    laser_offset, laser_misalignment_deg: the scanner's true position on the flange and its
        (x, y, z) Euler rotation off the nominal axes, which are the flange's: the laser line
        along the flange x, the receiver along +y, away from the rod (its rays never pass it).
    laser_squint_deg, camera_squint_deg: lean of a sensor about the flange x; the laser leans
        toward the camera (their axes meet ~0.22 m out) so that both see one calibration board,
        the camera looks straight along the flange z (leaning, it would see the rod).
    camera_offset, camera_misalignment_deg: the same for the camera (nominally: image x along
        the flange x, looking along the flange z), on the other side of the rod.
    arm: the arm (a KUKA iiwa, as in the paper).
    suction: the suction rod: a 4 mm cup on a 10 cm rod (see :func:`default_suction`).
    approach_distance: the cup comes in along the normal from this far out.
    touch_standoff: the cup face stops this far short of the estimated surface point (the
        cup senses contact within ``suction.contact_distance``).
    rim_clearance: where the approach line enters the bin: this far above the rim.
    plan_clearance: metres the arm's links must keep from the bin at every waypoint of the
        approach, checked kinematically before the arm moves (a planner's check against the
        cell's known bin); closer, the pick is not tried ("arm near the bin"). The rod is
        Eq. 2's; beyond it, the wrist can meet the rim on approaches tilted toward a wall.
        None: no check (the arm moves and finds out).
    approach_speed: m/s along the approach and retreat lines.
    travel_speed: m/s of the flange between bin, tray and home.
    transfer_height: the cup above the floor while moving between bin and tray.
    tray_center_xy: center of the tray on the floor; its slots are laid out along its x (world x).
    tray_slots: (rows along y, columns along x) of slots.
    tray_pitch: (x, y) distance between slot centers.
    tray_rim_height: rim above the tray's floor.
    release_height: the pellet's lowest point above the tray floor when released.
    """

    num_pellets: Annotated[int, Range(1, 2000)] = 125
    pellet_radius: Annotated[float, Range(0.001, 0.1)] = 0.006
    pellet_radius_spread: Annotated[float, Range(0.0, 0.01)] = 0.0005
    pellet_height: Annotated[tuple[float, float], Range(0.001, 0.5)] = (0.014, 0.017)
    pellet_density: Annotated[float, Range(1.0, 100000.0)] = 1200.0
    pellet_friction: Annotated[float, Range(0.0, 10.0)] = 1.0
    pellet_rolling_friction: Annotated[float, Range(0.0, 10.0)] = 0.002
    solver_iterations: Annotated[int, Range(1, 10000)] = 100
    bin_center_xy: tuple[float, float] = (0.6, 0.0)
    bin_inner_size: Annotated[tuple[float, float], Range(0.01, 2.0)] = (0.22, 0.18)
    bin_wall_height: Annotated[float, Range(0.005, 1.0)] = 0.10
    bin_wall_thickness: Annotated[float, Range(0.001, 0.1)] = 0.008
    bin_floor_thickness: Annotated[float, Range(0.001, 0.1)] = 0.01
    drop_radius: Annotated[float, Range(0.0, 1.0)] = 0.03
    drop_center_jitter: Annotated[float, Range(0.0, 1.0)] = 0.02
    drop_gap: Annotated[float, Range(0.0, 1.0)] = 0.02
    pellets_per_layer: Annotated[int, Range(1, 10000)] = 25
    camera_width: Annotated[int, Range(16, 8192)] = 2448
    camera_height: Annotated[int, Range(16, 8192)] = 2048
    camera_focal_px_2448: Annotated[float, Range(10.0, 100000.0)] = 2800.0
    photo_height: Annotated[float, Range(0.05, 5.0)] = 0.40
    light_elevation_deg: Annotated[tuple[float, float], Range(0.0, 90.0)] = (40.0, 85.0)
    light_level: Annotated[tuple[float, float], Range(0.0, 1.0)] = (0.7, 1.0)
    ambient: Annotated[tuple[float, float], Range(0.0, 1.0)] = (0.3, 0.5)
    specular: Annotated[tuple[float, float], Range(0.0, 1.0)] = (0.3, 0.6)
    image_noise: ImageNoiseConfig = field(default_factory=ImageNoiseConfig)
    scanner: LaserProfileScanner = field(default_factory=lambda: LaserProfileScanner(
        num_points_per_profile=256, fov_rad=0.7, max_range=0.6, triangulation_baseline=0.1,
        range_noise_sigma=0.0001))
    scan_profiles: Annotated[int, Range(2, 100000)] = 300
    scan_height: Annotated[float, Range(0.01, 2.0)] = 0.25
    scan_margin: Annotated[float, Range(0.0, 1.0)] = 0.02
    scan_sweeps: Annotated[int, Range(1, 2)] = 2
    laser_offset: Annotated[tuple[float, float, float], Range(-1.0, 1.0)] = (0.0, 0.08, 0.03)
    laser_squint_deg: Annotated[float, Range(-90.0, 90.0)] = 20.0
    laser_misalignment_deg: Annotated[tuple[float, float, float], Range(-90.0, 90.0)] = (0.8, -0.5, 1.2)
    camera_offset: Annotated[tuple[float, float, float], Range(-1.0, 1.0)] = (0.0, -0.08, 0.02)
    camera_squint_deg: Annotated[float, Range(-90.0, 90.0)] = 0.0
    camera_misalignment_deg: Annotated[tuple[float, float, float], Range(-90.0, 90.0)] = (-0.6, 0.9, 0.4)
    arm: ArmConfig = field(default_factory=lambda: ArmConfig(model="iiwa"))
    suction: SuctionConfig = field(default_factory=lambda: default_suction())
    approach_distance: Annotated[float, Range(0.0, 1.0)] = 0.05
    touch_standoff: Annotated[float, Range(0.0, 0.1)] = 0.001
    rim_clearance: Annotated[float, Range(0.0, 1.0)] = 0.03
    plan_clearance: Annotated[float | None, Range(0.0, 1.0)] = 0.005
    approach_speed: Annotated[float, Range(0.001, 10.0)] = 0.1
    travel_speed: Annotated[float, Range(0.001, 10.0)] = 0.5
    transfer_height: Annotated[float, Range(0.0, 2.0)] = 0.25
    tray_center_xy: tuple[float, float] = (0.1, 0.45)
    tray_slots: Annotated[tuple[int, int], Range(1, 100)] = (5, 8)
    tray_pitch: Annotated[tuple[float, float], Range(0.001, 1.0)] = (0.03, 0.025)
    tray_rim_height: Annotated[float, Range(0.0, 1.0)] = 0.015
    release_height: Annotated[float, Range(0.0, 1.0)] = 0.005

    def __post_init__(self) -> None:
        require_order(self, ("pellet_radius_spread", "pellet_radius"), "pellet_height", "light_elevation_deg",
                      "light_level", "ambient", "specular")


def default_suction() -> SuctionConfig:
    """The pellet cup: radius 4 mm on a 10 cm rod, 15 deg tilt, 1.2 mm seal tolerance, 3 N.

    A 4 mm rim seals on a 5.5-6.5 mm top face with 1.5-2.5 mm to spare and on the side with a
    plane-fit residual of 0.76-0.97 mm (the rim dips below the cylinder's crown), under the
    1.2 mm the bellows absorb; 5 mm off the top's center the rim hangs over the edge. The paper
    adjusts approaches by at most 15 deg before the cup fails. 0.6 bar over the cup's area
    holds 3 N, far above a 2 g pellet, so a pellet is lost only when knocked off.
    """
    return SuctionConfig(cup_radius=0.004, cup_length=0.10, max_tilt_rad=float(np.radians(15.0)),
                         seal_tolerance=0.0012, contact_distance=0.004, vacuum_force_N=3.0, rim_rays=12, mass=0.03)


@dataclass(frozen=True)
class PelletScan:
    """One scan of the bin (one sweep of the laser scanner, or two); arrays per measured point unless noted.

    Attributes:
        points_laser: (N, 3) float64 noisy points in the laser frame of their profile.
        profile_index: (N,) int32 profile that measured each point.
        T_world_flange: (P, 4, 4) flange pose of each profile, from the arm's kinematics.
        stamp: world time of the sweep, seconds.
        hit_body_ids: (N,) int32 truth: the body each point lies on.
        beam_index: (N,) int32 beam within its profile (0 = most negative laser x).
        points_laser_true: (N, 3) float64 truth: noise-free points.
        num_receiver_shadowed: truth: laser spots the receiver could not see (dropped).
    """

    points_laser: np.ndarray
    profile_index: np.ndarray
    T_world_flange: np.ndarray
    stamp: float
    hit_body_ids: np.ndarray
    beam_index: np.ndarray
    points_laser_true: np.ndarray
    num_receiver_shadowed: int


@dataclass(frozen=True)
class PelletPhoto:
    """One camera image of the bin from the photo pose.

    Attributes:
        color: (H, W, 3) uint8 RGB with image noise.
        T_world_flange: (4, 4) flange pose from the arm's kinematics (the same every photo).
        stamp: world time, seconds.
        instance_mask: (H, W) int32 truth: body id per pixel, -1 for nothing.
    """

    color: np.ndarray
    T_world_flange: np.ndarray
    stamp: float
    instance_mask: np.ndarray


@dataclass(frozen=True)
class PelletTruth:
    """Ground truth of one pellet in the bin.

    Attributes:
        body_id: PyBullet body id.
        center: (3,) world center (the centroid).
        axis: (3,) unit axis in the world (sign arbitrary: the pellet is symmetric).
        radius, height: size in metres.
        visible_fraction: fraction of the surface facing the photo camera that is not hidden.
    """

    body_id: int
    center: np.ndarray
    axis: np.ndarray
    radius: float
    height: float
    visible_fraction: float


@dataclass(frozen=True)
class PickOutcome:
    """How one pick and place ended.

    Attributes:
        success: the pellet lies in the tray.
        cause: "ok", "unreachable" (no continuous joint path), "arm near the bin" (the planned
            approach brings the arm within ``plan_clearance`` of the bin; not tried), "collision"
            (arm or rod touched the bin), "suction: <cause>" (no seal: tilt, seal, no_contact, load, static, see
            :class:`~manipercept.sim.grippers.SuctionResult`), "dropped" (lost on the way) or
            "missed tray" (released but not in the tray).
        body_id: the pellet the cup held (None if it held nothing).
        suction: the suction result (None if the cup never reached the surface).
        axis_error_rad: angle between the placed pellet's axis and the intended one (the
            tray's x after a side grasp, vertical after a grasp on a flat face); NaN unless
            placed.
        cycle_s: simulated seconds from leaving home to being back.
    """

    success: bool
    cause: str
    body_id: int | None = None
    suction: SuctionResult | None = None
    axis_error_rad: float = float("nan")
    cycle_s: float = 0.0


class _Collision(Exception):
    """The arm or the rod touched the bin during a motion."""


def sensor_mount(offset: tuple[float, float, float], squint_deg: float = 0.0,
                 misalignment_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """T_flange_sensor of a sensor at ``offset`` on the flange: nominally the flange's own axes
    turned by ``squint_deg`` about the flange x (the camera and the laser lean toward each other,
    so that both see one spot of a calibration board), then by ``misalignment_deg`` ((x, y, z)
    Euler). Without a misalignment it is the mounting drawing, e.g. a calibration's first
    guess: ``sensor_mount(scene.laser_offset, scene.laser_squint_deg)``."""
    squint = Rotation.from_euler("x", squint_deg, degrees=True)
    return make_T((squint * Rotation.from_euler("xyz", misalignment_deg, degrees=True)).as_matrix(), offset)


def _unit(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def _surface_samples() -> tuple[np.ndarray, np.ndarray]:
    """(200, 3) points and normals on a cylinder of radius 1, height 1, axis z: a fixed pattern.

    Split by area at the nominal size (side : caps = h : r = 144 : 56); kept off the rims,
    where the normal is ambiguous.
    """
    angles = np.linspace(0.0, 2 * np.pi, 16, endpoint=False)
    rows = np.linspace(-0.45, 0.45, 9)
    theta = (angles[None, :] + (np.arange(9)[:, None] % 2) * np.pi / 16).ravel()  # staggered rows
    z = np.repeat(rows, 16)
    side = np.column_stack([np.cos(theta), np.sin(theta), z])
    side_normals = np.column_stack([np.cos(theta), np.sin(theta), np.zeros_like(z)])
    k = np.arange(28)
    rho, phi = 0.92 * np.sqrt((k + 0.5) / 28), k * np.pi * (3.0 - np.sqrt(5.0))  # sunflower disc
    disc = np.column_stack([rho * np.cos(phi), rho * np.sin(phi)])
    caps = [np.column_stack([disc, np.full(28, sign * 0.5)]) for sign in (1.0, -1.0)]
    cap_normals = [np.tile([0.0, 0.0, sign], (28, 1)) for sign in (1.0, -1.0)]
    return np.vstack([side, *caps]), np.vstack([side_normals, *cap_normals])


_SAMPLES_UNIT, _NORMALS_UNIT = _surface_samples()


class PelletBinCell:
    """The simulated cell of one episode; the world's seed draws the heap, sizes and lighting.

    Args:
        world: an empty world.
        config: the scene.

    Attributes:
        arm, gripper: the iiwa and its suction rod.
        camera: the eye-in-hand camera (true intrinsics in ``camera.intrinsics``).
        scanner: the laser scanner's configuration (replace it to change the next scan).
        T_flange_laser, T_flange_camera: true sensor mounting (calibration ground truth only).
        home: (7,) joint angles of the photo pose, where the arm waits.
        bin_ids: the bin's floor and walls; tray_ids: the tray's floor and rims.
        pellet_ids: every pellet added, in the bin or not.
        rays: exact ray casts on the pellets, the bin's and tray's boxes and the floor (the
            scanner's, the cup's and the truth's). The arm and the rod are not in its scene
            (:meth:`ExactRays.cast`): the sensors' rays never meet them (the rod hangs 8 cm
            beside the laser's fan, on the side away from its receiver, and outside the
            camera's view from the photo pose; the arm is behind both). The cup's few probe
            rays (:meth:`ExactRays.ray_test`) may meet anything.
    """

    def __init__(self, world: World, config: PelletBinSceneConfig | None = None) -> None:
        self.world = world
        self.config = cfg = config or PelletBinSceneConfig()
        self._c = world.client
        rng = world.rng
        p.setPhysicsEngineParameter(numSolverIterations=cfg.solver_iterations, physicsClientId=self._c)
        floor_id = world.add_plane()
        self.floor_z = cfg.bin_floor_thickness
        self.rim_z = self.floor_z + cfg.bin_wall_height
        self._boxes: list[tuple[int, np.ndarray, np.ndarray]] = []
        self.bin_ids = self._add_bin(rng)
        self.tray_ids = self._add_tray()
        self.pellet_ids: list[int] = []
        self.T_flange_laser = sensor_mount(cfg.laser_offset, cfg.laser_squint_deg, cfg.laser_misalignment_deg)
        self.T_flange_camera = sensor_mount(cfg.camera_offset, cfg.camera_squint_deg, cfg.camera_misalignment_deg)
        self.scanner = cfg.scanner
        self.rays = ExactRays(world, self.pellet_ids, floor_id, self._boxes)

        self.arm = Arm(world, cfg.arm)
        self.gripper = SuctionGripper(world, self.arm, cfg.suction, ray_test=self.rays.ray_test)
        # Home: the camera centered above the bin, image x along the bin's long side.
        T_world_camera = make_T(TOOL_DOWN, [*cfg.bin_center_xy, self.floor_z + cfg.photo_height])
        home = self.arm.solve_ik(T_world_camera, self.T_flange_camera)
        if home is None:
            raise UnreachableError("the photo pose above the bin is out of the arm's reach")
        self.home = home
        self._teleport_arm(home)
        self.camera = RGBDCamera(self._camera_intrinsics(), self.arm.T_world_flange() @ self.T_flange_camera,
                                 near=0.05, far=2.0, image_noise=cfg.image_noise, lighting=self._draw_lighting(rng))
        self.camera.attach(self.arm.body_id, self.arm.flange_link, self.T_flange_camera)
        self._drop_heap(rng)
        self._steps_to_check = _STILL_CHECK_STEPS
        world.add_before_step(self._sleep_when_still)

    # -- scene -----------------------------------------------------------------------------------
    def _camera_intrinsics(self) -> CameraIntrinsics:
        cfg = self.config
        f = cfg.camera_focal_px_2448 * cfg.camera_width / 2448.0
        K = np.array([[f, 0.0, (cfg.camera_width - 1) / 2], [0.0, f, (cfg.camera_height - 1) / 2], [0.0, 0.0, 1.0]])
        return CameraIntrinsics(K, cfg.camera_width, cfg.camera_height)

    def _draw_lighting(self, rng: np.random.Generator) -> LightingConfig:
        cfg = self.config
        elevation = np.radians(rng.uniform(*cfg.light_elevation_deg))
        azimuth = rng.uniform(-np.pi, np.pi)
        level = rng.uniform(*cfg.light_level)
        ambient = rng.uniform(*cfg.ambient)
        return LightingConfig(direction=(np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
                                         np.sin(elevation)),
                              color=(level, level, level), ambient=ambient, diffuse=1.0 - ambient,
                              specular=rng.uniform(*cfg.specular))

    def _add_bin(self, rng: np.random.Generator) -> list[int]:
        cfg, world = self.config, self.world
        hx, hy = cfg.bin_inner_size[0] / 2, cfg.bin_inner_size[1] / 2
        cx, cy = cfg.bin_center_xy
        t, wall_top = cfg.bin_wall_thickness, self.rim_z
        boxes = [([hx + t, hy + t, self.floor_z / 2], [cx, cy, self.floor_z / 2])]
        for dx, dy, sx, sy in ((1, 0, t / 2, hy + t), (-1, 0, t / 2, hy + t), (0, 1, hx + t, t / 2),
                               (0, -1, hx + t, t / 2)):
            boxes.append(([sx, sy, wall_top / 2], [cx + dx * (hx + t / 2), cy + dy * (hy + t / 2), wall_top / 2]))
        # Brushed steel: fine, faint grain. Its highlight is the light's specular term
        # (TinyRenderer ignores a shape's specular colour).
        steel = texture_image(rng, STEEL_RGB, size=256, grain_px=0.8, contrast=0.08)
        ids = []
        for half_extents, center in boxes:
            body = self._add_static_box(half_extents, center, (1.0, 1.0, 1.0, 1.0), "bin")
            apply_texture(world, body, steel)
            ids.append(body)
        return ids

    def _add_tray(self) -> list[int]:
        cfg = self.config
        rows, cols = cfg.tray_slots
        hx, hy = cols * cfg.tray_pitch[0] / 2, rows * cfg.tray_pitch[1] / 2
        cx, cy = cfg.tray_center_xy
        t, floor = 0.005, 0.01
        rim_top = floor + cfg.tray_rim_height
        boxes = [([hx + t, hy + t, floor / 2], [cx, cy, floor / 2])]
        for dx, dy, sx, sy in ((1, 0, t / 2, hy + t), (-1, 0, t / 2, hy + t), (0, 1, hx + t, t / 2),
                               (0, -1, hx + t, t / 2)):
            boxes.append(([sx, sy, rim_top / 2], [cx + dx * (hx + t / 2), cy + dy * (hy + t / 2), rim_top / 2]))
        ids = [self._add_static_box(half_extents, center, TRAY_RGBA, "tray") for half_extents, center in boxes]
        self._tray_floor_z, self._tray_rim_z, self._tray_half = floor, rim_top, np.array([hx, hy])
        return ids

    def _add_static_box(self, half_extents: list[float], center: list[float], rgba: tuple[float, ...],
                        label: str) -> int:
        body = self.world.add_box(half_extents, make_T(None, center), mass=0.0, color=rgba, label=label)
        del self.world.objects[body]  # scenery, not something to detect
        self._boxes.append((body, np.asarray(center, dtype=np.float64), np.asarray(half_extents, dtype=np.float64)))
        return body

    def add_pellet(self, T_world_pellet: np.ndarray, radius: float, height: float) -> int:
        """Adds one pellet (axis along its z) and registers it with label "pellet"; returns its id.

        A maximal-coordinates rigid body: cheaper to simulate than a one-link multibody, and it
        can be put to sleep.
        """
        cfg, kwargs = self.config, {"physicsClientId": self._c}
        col = p.createCollisionShape(p.GEOM_CYLINDER, radius=radius, height=height, **kwargs)
        vis = p.createVisualShape(p.GEOM_CYLINDER, radius=radius, length=height, rgbaColor=PELLET_RGBA, **kwargs)
        mass = cfg.pellet_density * np.pi * radius**2 * height
        position, quat = T_to_pose(T_world_pellet)
        body = p.createMultiBody(mass, col, vis, position, quat, useMaximalCoordinates=True, **kwargs)
        p.changeDynamics(body, -1, lateralFriction=cfg.pellet_friction, rollingFriction=cfg.pellet_rolling_friction,
                         **kwargs)
        p.setCollisionFilterGroupMask(body, -1, EXACT_GROUP, -1, **kwargs)
        self.world.register(body, "pellet", "cylinder", {"radius": float(radius), "height": float(height)})
        self.pellet_ids.append(body)
        return body

    def _drop_heap(self, rng: np.random.Generator) -> None:
        """Drops the pellets layer after layer over one spot, so they heap, and settles them."""
        cfg = self.config
        center = np.asarray(cfg.bin_center_xy) + rng.uniform(-cfg.drop_center_jitter, cfg.drop_center_jitter, 2)
        top = self.floor_z
        for start in range(0, cfg.num_pellets, cfg.pellets_per_layer):
            count = min(cfg.pellets_per_layer, cfg.num_pellets - start)
            for i in range(count):
                distance, angle = cfg.drop_radius * np.sqrt(rng.uniform()), rng.uniform(0.0, 2 * np.pi)
                xy = center + distance * np.array([np.cos(angle), np.sin(angle)])
                # Staggered in height; pellets that start touching are pushed apart gently (none
                # moves faster than its fall, about 1 m/s).
                z = top + cfg.drop_gap + cfg.drop_gap * i / count
                radius = cfg.pellet_radius + rng.uniform(-cfg.pellet_radius_spread, cfg.pellet_radius_spread)
                R = Rotation.random(random_state=rng).as_matrix()
                self.add_pellet(make_T(R, [*xy, z]), radius, rng.uniform(*cfg.pellet_height))
            self.world.step(36)
            top = max(self.world.pose(b)[2, 3] for b in self.pellet_ids)
        self.settle()

    # -- state -----------------------------------------------------------------------------------
    def settle(self, max_s: float = 2.0) -> None:
        """Steps until every pellet is still (or ``max_s`` passed), then puts them to sleep."""
        for _ in range(int(round(max_s / (_STILL_CHECK_STEPS * self.world.time_step)))):
            self.world.step(_STILL_CHECK_STEPS)
            if self._pellets_still():
                break
        self._sleep_pellets()

    def _loose_pellets(self) -> list[int]:
        held = self.gripper.held[0] if self.gripper.held else None
        return [b for b in self.pellet_ids if b != held]

    def _pellets_still(self) -> bool:
        speeds = [np.linalg.norm(p.getBaseVelocity(b, physicsClientId=self._c)[0]) for b in self._loose_pellets()]
        return bool(max(speeds, default=0.0) < _STILL_SPEED)

    def _sleep_pellets(self) -> None:
        for body in self._loose_pellets():
            p.changeDynamics(body, -1, activationState=p.ACTIVATION_STATE_SLEEP, physicsClientId=self._c)

    def _sleep_when_still(self, world: World) -> None:
        """Before-step hook: puts the pellets back to sleep once a disturbance has died down.

        All at once: PyBullet wakes a whole contact island if any body in it is awake.
        """
        self._steps_to_check -= 1
        if self._steps_to_check <= 0:
            self._steps_to_check = _STILL_CHECK_STEPS
            if self._pellets_still():
                self._sleep_pellets()

    def in_bin(self, body_id: int) -> bool:
        """The body's center lies inside the bin's walls and below its rim."""
        cfg = self.config
        position = self.world.pose(body_id)[:3, 3]
        inside = np.abs(position[:2] - np.asarray(cfg.bin_center_xy)) < np.asarray(cfg.bin_inner_size) / 2
        return bool(np.all(inside) and self.floor_z <= position[2] <= self.rim_z)

    def in_tray(self, body_id: int) -> bool:
        """The body's center lies inside the tray's rims and below their top."""
        position = self.world.pose(body_id)[:3, 3]
        inside = np.abs(position[:2] - np.asarray(self.config.tray_center_xy)) < self._tray_half
        return bool(np.all(inside) and self._tray_floor_z <= position[2] <= self._tray_rim_z + 0.01)

    def swap_tray(self) -> int:
        """Takes the full tray away and puts an empty one in its place (the pellets on it go to a
        shelf far from the cell, where they stay still); returns how many went."""
        full = [b for b in self.pellet_ids if self.in_tray(b)]
        for k, body in enumerate(full):
            p.resetBasePositionAndOrientation(body, [5.0 + 0.03 * (k % 30), 0.03 * (k // 30), 0.01], [0, 0, 0, 1],
                                              physicsClientId=self._c)
            p.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0], physicsClientId=self._c)
        return len(full)

    def bin_pellets(self) -> list[int]:
        """Ids of the pellets in the bin now."""
        return [b for b in self.pellet_ids if self.in_bin(b)]

    def heap_height(self) -> float:
        """Height of the heap's highest pellet point above the bin's inner floor, metres."""
        tops = []
        for body in self.bin_pellets():
            T, size = self.world.pose(body), self.world.objects[body].size
            axis_z = abs(T[2, 2])
            tops.append(T[2, 3] + axis_z * size["height"] / 2 + np.sqrt(1.0 - axis_z**2) * size["radius"])
        return max(tops, default=self.floor_z) - self.floor_z

    def _teleport_arm(self, q: np.ndarray) -> None:
        """Sets the arm to ``q`` kinematically with the rod on its mount (``Arm.reset_joints``
        alone leaves the rod behind, for its mount constraint to drag across the bin)."""
        self.arm.reset_joints(q)
        self.gripper.reset_to_mount()

    # -- sensors ---------------------------------------------------------------------------------
    def scan(self, rng: np.random.Generator) -> PelletScan:
        """Sweeps the laser line (along the bin's long side) across the bin, and back with the
        head turned half round when ``scan_sweeps`` is 2; returns to home.

        The arm is set kinematically to each profile's IK solution (no physics step, so the heap
        is untouched); the flange pose reported is the arm's forward kinematics there. All
        profiles are cast in one batch on :attr:`rays` (exact on the pellets, see the module's
        notes).

        Args:
            rng: source of the range noise.
        """
        cfg, arm = self.config, self.arm
        half = cfg.bin_inner_size[1] / 2 + cfg.scan_margin
        laser_y = np.linspace(cfg.bin_center_xy[1] - half, cfg.bin_center_xy[1] + half, cfg.scan_profiles)
        laser_z = self.rim_z + cfg.scan_height
        # Program the flange with the nominal mounting, as a robot program would: the laser
        # looking straight down, whatever its lean on the flange.
        T_laser_flange = invert(sensor_mount(cfg.laser_offset, cfg.laser_squint_deg))
        half_turn = np.diag([-1.0, -1.0, 1.0])  # about the vertical
        sweeps = [(TOOL_DOWN, laser_y), (half_turn @ TOOL_DOWN, laser_y[::-1])][:cfg.scan_sweeps]
        poses = []
        for R_world_laser, path_y in sweeps:
            for y in path_y:
                T_world_flange = make_T(R_world_laser, [cfg.bin_center_xy[0], y, laser_z]) @ T_laser_flange
                q = arm.solve_ik(T_world_flange)
                if q is None:
                    raise UnreachableError(f"scan pose at laser y = {y:.3f} is out of reach")
                self._teleport_arm(q)
                poses.append(arm.T_world_flange())
        T_world_flange = np.array(poses)
        sim = self.scanner.scan(self.world, T_world_flange @ self.T_flange_laser, rng, caster=self.rays.cast)
        self._teleport_arm(self.home)
        return PelletScan(points_laser=sim.scan.points_sensor, profile_index=sim.profile_index,
                          T_world_flange=T_world_flange, stamp=sim.scan.stamp, hit_body_ids=sim.hit_body_ids,
                          beam_index=sim.beam_index, points_laser_true=sim.points_sensor_true,
                          num_receiver_shadowed=sim.num_receiver_shadowed)

    def photo(self, rng: np.random.Generator) -> PelletPhoto:
        """The camera's image from the photo pose (the arm is set there kinematically).

        Args:
            rng: source of the image noise.
        """
        self._teleport_arm(self.home)
        capture = self.camera.capture(self.world, rng)
        assert capture.instance_mask is not None  # the camera renders segmentation
        return PelletPhoto(color=capture.frame.color, T_world_flange=self.arm.T_world_flange(),
                           stamp=capture.frame.stamp, instance_mask=capture.instance_mask)

    def truth(self) -> list[PelletTruth]:
        """Pose, size and visible fraction of every pellet in the bin.

        The visible fraction: of ~200 fixed sample points on the pellet's surface, those whose
        normal faces the photo camera, the share whose ray from the camera center first hits
        this pellet within 1 mm of the point (on :attr:`rays`: the arm stays behind the camera).
        """
        bodies = self.bin_pellets()
        if not bodies:
            return []
        camera = (self.arm.forward_kinematics(self.home) @ self.T_flange_camera)[:3, 3]
        poses = [self.world.pose(b) for b in bodies]
        sizes = [self.world.objects[b].size for b in bodies]
        points, owners = [], []
        for i, (T, size) in enumerate(zip(poses, sizes)):
            scale = np.array([size["radius"], size["radius"], size["height"]])
            points_world = apply(T, _SAMPLES_UNIT * scale)
            normals_world = _NORMALS_UNIT @ T[:3, :3].T
            facing = np.einsum("ij,ij->i", normals_world, camera - points_world) > 0.0
            points.append(points_world[facing])
            owners.append(np.full(int(facing.sum()), i))
        points_all, owner = np.vstack(points), np.concatenate(owners)
        rays = points_all - camera
        # Run each ray 2 mm past its point so the point's own surface is always reached.
        ends = points_all + 0.002 * rays / np.linalg.norm(rays, axis=1, keepdims=True)
        hits = self.rays.cast(np.repeat(camera[None], len(points_all), axis=0), ends)
        seen = (hits.body == np.asarray(bodies)[owner]) & (np.linalg.norm(hits.point - points_all, axis=1) <= 0.001)
        facing_count = np.bincount(owner, minlength=len(bodies))
        seen_count = np.bincount(owner, weights=seen.astype(np.float64), minlength=len(bodies))
        return [PelletTruth(body_id=b, center=T[:3, 3].copy(), axis=T[:3, 2].copy(), radius=size["radius"],
                            height=size["height"], visible_fraction=float(seen_count[i] / max(facing_count[i], 1)))
                for i, (b, T, size) in enumerate(zip(bodies, poses, sizes))]

    # -- manipulation ----------------------------------------------------------------------------
    def pick(self, position: np.ndarray, approach_normal: np.ndarray, axis: np.ndarray,
             tray_slot: int) -> PickOutcome:
        """Picks the pellet at an estimated surface point and places it oriented in a tray slot.

        The cup's axis points along ``-approach_normal`` and its x along ``axis`` (as in the
        paper: gripper z on the approach normal, x on the pellet's axis). It comes in along the
        normal line from above the rim, the last ``approach_distance`` included, stops
        ``touch_standoff`` short of the point, switches the vacuum on, retreats along the same
        line and carries the pellet to the slot with the cup pointing down, its x along the
        tray's x: a pellet grasped on its side lies along the tray's x, one grasped on a flat
        face stands upright. Any contact of the arm or rod with the bin ends the pick
        ("collision"; the arm is then recovered to home kinematically).

        Args:
            position: (3,) world point on the pellet's surface.
            approach_normal: (3,) world outward surface normal there.
            axis: (3,) world pellet axis estimate.
            tray_slot: slot index, row-major over ``tray_slots`` (taken modulo their number).
        """
        world, arm, cup, cfg = self.world, self.arm, self.gripper, self.config
        t0 = world.time
        normal = _unit(approach_normal)
        R_grasp = self._grasp_rotation(normal, _unit(axis))
        side_grasp = abs(R_grasp[:, 2] @ _unit(axis)) < np.cos(np.radians(45.0))
        try:
            q_in = self._plan_approach(np.asarray(position, dtype=np.float64), normal, R_grasp)
            if cfg.plan_clearance is not None and not arm.path_keeps_clear(q_in, self.bin_ids, cfg.plan_clearance):
                return PickOutcome(False, "arm near the bin", cycle_s=world.time - t0)
            q_place = self._plan_place(tray_slot, side_grasp, q_in[0])
        except UnreachableError:
            return PickOutcome(False, "unreachable", cycle_s=world.time - t0)

        result, body = None, None
        try:
            self._follow(q_in[:1], cfg.travel_speed)  # to the entry above the rim
            self._follow(q_in[1:], cfg.approach_speed)  # in along the normal line
            result = cup.activate(world)
            if not result.success:
                self._follow(q_in[-2::-1], cfg.approach_speed)
                self._follow([self.home], cfg.travel_speed)
                self.settle(0.5)
                return PickOutcome(False, f"suction: {result.cause}", suction=result, cycle_s=world.time - t0)
            body = result.body_id
            assert body is not None  # a seal holds a body
            arm.dwell(world, 0.1)  # let the seal form before pulling
            self._follow(q_in[-2::-1], cfg.approach_speed)
            self._follow(q_place, cfg.travel_speed)
            cause = "dropped" if cup.held is None else "ok"
            cup.release()
            arm.dwell(world, 0.3)
            self._follow([q_place[0], self.home], cfg.travel_speed)
        except _Collision:
            cup.release()
            self._teleport_arm(self.home)
            self.settle(0.5)
            return PickOutcome(False, "collision", body, result, cycle_s=world.time - t0)
        self.settle(0.5)
        if cause == "ok" and not self.in_tray(body):
            cause = "missed tray"
        if cause != "ok":
            return PickOutcome(False, cause, body, result, cycle_s=world.time - t0)
        intended = np.array([1.0, 0.0, 0.0]) if side_grasp else np.array([0.0, 0.0, 1.0])
        error = float(np.arccos(np.clip(abs(world.pose(body)[:3, 2] @ intended), 0.0, 1.0)))
        return PickOutcome(True, "ok", body, result, error, world.time - t0)

    def _grasp_rotation(self, normal: np.ndarray, axis: np.ndarray) -> np.ndarray:
        """R_world_tcp: z into the surface, x along the pellet's axis (on a flat face: as near
        the resting tool's x as the normal allows), its sign nearest the resting tool's x so the
        wrist does not turn half round (cup and pellet look the same either way)."""
        z, rest_x = -normal, TOOL_DOWN[:, 0]
        x = axis - (axis @ z) * z
        if np.linalg.norm(x) < 0.5:  # the axis is along the normal: a flat face
            x = rest_x - (rest_x @ z) * z
            if np.linalg.norm(x) < 1e-3:
                x = TOOL_DOWN[:, 1] - (TOOL_DOWN[:, 1] @ z) * z
        x = _unit(x)
        if x @ rest_x < 0.0:
            x = -x
        return np.column_stack([x, np.cross(z, x), z])

    def _plan_approach(self, position: np.ndarray, normal: np.ndarray, R_grasp: np.ndarray) -> list[np.ndarray]:
        """Joint angles along the approach line, from above the rim to the touch pose.

        Raises:
            UnreachableError: a pose has no IK solution, or consecutive ones are far apart in
                joint space (the wrist would flip between them).
        """
        cfg = self.config
        touch = cfg.touch_standoff
        # Where the normal line rises rim_clearance above the rim (at least approach_distance out;
        # a line too flat to clear the rim within 30 cm comes in through a wall: a collision).
        entry = float(np.clip((self.rim_z + cfg.rim_clearance - position[2]) / max(normal[2], 1e-3),
                              touch + cfg.approach_distance, 0.3))
        distances = np.concatenate([np.arange(entry, touch + cfg.approach_distance, -0.02),
                                    [touch + cfg.approach_distance, touch]])
        poses = [make_T(R_grasp, position + d * normal) for d in distances]
        return self.arm.solve_path(poses, self.gripper.T_flange_tcp, q_seed=self.home)

    def _plan_place(self, tray_slot: int, side_grasp: bool, q_seed: np.ndarray) -> list[np.ndarray]:
        """Joint angles above the tray slot, then at the release pose, starting near ``q_seed``."""
        cfg = self.config
        rows, cols = cfg.tray_slots
        row, col = divmod(tray_slot % (rows * cols), cols)
        slot = np.asarray(cfg.tray_center_xy) + np.array([(col - (cols - 1) / 2) * cfg.tray_pitch[0],
                                                          (row - (rows - 1) / 2) * cfg.tray_pitch[1]])
        # The pellet hangs below the cup by its nominal diameter (side) or height (flat face).
        hanging = 2 * cfg.pellet_radius if side_grasp else float(np.mean(cfg.pellet_height))
        release = make_T(TOOL_DOWN, [*slot, self._tray_floor_z + cfg.release_height + hanging])
        above = make_T(TOOL_DOWN, [*slot, cfg.transfer_height])
        return self.arm.solve_path([above, release], self.gripper.T_flange_tcp, q_seed=q_seed)

    def _follow(self, path: list[np.ndarray], speed: float) -> None:
        """Moves through joint waypoints, the flange at ``speed`` m/s; raises :class:`_Collision`
        at the first contact of the arm or the rod with the bin."""
        self.arm.follow_path(self.world, path, speed, _JOINT_SPEED, callback=self._check_collision)

    def _check_collision(self, _time: float) -> None:
        if self.arm.touches(self.bin_ids, carried=(self.gripper.body_id,)):
            raise _Collision

    def shake(self, rng: np.random.Generator, duration_s: float = 1.0, kicks: int = 5) -> None:
        """Shakes the bin: ``kicks`` random velocity impulses to every pellet in it over
        ``duration_s`` (a vibrating floor throws them up and sideways), then settles the heap."""
        world = self.world
        bodies = self.bin_pellets()
        steps = max(1, int(round(duration_s / kicks / world.time_step)))
        for _ in range(kicks):
            for body in bodies:
                # A sleeping body ignores a new velocity until something wakes it.
                p.changeDynamics(body, -1, activationState=p.ACTIVATION_STATE_WAKE_UP, physicsClientId=self._c)
                velocity = [rng.uniform(-0.15, 0.15), rng.uniform(-0.15, 0.15), rng.uniform(0.1, 0.3)]
                spin = rng.uniform(-5.0, 5.0, 3).tolist()
                p.resetBaseVelocity(body, velocity, spin, physicsClientId=self._c)
            world.step(steps)
        self.settle()
