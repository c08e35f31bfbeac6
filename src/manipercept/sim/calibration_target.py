"""A checkerboard calibration target for a flange camera and a flange laser scanner (seed 004, II-A).

The target is the camera's ``BoardSpec`` built in relief: the white squares and the white border
are blocks raised ``raise_m`` above a black plate, white on top and black on their sides. Only
white returns laser light (the paper scans "at an exposure such that the black squares were not
visible"), so a profile across the target is a string of segments on one plane, the blocks'
tops, broken at the edges of the black squares and at the outline: those breaks are the grid's
cross-section points. Every white surface lies in that plane and nothing rises above it, so the
camera sees exactly the flat board that ``render_board`` draws there.

The two colours are two static bodies of triangle meshes, surfaces only: ray casts against
triangles are exact, where Bullet's casts against box shapes land up to 0.5 mm off the surface
at some incidence angles (measured: 3 mm thick boxes, rays 6 deg off the normal). The bodies
have no visual shapes; the camera image is ``render_board``'s.

Target frame: the board frame of ``BoardSpec`` with z = 0 on the white tops and z pointing into
the plate (away from a camera above it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p

from manipercept.calibrate.chessboard import BoardSpec
from manipercept.calibrate.laser import black_squares
from manipercept.core.camera import CameraIntrinsics
from manipercept.core.se3 import apply, invert, look_at, make_T, rotation_from_axis_angle
from manipercept.sim.calibration_board import render_board
from manipercept.sim.laser import LaserProfileScanner
from manipercept.sim.robot import Arm
from manipercept.sim.world import T_to_pose, World


@dataclass(frozen=True)
class SensorHead:
    """The sensors on the flange, as mounted (truth) or as drawn (a plan's rough values).

    Attributes:
        intrinsics: the camera.
        T_flange_camera: (4, 4) camera pose in the flange frame (OpenCV axes).
        scanner: the laser profile scanner.
        T_flange_laser: (4, 4) scanner pose in the flange frame (``sim.laser``'s sensor frame).
    """

    intrinsics: CameraIntrinsics
    T_flange_camera: np.ndarray
    scanner: LaserProfileScanner
    T_flange_laser: np.ndarray


class CalibrationTarget:
    """The relief checkerboard in a world: a white body (the tops) and a black one (the rest).

    Args:
        world: the world to build in.
        board: the checkerboard; squares and border as ``BoardSpec`` lays them out.
        T_world_board: (4, 4) pose of the target frame (the board frame on the white tops).
        raise_m: height of the white tops above the black plate, metres.
        plate_m: thickness of the plate under the black squares.

    Attributes:
        white_body_id: body of the white tops.
        black_body_id: body of the black squares' floors, the blocks' sides and the plate.
    """

    def __init__(self, world: World, board: BoardSpec, T_world_board: np.ndarray, raise_m: float = 0.003,
                 plate_m: float = 0.01) -> None:
        self.board = board
        self.T_world_board = np.asarray(T_world_board, dtype=np.float64)
        self._world = world
        black = black_squares(board)
        outline = board.outline()
        bottom = raise_m + plate_m
        black_faces = [_flat_quads(black, raise_m), _flat_quads(_outline_rectangle(board), bottom)]
        # Walls: round every black square (the sides of the white blocks beside it) and the outline.
        for rectangle in black:
            black_faces.append(_walls(_rectangle_corners(rectangle), 0.0, raise_m))
        black_faces.append(_walls(outline[:, :2], 0.0, bottom))
        self.white_body_id = self._static_mesh(_flat_quads(_white_rectangles(board), 0.0))
        self.black_body_id = self._static_mesh(np.concatenate(black_faces))

    def profile(self, scanner: LaserProfileScanner, T_world_laser: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """One laser profile of the scene as the scanner reports it: black returns nothing.

        Args:
            scanner: the scanner.
            T_world_laser: (4, 4) scanner pose.
            rng: source of the range noise.

        Returns:
            (P, 3) points in the scanner frame, one row per beam in beam order (x ascending),
            NaN where the beam met nothing or the target's black.
        """
        scan = scanner.scan(self._world, T_world_laser[None], rng)
        points = np.full((scanner.num_points_per_profile, 3), np.nan)
        seen = scan.hit_body_ids != self.black_body_id
        points[scan.beam_index[seen]] = scan.scan.points_sensor[seen]
        return points

    def _static_mesh(self, quads: np.ndarray) -> int:
        """A mass-less body of (N, 4, 3) board-frame quads, two triangles each."""
        vertices = quads.reshape(-1, 3)
        first = 4 * np.arange(len(quads))[:, None]
        triangles = (first + np.array([0, 1, 2, 0, 2, 3])).ravel()
        kwargs = {"physicsClientId": self._world.client}
        # A mesh with indices is a concave triangle mesh, which Bullet allows on static bodies.
        collision = p.createCollisionShape(p.GEOM_MESH, vertices=vertices.tolist(), indices=triangles.tolist(),
                                           **kwargs)
        position, quat = T_to_pose(self.T_world_board)
        return p.createMultiBody(0.0, collision, -1, position, quat, **kwargs)


def _white_rectangles(board: BoardSpec) -> np.ndarray:
    """(N, 4) board-frame rectangles (x0, y0, x1, y1) of the white squares and the border, metres."""
    s = board.square
    rectangles = [((c - 1) * s, (r - 1) * s, c * s, r * s)
                  for r in range(board.rows) for c in range(board.columns) if (c + r) % 2 == 0]
    x0, y0 = board.outline()[0, :2]
    x1, y1 = board.outline()[2, :2]
    inner_x0, inner_y0, inner_x1, inner_y1 = -s, -s, (board.columns - 1) * s, (board.rows - 1) * s
    rectangles += [(x0, y0, x1, inner_y0), (x0, inner_y1, x1, y1),  # border strips along x, then the sides
                   (x0, inner_y0, inner_x0, inner_y1), (inner_x1, inner_y0, x1, inner_y1)]
    return np.array(rectangles, dtype=np.float64)


def _outline_rectangle(board: BoardSpec) -> np.ndarray:
    outline = board.outline()
    return np.array([[outline[0, 0], outline[0, 1], outline[2, 0], outline[2, 1]]])


def _rectangle_corners(rectangle: np.ndarray) -> np.ndarray:
    """(4, 2) corners of an (x0, y0, x1, y1) rectangle, in order round it."""
    x0, y0, x1, y1 = rectangle
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])


def _flat_quads(rectangles: np.ndarray, z: float) -> np.ndarray:
    """(N, 4, 3) quads of (N, 4) rectangles at height z."""
    corners = np.stack([_rectangle_corners(r) for r in rectangles])
    return np.concatenate([corners, np.full((*corners.shape[:2], 1), z)], axis=2)


def _walls(polygon: np.ndarray, z_top: float, z_bottom: float) -> np.ndarray:
    """(N, 4, 3) vertical quads along the sides of a closed (N, 2) polygon."""
    start, end = polygon, np.roll(polygon, -1, axis=0)
    top, bottom = np.full((len(polygon), 1), z_top), np.full((len(polygon), 1), z_bottom)
    return np.stack([np.hstack([start, top]), np.hstack([end, top]), np.hstack([end, bottom]),
                     np.hstack([start, bottom])], axis=1)


def _is_white(board: BoardSpec, points_board: np.ndarray) -> np.ndarray:
    """(N,) bool: the board-frame points (N, 2+) lie inside the outline and on no black square."""
    x, y = points_board[:, :1], points_board[:, 1:2]
    x0, y0, x1, y1 = black_squares(board).T
    on_black = np.any((x >= x0) & (x < x1) & (y >= y0) & (y < y1), axis=1)
    (x_min, y_min), (x_max, y_max) = board.outline()[0, :2], board.outline()[2, :2]
    return (x[:, 0] >= x_min) & (x[:, 0] < x_max) & (y[:, 0] >= y_min) & (y[:, 0] < y_max) & ~on_black


def capture_calibration_views(arm: Arm, target: CalibrationTarget, head: SensorHead, poses: list[np.ndarray],
                              count: int, rng: np.random.Generator) -> tuple[list[tuple], list[tuple]]:
    """Board images and laser profiles from the first ``count`` of ``poses`` the arm reaches.

    Args:
        arm: the arm carrying the head; set kinematically to each pose.
        target: the board it looks at.
        head: the sensors as truly mounted (the simulation's, not the drawing's).
        poses: (4, 4) planned flange poses (e.g. :func:`calibration_poses` with the drawing).
        count: views wanted.
        rng: image and range noise.

    Returns:
        (camera views, laser views): ``(name, image, T_world_flange)`` and ``(name, profile,
        T_world_flange)`` as the hand-eye and laser calibrations take them, with the flange pose
        the arm's controller reports.
    """
    camera_views, laser_views = [], []
    for index, T_goal in enumerate(poses):
        q = arm.solve_ik(T_goal)
        if q is None:
            continue
        arm.reset_joints(q)
        T_world_flange = arm.T_world_flange()  # what the controller reports
        name = f"pose_{index:02d}"
        T_camera_board = invert(T_world_flange @ head.T_flange_camera) @ target.T_world_board
        camera_views.append((name, render_board(head.intrinsics, T_camera_board, target.board, rng), T_world_flange))
        laser_views.append((name, target.profile(head.scanner, T_world_flange @ head.T_flange_laser, rng),
                            T_world_flange))
        if len(camera_views) == count:
            break
    return camera_views, laser_views


def calibration_poses(
    rng: np.random.Generator,
    count: int,
    head: SensorHead,
    board: BoardSpec,
    T_world_board: np.ndarray,
    distance_range: tuple[float, float] = (0.26, 0.44),
    tilt_range_rad: tuple[float, float] = (np.radians(10.0), np.radians(25.0)),
    roll_range_rad: tuple[float, float] = (np.radians(-60.0), np.radians(60.0)),
    aim_jitter_m: float = 0.02,
    margin_px: float = 20.0,
    min_edges: int = 6,
) -> list[np.ndarray]:
    """Flange poses above the target for calibrating ``head``'s camera and laser together.

    The camera looks at a point near the board's center from ``distance_range``, its axis tilted
    from the board's normal by ``tilt_range_rad`` towards a random azimuth and rolled about
    itself by ``roll_range_rad`` (hand-eye calibration needs rotations about several axes). A
    pose is kept when the whole board, border included, is ``margin_px`` inside the image and
    the laser line, predicted on the board's top plane, crosses at least ``min_edges`` edges.

    The spread of distances matters to the laser: at one distance, a shift of the scanner along
    its plane's normal and a turn about its profile axis move the line on the board alike. On
    the test rig (4 seeds, 12 views) 0.30-0.38 m left up to 0.56 mm and 0.10 deg of laser error,
    0.26-0.44 m at most 0.10 mm and 0.022 deg.

    Args:
        rng: random source.
        count: poses to draw.
        head: the sensors as drawn (the plan needs them only roughly).
        board: the target's checkerboard.
        T_world_board: (4, 4) pose of the target frame.
        distance_range: camera-to-aim-point distance, metres.
        tilt_range_rad: angle between the camera axis and the board's normal.
        roll_range_rad: rotation of the camera about its axis; 0 has the image x along the
            board's x.
        aim_jitter_m: largest offset of the aim point from the board's center along x and y.
        margin_px: smallest distance of the board's outline from an image edge, pixels.
        min_edges: fewest edges the laser line must cross.

    Returns:
        ``count`` (4, 4) poses T_world_flange.

    Raises:
        ValueError: no such poses found in ``200 * count`` draws.
    """
    center = board.outline().mean(axis=0)
    T_flange_camera_inv = invert(head.T_flange_camera)
    poses: list[np.ndarray] = []
    for _ in range(200 * count):
        aim = center + np.r_[rng.uniform(-aim_jitter_m, aim_jitter_m, 2), 0.0]
        azimuth = rng.uniform(0.0, 2.0 * np.pi)
        tilt = rng.uniform(*tilt_range_rad)
        # In the board frame the camera sits on the -z side (the side the white faces look to).
        offset = np.array([np.sin(tilt) * np.cos(azimuth), np.sin(tilt) * np.sin(azimuth), -np.cos(tilt)])
        T_board_camera = look_at(aim + rng.uniform(*distance_range) * offset, aim, up=np.array([0.0, -1.0, 0.0]))
        T_board_camera = T_board_camera @ make_T(rotation_from_axis_angle(np.array([0.0, 0.0, 1.0]),
                                                                          rng.uniform(*roll_range_rad)))
        T_board_flange = T_board_camera @ T_flange_camera_inv
        if (_board_in_view(head.intrinsics, invert(T_board_camera), board, margin_px)
                and _laser_edges(head.scanner, T_board_flange @ head.T_flange_laser, board) >= min_edges):
            poses.append(T_world_board @ T_board_flange)
            if len(poses) == count:
                return poses
    raise ValueError(f"found {len(poses)} of {count} calibration poses; widen the ranges or move the sensors closer")


def _board_in_view(intrinsics: CameraIntrinsics, T_camera_board: np.ndarray, board: BoardSpec,
                   margin_px: float) -> bool:
    """Whether the whole outline is in front of the camera and ``margin_px`` inside the image."""
    outline = board.outline()
    along = np.linspace(0.0, 1.0, 9)[:, None, None]  # points along the edges: distortion bends them
    edges_camera = apply(T_camera_board, (outline + along * (np.roll(outline, -1, axis=0) - outline)).reshape(-1, 3))
    if np.any(edges_camera[:, 2] <= 0):
        return False
    pixels = intrinsics.project(edges_camera)
    return bool(np.all(pixels >= margin_px)
                and np.all(pixels <= [intrinsics.width - 1 - margin_px, intrinsics.height - 1 - margin_px]))


def _laser_edges(scanner: LaserProfileScanner, T_board_laser: np.ndarray, board: BoardSpec) -> int:
    """White-to-black changes along the laser line on the board's top plane (z = 0)."""
    directions = scanner.beam_directions() @ T_board_laser[:3, :3].T
    origin = T_board_laser[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        ranges = -origin[2] / directions[:, 2]
    reached = (ranges > scanner.min_range) & (ranges < scanner.max_range)
    hits = origin + np.where(reached, ranges, 0.0)[:, None] * directions
    white = _is_white(board, hits) & reached
    return int(np.count_nonzero(white[1:] != white[:-1]))
