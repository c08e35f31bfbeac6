"""The conveyor cell of seed 003: belt and sensor, an unrectified camera pair, physical picks."""

import numpy as np
import pytest

from manipercept.core.se3 import apply, invert
from manipercept.sim.scenarios.conveyor_stereo import ConveyorCell, ConveyorStereoSceneConfig, RigConfig
from manipercept.sim.world import World

SCENE = ConveyorStereoSceneConfig(rig=RigConfig(image_size=256))


@pytest.fixture
def cell():
    with World(seed=3) as world:
        cell = ConveyorCell(world, SCENE)
        yield cell


def _yaw(T: np.ndarray) -> float:
    return float(np.arctan2(T[1, 0], T[0, 0]))


def test_belt_carries_the_cube_to_the_sensor_and_stops(cell):
    cube = cell.spawn_cube(np.random.default_rng(0))
    assert cell.run_belt_until_stop()
    position = cell.world.pose(cube.body_id)[:3, 3]
    # Upstream of the beam by about half a cube (plus its slide), on the belt, at rest.
    assert -cube.edge - 0.02 < position[1] < 0.005
    assert position[2] == pytest.approx(SCENE.belt_z + cube.edge / 2, abs=2e-3)
    assert cell.conveyor.speed == 0.0


def test_the_camera_pair_is_not_rectified_by_construction(cell):
    # The right camera's own focal length and tilt move a belt point off the left point's row.
    point = np.array([SCENE.belt_x + 0.1, 0.1, SCENE.belt_z])
    rows = []
    for camera in (cell.rig.left, cell.rig.right):
        uv = camera.intrinsics.project(apply(invert(camera.T_world_camera), point)[None])[0]
        rows.append(uv[1])
    assert abs(rows[0] - rows[1]) > 0.3


def test_a_pick_at_the_true_pose_lands_in_the_class_bin(cell):
    cube = cell.spawn_cube(np.random.default_rng(1))
    cell.run_belt_until_stop()
    T = cell.world.pose(cube.body_id)
    outcome = cell.pick_and_place(cube, cell.world.centroid_world(cube.body_id), _yaw(T), cube.cube_class)
    assert outcome.success, outcome
    assert 3.0 < outcome.cycle_s < 15.0


@pytest.mark.parametrize("axis", ["closing", "down"])
def test_a_pick_off_by_15_mm_misses(cell, axis):
    cube = cell.spawn_cube(np.random.default_rng(2))
    cell.run_belt_until_stop()
    yaw = _yaw(cell.world.pose(cube.body_id))
    # The jaws' closing axis (the cell picks the 90-degree turn nearest its wrist's): offset so
    # that one jaw comes down on the cube's top; or 15 mm low, so the fingertips hit the belt.
    turn = (yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4
    closing = np.array([np.sin(turn), -np.cos(turn), 0.0])
    off = closing * (cube.edge / 2 + 0.015) if axis == "closing" else np.array([0.0, 0.0, -0.015])
    outcome = cell.pick_and_place(cube, cell.world.centroid_world(cube.body_id) + off, yaw, cube.cube_class)
    assert not outcome.success and outcome.reason == "missed"


def test_the_wrong_class_goes_to_the_wrong_bin(cell):
    cube = cell.spawn_cube(np.random.default_rng(3))
    cell.run_belt_until_stop()
    other = next(name for name in SCENE.bins if name != cube.cube_class)
    T = cell.world.pose(cube.body_id)
    outcome = cell.pick_and_place(cube, cell.world.centroid_world(cube.body_id), _yaw(T), other)
    assert not outcome.success and outcome.reason == "wrong bin"
