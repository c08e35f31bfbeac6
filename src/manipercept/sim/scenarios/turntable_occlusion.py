"""Turntable cell of seed 001: a wide-baseline stereo pair watches a workpiece turned by a
positioner while a tool moves between the cameras and the workpiece (dynamic occlusion).

Layout (world frame, z up, metres): the positioner's turntable centre at the origin; its tilting
shaft runs along world x and tips the turntable ``tilt_deg`` towards the cameras; the workpiece
stands on the turntable's centre. The pair looks at the workpiece from ``standoff`` along -y,
``elevation_deg`` above the horizontal, the two cameras ``baseline`` apart and both aimed at the
turntable's axis (toed in, as the paper's rig focused on it), so the pipeline has to rectify.
A random-dot projector fixed midway between them lights the scene; a gripper-shaped tool rides a
kinematic path ``tool_depth`` in front of the workpiece, sweeping across the left camera's
line of sight to it.

Surface texture: TinyRenderer cannot map a texture onto a generated mesh without UVs, so the
workpiece and the tool carry a solid (3-D) texture: a value-noise volume fixed in the body's
frame, looked up at the surface point of every pixel (from the true depth and pose) and
multiplied into the rendered shading. It moves with the body, is the same in both views and
works for any mesh file, which is what inter-frame features and stereo matching need.

Motion: one full turn of the turntable in ``frames`` steps (phase "turn"), then for each of the
paper's pre-defined relative moves T1-T3 (Section 3.4: Euler angles about x, y, z and a
translation, in the camera frame) the positioner carries the workpiece to the moved pose and a
new model acquisition turns it through ``reacquire_turn_deg`` in ``reacquire_frames`` steps
(phases "T1", "T2", "T3"). A move is a rotation about the workpiece's initial centroid with the
left camera's axes plus the translation, so the object stays in view; the relative pose the
pipeline should measure is :meth:`TurntableEpisode.pose_change` (in the left camera frame).

Rendering: only the window the workpiece and the tool occupy is rendered (their bounding boxes
projected, plus a margin; the paper's objects fill at most 1000 x 1200 of 1920 x 1200), with the
principal point shifted into the window; the rest of the image is black, as the paper's images
with the background removed.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated

import cv2
import numpy as np
from scipy.ndimage import map_coordinates
from scipy.spatial.transform import Rotation

from manipercept.calibrate.chessboard import StereoCalibration
from manipercept.core.camera import CameraIntrinsics
from manipercept.core.config import ConfigRule, Range, require_order
from manipercept.core.progress import Progress
from manipercept.core.records import StereoFrame
from manipercept.core.se3 import invert, look_at, make_T, rotation_from_axis_angle
from manipercept.errors import InputError
from manipercept.sim.camera import LightingConfig, RGBDCamera
from manipercept.sim.noise import ImageNoiseConfig, apply_image_noise
from manipercept.sim.stereo import ProjectorConfig, dot_pattern, projector_light
from manipercept.sim.world import World, convex_hull_mesh, mesh_centroid

# The paper's pre-defined relative moves (Section 3.4): (Euler x, y, z in degrees, t in mm).
PAPER_MOVES: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "T1": ((0.0, 10.0, 0.0), (10.0, 0.0, 50.0)),
    "T2": ((0.0, 10.0, 0.0), (0.0, 0.0, 50.0)),
    "T3": ((0.0, 20.0, 0.0), (20.0, 0.0, 80.0)),
}
# Labels of the left instance mask.
MASK_NONE, MASK_WORKPIECE, MASK_TOOL, MASK_OTHER = 0, 1, 2, 3
SHAPES = ("box", "cylinder", "hexagon", "irregular")


@dataclass(frozen=True)
class TurntableSceneConfig:
    """Attributes:
    width, height: image size of both cameras (the paper's: 1920 x 1200); the field of view
        is the same at any size (focal length scaled with the width).
    focal_px_1920: focal length at 1920 px wide (the acA1920's 5.86 um pixels behind a 25 mm
        lens: 4266 px; the paper does not give the lens).
    baseline: distance of the two cameras, metres ("a large baseline"; the paper gives no
        number: 0.12 m, a third of the standoff, 19.5 deg of convergence; at 0.2 m the two
        views of a surface differ so much that block correlation accepts a third fewer points).
    standoff: distance of the rig's centre from the turntable's axis, metres.
    elevation_deg: the rig's viewing direction above the horizontal.
    frames: frames of the full turn (phase "turn").
    reacquire_frames: frames of each re-acquisition after a move (phases "T1"-"T3"); 0 = no moves.
    reacquire_turn_deg: how far the turntable turns during a re-acquisition.
    tilt_deg: the tilting shaft's angle: the turntable tipped towards the cameras.
    shapes: generated workpiece shapes to draw from (``SHAPES``).
    size_range: (min, max) largest extent of a generated workpiece, metres.
    extra_models: OBJ / STL / PLY mesh files (metres) or URDF files of one mesh link to draw the
        workpiece from instead of generated shapes.
    tool_depth: distance of the tool in front of the workpiece's centroid, along the left
        camera's line of sight.
    tool_amplitude: half the tool's lateral sweep, metres (it crosses the line of sight).
    tool_period_frames: frames of one sweep back and forth.
    texture_grain: cell of the solid texture's noise volume, metres.
    texture_contrast: standard deviation of the texture's brightness factor.
    projector: the random-dot projector (``strength`` 0 turns it off).
    image_noise: shot and read noise of both imagers.
    crop: render only the window the workpiece and the tool occupy.
    crop_margin_px: margin of that window around their projected bounding boxes, at 1920 px.
    near, far: clipping planes of the cameras, metres.
    """

    width: Annotated[int, Range(64, 4096)] = 960
    height: Annotated[int, Range(64, 4096)] = 600
    focal_px_1920: Annotated[float, Range(100.0, 100000.0)] = 4266.0
    baseline: Annotated[float, Range(0.01, 2.0)] = 0.12
    standoff: Annotated[float, Range(0.1, 5.0)] = 0.35
    elevation_deg: Annotated[float, Range(-60.0, 80.0)] = 20.0
    frames: Annotated[int, Range(4, 3600)] = 72
    reacquire_frames: Annotated[int, Range(0, 3600)] = 24
    reacquire_turn_deg: Annotated[float, Range(0.0, 360.0)] = 120.0
    tilt_deg: Annotated[float, Range(-60.0, 60.0)] = 25.0
    shapes: tuple[str, ...] = SHAPES
    size_range: Annotated[tuple[float, float], Range(0.01, 0.2)] = (0.025, 0.06)
    extra_models: tuple[str, ...] = ()
    tool_depth: Annotated[float, Range(0.0, 1.0)] = 0.07
    tool_amplitude: Annotated[float, Range(0.0, 0.2)] = 0.012
    tool_period_frames: Annotated[int, Range(2, 10000)] = 36
    texture_grain: Annotated[float, Range(1e-4, 0.05)] = 0.0008
    texture_contrast: Annotated[float, Range(0.0, 1.0)] = 0.4
    projector: ProjectorConfig = field(default_factory=lambda: ProjectorConfig(strength=0.25, dot_density=0.08))
    image_noise: ImageNoiseConfig = field(default_factory=ImageNoiseConfig)
    crop: bool = True
    crop_margin_px: Annotated[int, Range(0, 1000)] = 16
    near: Annotated[float, Range(0.01, 10.0)] = 0.1
    far: Annotated[float, Range(0.02, 20.0)] = 2.0

    def __post_init__(self) -> None:
        require_order(self, "size_range", ("near", "far"))
        unknown = [s for s in self.shapes if s not in SHAPES]
        if unknown or not self.shapes:
            raise ConfigRule(("shapes",), f"shapes must name some of {', '.join(SHAPES)}, got {self.shapes}")
        if self.tool_depth >= self.standoff - self.near:
            raise ConfigRule(("tool_depth", "standoff"), f"tool_depth ({self.tool_depth}) must leave the tool in "
                             f"front of the cameras (standoff {self.standoff}, near {self.near})")

    def intrinsics(self) -> CameraIntrinsics:
        """The pinhole model of both cameras (ideal, principal point at the image centre)."""
        f = self.focal_px_1920 * self.width / 1920.0
        K = np.array([[f, 0.0, (self.width - 1) / 2.0], [0.0, f, (self.height - 1) / 2.0], [0.0, 0.0, 1.0]])
        return CameraIntrinsics(K, self.width, self.height)


@dataclass(frozen=True)
class TurntableTruth:
    """The truth of one frame.

    Attributes:
        T_world_workpiece: pose of the workpiece's object frame (its mesh's frame).
        T_world_tool: pose of the tool's mesh frame.
        T_world_left, T_world_right: camera poses (OpenCV axes).
        mask_left: (H, W) uint8 labels of the left image: MASK_NONE / MASK_WORKPIECE / MASK_TOOL
            / MASK_OTHER (turntable, shaft).
        window_left: (x0, y0, x1, y1) the rendered window of the left image.
        depth_left: (y1 - y0, x1 - x0) float32 true depth of the left image inside
            ``window_left`` (0 = nothing; nothing outside it), cropped to keep episodes small.
        turntable_deg: the turntable's angle.
    """

    T_world_workpiece: np.ndarray
    T_world_tool: np.ndarray
    T_world_left: np.ndarray
    T_world_right: np.ndarray
    mask_left: np.ndarray
    window_left: tuple[int, int, int, int]
    depth_left: np.ndarray
    turntable_deg: float


@dataclass(frozen=True)
class Mesh:
    """A triangle mesh: (V, 3) float64 vertices in metres in its object frame, (F, 3) faces."""

    vertices: np.ndarray
    faces: np.ndarray


@dataclass
class TurntableEpisode:
    """One simulated episode.

    Attributes:
        frames: the raw (unrectified) stereo pairs, grey uint8 (the acA1920-50gm is monochrome).
        truth: per frame.
        phases: per frame: "turn", "T1", "T2", "T3".
        workpiece_mesh, tool_mesh: in their object frames.
        workpiece_shape: the generated shape's name, or the model file's name.
        stereo_calibration: the rig as a perfect calibration would give it, with its
            rectification (what ``stereo/rectify.Rectifier`` takes).
        render_s: seconds spent rendering and texturing each frame (both views).
    """

    frames: list[StereoFrame]
    truth: list[TurntableTruth]
    phases: list[str]
    workpiece_mesh: Mesh
    tool_mesh: Mesh
    workpiece_shape: str
    stereo_calibration: StereoCalibration
    render_s: list[float]

    def pose_change(self, phase: str) -> np.ndarray:
        """T (4, 4) of the move into ``phase`` in the left camera frame: T_left_workpiece at the
        phase's first frame times the inverse of it at the episode's first frame."""
        first = self.phases.index(phase)
        return self._T_left_workpiece(first) @ invert(self._T_left_workpiece(0))

    def _T_left_workpiece(self, index: int) -> np.ndarray:
        truth = self.truth[index]
        return invert(truth.T_world_left) @ truth.T_world_workpiece


# -- meshes ---------------------------------------------------------------------------------
def hull_mesh(points: np.ndarray) -> Mesh:
    """The convex hull of ``points`` as an outward-oriented mesh centred on its centroid."""
    return Mesh(*convex_hull_mesh(points))


def _prism(sides: int, radius: float, height: float) -> np.ndarray:
    angles = np.arange(sides) * 2 * np.pi / sides
    ring = np.column_stack([radius * np.cos(angles), radius * np.sin(angles)])
    return np.vstack([np.column_stack([ring, np.full(sides, z)]) for z in (-height / 2, height / 2)])


def generated_workpiece(shape: str, size: float, rng: np.random.Generator) -> Mesh:
    """A workpiece of ``shape`` whose largest extent is about ``size`` metres."""
    if shape == "box":
        half = size / 2 * np.array([1.0, rng.uniform(0.6, 0.9), rng.uniform(0.5, 0.9)])
        points = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
    elif shape == "cylinder":
        points = _prism(40, size / 2 * rng.uniform(0.6, 0.9), size)
    elif shape == "hexagon":
        points = _prism(6, size / 2, size * rng.uniform(0.5, 0.9))
    else:
        directions = rng.normal(size=(40, 3))
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)
        points = directions * rng.uniform(0.7, 1.0, (40, 1)) * size / 2 * np.array([1.0, 0.8, 0.7])
    return hull_mesh(points)


def tool_mesh() -> Mesh:
    """A gripper: a vertical rod (the arm's flange above), a palm and two fingers, in one mesh
    (overlapping closed boxes); frame at its centroid, z up."""
    parts = [((0.002, 0.002, 0.022), (0.0, 0.0, 0.045)),  # rod
             ((0.009, 0.004, 0.003), (0.0, 0.0, 0.02)),  # palm
             ((0.0015, 0.003, 0.0085), (-0.0075, 0.0, 0.0085)),  # fingers
             ((0.0015, 0.003, 0.0085), (0.0075, 0.0, 0.0085))]
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
    vertices: list[np.ndarray] = []
    faces: list[np.ndarray] = []
    for half, center in parts:
        box = hull_mesh(corners * half)
        faces.append(box.faces + sum(map(len, vertices)))
        vertices.append(box.vertices + np.asarray(center))
    all_vertices, all_faces = np.vstack(vertices), np.vstack(faces)
    # Centred like every mesh here: PyBullet puts a mesh body's base frame at its centroid.
    return Mesh(all_vertices - mesh_centroid(all_vertices, all_faces), all_faces)


def load_model(path: str) -> Mesh:
    """A workpiece mesh from an OBJ / STL / PLY file, or the one mesh of a URDF's link, in metres.

    Raises:
        InputError: unknown file kind, unreadable or empty mesh, or a URDF without a mesh.
    """
    import open3d as o3d

    source = Path(path)
    scale = np.ones(3)
    if source.suffix.lower() == ".urdf":
        source, scale = _urdf_mesh(source)
    if source.suffix.lower() not in (".obj", ".stl", ".ply"):
        raise InputError(path, "extra model must be an OBJ, STL or PLY mesh or a URDF file")
    mesh = o3d.io.read_triangle_mesh(str(source))  # type: ignore[arg-type]  # the stubs say PathLike; it takes str
    vertices, faces = np.asarray(mesh.vertices) * scale, np.asarray(mesh.triangles, dtype=np.int64)
    if len(faces) == 0:
        raise InputError(path, "no triangles could be read from the mesh")
    return Mesh(vertices - mesh_centroid(vertices, faces), faces)


def _urdf_mesh(path: Path) -> tuple[Path, np.ndarray]:
    import xml.etree.ElementTree as ElementTree

    try:
        meshes = ElementTree.parse(path).getroot().findall(".//visual/geometry/mesh")
    except (OSError, ElementTree.ParseError) as error:
        raise InputError(path, f"cannot read the URDF ({error})") from None
    if len(meshes) != 1:
        raise InputError(path, f"URDF must have one visual mesh, it has {len(meshes)}")
    scale = np.array([float(s) for s in meshes[0].get("scale", "1 1 1").split()])
    return path.parent / meshes[0].get("filename", "").removeprefix("package://"), scale


# -- solid texture --------------------------------------------------------------------------
@dataclass(frozen=True)
class SolidTexture:
    """A value-noise volume in a body's frame: brightness factor of the surface at any point.

    Attributes:
        volume: (X, Y, Z) float32 factors around 1.
        origin: (3,) body-frame position of voxel (0, 0, 0), metres.
        cell: voxel size, metres.
    """

    volume: np.ndarray
    origin: np.ndarray
    cell: float

    @classmethod
    def around(cls, mesh: Mesh, cell: float, contrast: float, rng: np.random.Generator) -> SolidTexture:
        low, high = mesh.vertices.min(axis=0) - 2 * cell, mesh.vertices.max(axis=0) + 2 * cell
        shape = tuple(np.ceil((high - low) / cell).astype(int) + 1)
        noise = rng.standard_normal(shape).astype(np.float32)
        noise /= max(float(noise.std()), 1e-6)
        return cls(np.clip(1.0 + contrast * noise, 0.05, None).astype(np.float32), low, cell)

    def at(self, points: np.ndarray) -> np.ndarray:
        """(N,) factors at (N, 3) body-frame points (trilinear; 1 outside the volume)."""
        coordinates = ((points - self.origin) / self.cell).T
        return map_coordinates(self.volume, coordinates, order=1, mode="constant", cval=1.0).astype(np.float32)


# -- the cell -------------------------------------------------------------------------------
def _paper_move(name: str) -> np.ndarray:
    angles, translation_mm = PAPER_MOVES[name]
    R = Rotation.from_euler("xyz", angles, degrees=True).as_matrix()
    return make_T(R, np.asarray(translation_mm) / 1000.0)


def rig_calibration(intrinsics: CameraIntrinsics, T_left_right: np.ndarray, target_left: np.ndarray
                    ) -> StereoCalibration:
    """The :class:`StereoCalibration` a perfect calibration of the rig would give, rectified.

    The rotations are OpenCV's (``stereoRectify``); the rectified cameras keep the focal length
    and have their principal points put where ``target_left`` (the point the toed-in cameras
    aim at, left camera frame) lands at the image centre in both views, so its surroundings stay
    in both rectified images (OpenCV's own choice zooms in and puts them off the image).
    """
    size = (intrinsics.width, intrinsics.height)
    T_right_left = invert(T_left_right)
    R, T = T_right_left[:3, :3], T_right_left[:3, 3]
    K, dist = intrinsics.K, np.zeros(5)
    R1, R2, _, _, _, _, _ = cv2.stereoRectify(K, dist, K, dist, size, R, T.reshape(3, 1), flags=0, alpha=0.0)
    f, baseline = intrinsics.fx, float(np.linalg.norm(T))
    centre = np.array([(size[0] - 1) / 2.0, (size[1] - 1) / 2.0])
    in_left = R1 @ target_left
    in_right = R2 @ (R @ target_left + T)
    cx1, cy = centre - f * in_left[:2] / in_left[2]
    cx2 = centre[0] - f * in_right[0] / in_right[2]
    P1 = np.array([[f, 0.0, cx1, 0.0], [0.0, f, cy, 0.0], [0.0, 0.0, 1.0, 0.0]])
    P2 = np.array([[f, 0.0, cx2, -f * baseline], [0.0, f, cy, 0.0], [0.0, 0.0, 1.0, 0.0]])
    Q = np.array([[1.0, 0.0, 0.0, -cx1], [0.0, 1.0, 0.0, -cy], [0.0, 0.0, 0.0, f],
                  [0.0, 0.0, 1.0 / baseline, (cx2 - cx1) / baseline]])
    maps = [cv2.initUndistortRectifyMap(K, dist, Ri, Pi, size, cv2.CV_16SC2) for Ri, Pi in ((R1, P1), (R2, P2))]
    return StereoCalibration(image_size=size, K_left=K.copy(), dist_left=dist, K_right=K.copy(),
                             dist_right=dist.copy(), R=R, T=T, rms_px=0.0, mean_reprojection_px=0.0, per_view_px=[],
                             used_views=[], view_detectors=[], rejected_views=[], R1=R1, R2=R2, P1=P1, P2=P2, Q=Q,
                             maps_left=(maps[0][0], maps[0][1]), maps_right=(maps[1][0], maps[1][1]))


class TurntableCell:
    """The simulated cell of one episode: positioner, workpiece, tool, rig and projector."""

    def __init__(self, world: World, config: TurntableSceneConfig, rng: np.random.Generator) -> None:
        self.world, self.config = world, config
        if config.extra_models:
            path = str(rng.choice(list(config.extra_models)))
            self.workpiece, self.shape = load_model(path), Path(path).name
        else:
            self.shape = str(rng.choice(list(config.shapes)))
            self.workpiece = generated_workpiece(self.shape, float(rng.uniform(*config.size_range)), rng)
        self.tool = tool_mesh()
        self.textures = {
            "workpiece": SolidTexture.around(self.workpiece, config.texture_grain, config.texture_contrast, rng),
            "tool": SolidTexture.around(self.tool, 1.5 * config.texture_grain, config.texture_contrast, rng),
        }
        # The workpiece's centroid stands this high above the turntable's top (its lowest vertex on it).
        self.lift = -float(self.workpiece.vertices[:, 2].min())
        self.table_radius, self.table_thickness = 0.07, 0.012
        self.T_world_base = make_T(rotation_from_axis_angle([1.0, 0.0, 0.0], np.radians(config.tilt_deg)))
        self.table = world.add_cylinder(self.table_radius, self.table_thickness, np.eye(4), mass=0.0,
                                        color=(0.55, 0.55, 0.57, 1), label="turntable")
        self.shaft = world.add_cylinder(0.012, 0.3, np.eye(4), mass=0.0, color=(0.4, 0.4, 0.42, 1), label="shaft")
        self.body_workpiece = world.add_mesh(self.workpiece.vertices, self.workpiece.faces, np.eye(4), mass=0.0,
                                             color=(0.85, 0.82, 0.75, 1), label="workpiece")
        self.body_tool = world.add_mesh(self.tool.vertices, self.tool.faces, np.eye(4), mass=0.0,
                                        color=(0.62, 0.64, 0.68, 1), label="tool")
        self.intrinsics = config.intrinsics()
        self.T_world_left, self.T_world_right, self.T_world_projector = self._rig_poses()
        self.T_left_right = invert(self.T_world_left) @ self.T_world_right
        self.lighting = LightingConfig(direction=(0.3, -1.0, 0.8), ambient=0.45, diffuse=0.5, specular=0.05)
        self.set_state(0.0, np.eye(4), 0)

    def calibration(self) -> StereoCalibration:
        """The rig's perfect calibration (:func:`rig_calibration`)."""
        target_left = (invert(self.T_world_left) @ np.append(self.target, 1.0))[:3]
        return rig_calibration(self.intrinsics, self.T_left_right, target_left)

    def _rig_poses(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        cfg = self.config
        target = (self.T_world_base @ [0.0, 0.0, self.lift, 1.0])[:3]
        elevation = np.radians(cfg.elevation_deg)
        direction = np.array([0.0, -np.cos(elevation), np.sin(elevation)])  # from the target to the rig
        centre = target + cfg.standoff * direction
        side = np.array([1.0, 0.0, 0.0])
        poses = [look_at(centre + s * cfg.baseline / 2 * side, target) for s in (-1.0, 1.0)]
        self.target = target
        return poses[0], poses[1], look_at(centre, target)

    def set_state(self, turntable_deg: float, move: np.ndarray, frame: int) -> None:
        """Puts the positioner at ``turntable_deg`` after the world-frame ``move`` of its base, and
        the tool at its path's point for ``frame``."""
        base = move @ self.T_world_base
        spin = make_T(rotation_from_axis_angle([0.0, 0.0, 1.0], np.radians(turntable_deg)))
        self.world.set_pose(self.table, base @ spin @ make_T(t=[0.0, 0.0, -self.table_thickness / 2]))
        shaft_axis = make_T(rotation_from_axis_angle([0.0, 1.0, 0.0], np.pi / 2), [0.0, 0.0, -0.03])
        self.world.set_pose(self.shaft, base @ shaft_axis)
        self.T_world_workpiece = base @ spin @ make_T(t=[0.0, 0.0, self.lift])
        self.world.set_pose(self.body_workpiece, self.T_world_workpiece)
        self.T_world_tool = self._tool_pose(self.T_world_workpiece[:3, 3], frame)
        self.world.set_pose(self.body_tool, self.T_world_tool)

    def _tool_pose(self, workpiece_centre: np.ndarray, frame: int) -> np.ndarray:
        cfg = self.config
        # Along the left camera's line of sight, so the tool sweeps across the workpiece there.
        towards_rig = self.T_world_left[:3, 3] - workpiece_centre
        towards_rig /= np.linalg.norm(towards_rig)
        side = np.cross([0.0, 0.0, 1.0], towards_rig)
        side /= np.linalg.norm(side)
        phase = 2 * np.pi * frame / cfg.tool_period_frames
        position = (workpiece_centre + cfg.tool_depth * towards_rig + cfg.tool_amplitude * np.sin(phase) * side
                    + [0.0, 0.0, 0.006 * np.sin(2 * phase) - 0.01])
        yaw = rotation_from_axis_angle([0.0, 0.0, 1.0], np.radians(30.0) * np.sin(phase + 1.0))
        return make_T(yaw, position)

    # -- rendering --------------------------------------------------------------------------
    def capture(self, turntable_deg: float, move: np.ndarray, index: int, rng: np.random.Generator
                ) -> tuple[StereoFrame, TurntableTruth]:
        """The state of frame ``index`` (see :meth:`set_state`) rendered: the noisy grey pair and
        its truth."""
        self.set_state(turntable_deg, move, index)
        window_left = self.window(self.T_world_left)
        grey_left, depth_left, mask_left = self.render_view(self.T_world_left, window_left)
        grey_right, _, _ = self.render_view(self.T_world_right, self.window(self.T_world_right))
        images = [apply_image_noise(np.clip(g + 0.5, 0, 255).astype(np.uint8), rng, self.config.image_noise)
                  for g in (grey_left, grey_right)]
        frame = StereoFrame(left=images[0], right=images[1], intrinsics_left=self.intrinsics,
                            intrinsics_right=self.intrinsics, T_left_right=self.T_left_right.copy(),
                            stamp=float(index), name=f"{index:06d}")
        truth = TurntableTruth(self.T_world_workpiece.copy(), self.T_world_tool.copy(), self.T_world_left.copy(),
                               self.T_world_right.copy(), mask_left, window_left,
                               depth_left[window_left[1]:window_left[3], window_left[0]:window_left[2]].copy(),
                               turntable_deg)
        return frame, truth

    def window(self, T_world_camera: np.ndarray) -> tuple[int, int, int, int]:
        """(x0, y0, x1, y1) of the image the workpiece and the tool occupy (their bounding boxes
        projected, plus the margin), clipped to the image."""
        cfg = self.config
        W, H = self.intrinsics.width, self.intrinsics.height
        if not cfg.crop:
            return 0, 0, W, H
        corners = []
        for mesh, T in ((self.workpiece, self.T_world_workpiece), (self.tool, self.T_world_tool)):
            low, high = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
            box = np.array([[x, y, z] for x in (low[0], high[0]) for y in (low[1], high[1]) for z in (low[2], high[2])])
            corners.append(box @ T[:3, :3].T + T[:3, 3])
        points = np.vstack(corners)
        T_camera_world = invert(T_world_camera)
        uv = self.intrinsics.project(points @ T_camera_world[:3, :3].T + T_camera_world[:3, 3])
        margin = cfg.crop_margin_px * W / 1920.0
        x0, y0 = np.floor(uv.min(axis=0) - margin).astype(int)
        x1, y1 = np.ceil(uv.max(axis=0) + margin).astype(int) + 1
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
        if x1 <= x0 or y1 <= y0:
            raise ValueError("the workpiece and the tool are out of the camera's view")
        return int(x0), int(y0), int(x1), int(y1)

    def render_view(self, T_world_camera: np.ndarray, window: tuple[int, int, int, int]
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Noise-free grey image, depth and labels of one camera's full image, rendering only
        ``window`` (the principal point shifted into it)."""
        x0, y0, x1, y1 = window
        K = self.intrinsics.K.copy()
        K[0, 2] -= x0
        K[1, 2] -= y0
        window_intrinsics = CameraIntrinsics(K, x1 - x0, y1 - y0)
        camera = RGBDCamera(window_intrinsics, T_world_camera, self.config.near, self.config.far,
                            lighting=self.lighting)
        images = camera.render(self.world, segmentation=True)
        assert images.instance_mask is not None
        grey = cv2.cvtColor(images.color, cv2.COLOR_RGB2GRAY).astype(np.float32)
        labels = np.full(images.depth.shape, MASK_OTHER, np.uint8)
        labels[images.instance_mask < 0] = MASK_NONE
        gain = np.ones(images.depth.shape, np.float32)
        for label, body, T_world_body, texture in (
                (MASK_WORKPIECE, self.body_workpiece, self.T_world_workpiece, self.textures["workpiece"]),
                (MASK_TOOL, self.body_tool, self.T_world_tool, self.textures["tool"])):
            rows, cols = np.nonzero(images.instance_mask == body)
            labels[rows, cols] = label
            z = images.depth[rows, cols].astype(np.float64)
            camera_points = np.column_stack([(cols - K[0, 2]) / K[0, 0] * z, (rows - K[1, 2]) / K[1, 1] * z, z])
            T_body_camera = invert(T_world_body) @ T_world_camera
            gain[rows, cols] = texture.at(camera_points @ T_body_camera[:3, :3].T + T_body_camera[:3, 3])
        projector = self.config.projector
        if projector.strength > 0:
            intrinsics_p = self._projector_intrinsics()
            pattern = dot_pattern(intrinsics_p.width, intrinsics_p.height, projector.dot_density,
                                  projector.dot_sigma_px, projector.seed)
            light = projector_light(images.depth, window_intrinsics, invert(self.T_world_projector) @ T_world_camera,
                                    intrinsics_p, pattern)
            gain *= np.float32(1.0 - projector.strength) + np.float32(projector.strength) * light
        W, H = self.intrinsics.width, self.intrinsics.height
        grey_full = np.zeros((H, W), np.float32)
        depth_full = np.zeros((H, W), np.float32)
        labels_full = np.zeros((H, W), np.uint8)
        grey_full[y0:y1, x0:x1] = np.where(labels == MASK_NONE, np.float32(0.0), grey * gain)
        depth_full[y0:y1, x0:x1] = images.depth
        labels_full[y0:y1, x0:x1] = labels
        return grey_full, depth_full, labels_full

    def _projector_intrinsics(self) -> CameraIntrinsics:
        cfg = self.config.projector
        width = int(np.ceil(self.intrinsics.width * cfg.fov_margin * cfg.pattern_scale))
        height = int(np.ceil(self.intrinsics.height * cfg.fov_margin * cfg.pattern_scale))
        f = self.intrinsics.fx * cfg.pattern_scale
        K = np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])
        return CameraIntrinsics(K, width, height)


def _schedule(config: TurntableSceneConfig) -> list[tuple[str, float, int]]:
    """(phase, turntable angle in degrees, frame index of the tool's path) of every frame."""
    steps = [("turn", 360.0 * k / config.frames) for k in range(config.frames)]
    if config.reacquire_frames > 0:
        for name in PAPER_MOVES:
            step = config.reacquire_turn_deg / config.reacquire_frames
            steps += [(name, step * k) for k in range(config.reacquire_frames)]
    return [(phase, angle, index) for index, (phase, angle) in enumerate(steps)]


def simulate_turntable(config: TurntableSceneConfig, seed: int,
                       progress: Callable[[str], None] | None = None) -> TurntableEpisode:
    """Renders one episode: the full turn, then T1-T3 each with its re-acquisition.

    Args:
        config: the scene.
        seed: draws the workpiece (shape, size, texture) and the image noise.
        progress: receives a line now and then (frames done, time left); None = silent.

    Raises:
        InputError: an extra model cannot be read.
    """
    rng = np.random.default_rng(seed)
    schedule = _schedule(config)
    counter = Progress(len(schedule), "turntable", log=progress) if progress is not None else None
    with World(seed=seed) as world:
        cell = TurntableCell(world, config, rng)
        calibration = cell.calibration()
        T_world_left = cell.T_world_left
        # A move: rotation about the workpiece's initial centroid with the left camera's axes, then
        # the translation, both said in the left camera frame (see the module docstring).
        centre_left = (invert(T_world_left) @ cell.T_world_workpiece)[:3, 3]
        moves = {name: T_world_left @ make_T(t=centre_left) @ _paper_move(name) @ make_T(t=-centre_left)
                 @ invert(T_world_left) for name in PAPER_MOVES}
        moves["turn"] = np.eye(4)
        frames, truth, phases, render_s = [], [], [], []
        for phase, angle, index in schedule:
            started = time.perf_counter()
            frame, frame_truth = cell.capture(angle, moves[phase], index, rng)
            render_s.append(time.perf_counter() - started)
            frames.append(frame)
            truth.append(frame_truth)
            phases.append(phase)
            if counter is not None:
                counter.step(phase)
    return TurntableEpisode(frames, truth, phases, cell.workpiece, cell.tool, cell.shape, calibration, render_s)
