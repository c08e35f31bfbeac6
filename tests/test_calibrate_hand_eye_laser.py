"""Flange-to-camera and flange-to-laser calibration and the laser-to-image projection (seed 004,
Sec. II): an iiwa carries a camera and a laser scanner at known mounts over the relief board; the
calibrations see only images, profiles and the arm's flange poses."""

import numpy as np
import pytest

from manipercept.calibrate import BoardSpec
from manipercept.calibrate.hand_eye import calibrate_hand_eye
from manipercept.calibrate.laser import calibrate_laser, profile_features, projection_error_mm
from manipercept.core.camera import CameraIntrinsics
from manipercept.core.se3 import apply, invert, make_T, rotation_angle, rotation_from_axis_angle
from manipercept.errors import InputError
from manipercept.sim.calibration_target import (
    CalibrationTarget,
    SensorHead,
    calibration_poses,
    capture_calibration_views,
)
from manipercept.sim.laser import LaserProfileScanner
from manipercept.sim.robot import Arm, ArmConfig
from manipercept.sim.world import World

X_AXIS, Z_AXIS = np.eye(3)[[0, 2]]
BOARD = BoardSpec(columns=10, rows=7, square=0.015)
VIEWS = 12
CAMERA = CameraIntrinsics(np.array([[1000.0, 0.0, 514.5], [0.0, 1000.0, 381.5], [0.0, 0.0, 1.0]]), 1024, 768,
                          [-0.05, 0.02, 0.0, 0.0, 0.0])
SCANNER = LaserProfileScanner(num_points_per_profile=400, fov_rad=0.6, max_range=0.6, triangulation_baseline=0.08)
# The mounts: both sensors beyond the iiwa's flange hardware, squinting towards each other.
T_FLANGE_CAMERA = make_T(rotation_from_axis_angle(X_AXIS, np.radians(-8.0))
                         @ rotation_from_axis_angle(Z_AXIS, np.radians(90.0)), [0.0, -0.065, 0.07])
T_FLANGE_LASER = make_T(rotation_from_axis_angle(X_AXIS, np.radians(7.0))
                        @ rotation_from_axis_angle(Z_AXIS, np.radians(3.0)), [0.01, 0.045, 0.08])


def _off_by(T: np.ndarray, metres: float, degrees: float, rng: np.random.Generator) -> np.ndarray:
    """``T`` moved by exactly ``metres`` and turned by exactly ``degrees``, in random directions."""
    axis, shift = rng.normal(size=3), rng.normal(size=3)
    return T @ make_T(rotation_from_axis_angle(axis, np.radians(degrees)), metres * shift / np.linalg.norm(shift))


def _errors(T: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """(translation mm, rotation deg) between two poses."""
    return (float(np.linalg.norm(T[:3, 3] - T_true[:3, 3]) * 1e3),
            float(np.degrees(rotation_angle(T[:3, :3].T @ T_true[:3, :3]))))


@pytest.fixture(scope="module")
def rig():
    """Images and profiles from VIEWS reachable flange poses, the mounting drawing, the board's pose."""
    rng = np.random.default_rng(0)
    # The mounting drawing: the laser 1 cm and 5 deg off, the camera 3 mm and 1 deg.
    drawing = SensorHead(CAMERA, _off_by(T_FLANGE_CAMERA, 0.003, 1.0, rng), SCANNER,
                         _off_by(T_FLANGE_LASER, 0.01, 5.0, rng))
    face_up = np.diag([1.0, -1.0, -1.0])  # the board's z points away from a camera above it
    T_world_board = make_T(face_up, np.array([0.55, 0.0, 0.05]) - face_up @ BOARD.outline().mean(axis=0))
    with World(0) as world:
        arm = Arm(world, ArmConfig(model="iiwa"))  # its base frame is the world's
        target = CalibrationTarget(world, BOARD, T_world_board)
        # Planned with the drawing's camera mount: 40 px of margin keep the board in the true views.
        poses = calibration_poses(rng, VIEWS + 6, drawing, BOARD, T_world_board, margin_px=40.0)
        camera_views, laser_views = capture_calibration_views(
            arm, target, SensorHead(CAMERA, T_FLANGE_CAMERA, SCANNER, T_FLANGE_LASER), poses, VIEWS, rng)
    assert len(camera_views) == VIEWS
    return camera_views, laser_views, drawing, T_world_board


@pytest.fixture(scope="module")
def calibrations(rig):
    camera_views, laser_views, drawing, _ = rig
    hand_eye = calibrate_hand_eye(camera_views, BOARD)
    # The board's base pose comes from the camera calibration, not from the simulator.
    laser = calibrate_laser(laser_views, BOARD, hand_eye.T_base_board, drawing.T_flange_laser)
    return hand_eye, laser


def test_profiles_break_at_the_grid_edges(rig):
    _, laser_views, _, T_world_board = rig
    heights, gaps = [], []
    for _, profile, T_world_flange in laser_views:
        tops, crossings = profile_features(profile)
        T_board_laser = invert(T_world_board) @ T_world_flange @ T_FLANGE_LASER
        heights.append(apply(T_board_laser, tops)[:, 2])
        assert len(crossings) >= 5  # the plan asks for 6 edges with the drawing's mount
        # Every edge lies on a line x = k s or y = k s (the border is a whole number of squares).
        on_grid = apply(T_board_laser, crossings)[:, :2] / BOARD.square
        gaps.append(np.min(np.abs(on_grid - np.round(on_grid)), axis=1) * BOARD.square)
    assert np.sqrt(np.mean(np.concatenate(heights) ** 2)) < 0.3e-3  # on the white tops (noise 0.2 mm)
    # Beams up to 0.8 mm apart on the board: each point within about half of that of its edge.
    gaps = np.concatenate(gaps)
    assert np.max(gaps) < 0.5e-3 and np.mean(gaps) < 0.15e-3


def test_the_target_is_the_nearest_line_not_the_longest():
    # In a cell the profile also holds the bin floor, farther off and over more beams than the
    # board: the tops are the line with nothing in front of it.
    angles = np.linspace(-0.3, 0.3, 200)
    beams = np.column_stack([np.sin(angles), np.zeros(200), np.cos(angles)])
    on_board = (np.arange(200) >= 70) & (np.arange(200) < 130)
    white = on_board & ((np.arange(200) - 70) % 15 < 10)  # 10 beams of white top, 5 of black
    depth = np.where(on_board, 0.30, 0.45)  # board plane z = 0.30, floor z = 0.45
    profile = beams * (depth / beams[:, 2])[:, None]
    profile[on_board & ~white] = np.nan
    tops, crossings = profile_features(profile)
    assert len(tops) == np.count_nonzero(white) and np.allclose(tops[:, 2], 0.30)
    assert len(crossings) == 8  # 4 white runs, each ending on both sides
    assert np.allclose(crossings[:, 2], 0.30)


@pytest.mark.slow
def test_hand_eye_recovers_the_camera_mount(rig, calibrations):
    hand_eye, _ = calibrations
    translation_mm, rotation_deg = _errors(hand_eye.T_flange_camera, T_FLANGE_CAMERA)
    # Measured 0.07 mm, 0.009 deg (seeds 1-3: up to 0.23 mm, 0.026 deg); the issue asks 1 mm, 0.2 deg.
    assert translation_mm < 0.5 and rotation_deg < 0.05
    assert hand_eye.rejected_views == [] and hand_eye.reprojection_px < 0.1
    assert hand_eye.method_residuals_px[hand_eye.method] == min(hand_eye.method_residuals_px.values())
    assert abs(hand_eye.intrinsics.fx / CAMERA.fx - 1) < 1e-3
    assert _errors(hand_eye.T_base_board, rig[3])[0] < 0.3


@pytest.mark.slow
def test_laser_mount_from_a_rough_drawing(calibrations):
    _, laser = calibrations
    translation_mm, rotation_deg = _errors(laser.T_flange_laser, T_FLANGE_LASER)
    # Measured 0.08 mm, 0.022 deg from 1 cm, 5 deg off (seeds 1-3: up to 0.10 mm, 0.012 deg); the
    # issue asks 1 mm, 0.3 deg.
    assert translation_mm < 0.3 and rotation_deg < 0.05
    assert laser.rejected_views == [] and laser.plane_rms_mm < 0.3 and laser.edge_rms_mm < 0.3


@pytest.mark.slow
def test_the_rough_start_does_not_matter(rig, calibrations):
    _, laser_views, _, _ = rig
    hand_eye, laser = calibrations
    other_start = _off_by(T_FLANGE_LASER, 0.01, 5.0, np.random.default_rng(7))
    again = calibrate_laser(laser_views, BOARD, hand_eye.T_base_board, other_start)
    translation_mm, rotation_deg = _errors(again.T_flange_laser, laser.T_flange_laser)
    assert translation_mm < 0.01 and rotation_deg < 0.001


@pytest.mark.slow
def test_laser_points_land_on_the_grid_in_the_image(rig, calibrations):
    _, laser_views, drawing, _ = rig
    hand_eye, laser = calibrations
    error = projection_error_mm(laser_views, hand_eye, laser.T_flange_laser, BOARD)
    # Measured 0.11 mm mean, 0.28 mm max over 139 points; the paper: 1.2 mm.
    assert error.num_points > 100 and error.mean_mm < 0.2
    # The measure sees a bad mount: the drawing's is off by 1 cm and 5 deg.
    assert projection_error_mm(laser_views, hand_eye, drawing.T_flange_laser, BOARD).mean_mm > 1.2


def test_too_few_views_of_the_board_is_an_error(rig):
    camera_views, laser_views, drawing, T_world_board = rig
    blank = np.full((CAMERA.height, CAMERA.width), 90, np.uint8)
    views = camera_views[:3] + [(f"blank_{i}", blank, T) for i, (_, _, T) in enumerate(camera_views[3:6])]
    with pytest.raises(InputError, match="found in 3 of 6 views; need at least 4"):
        calibrate_hand_eye(views, BOARD)
    with pytest.raises(InputError, match="turned by half a turn"):
        calibrate_hand_eye(camera_views, BoardSpec(columns=8, rows=6, square=0.015))
    no_returns = [(name, np.full_like(profile, np.nan), T) for name, profile, T in laser_views[2:]]
    with pytest.raises(InputError, match="2 of 12 profiles cross an edge"):
        calibrate_laser(laser_views[:2] + no_returns, BOARD, T_world_board, drawing.T_flange_laser)
