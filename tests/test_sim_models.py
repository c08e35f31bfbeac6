"""Generated articulated models and path-driven bodies, checked against their ground truth."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest
from scipy.spatial.transform import Rotation

from manipercept.core.se3 import apply, invert, make_T, rotation_angle
from manipercept.sim.models.articulated import parts_by_link, rigid_centroid_world
from manipercept.sim.models.cabinets import CabinetConfig, door, drawer
from manipercept.sim.models.moving import (
    Conveyor,
    ConveyorConfig,
    KinematicBody,
    LinearPath,
    TurntableConfig,
    WaypointPath,
    turntable,
)
from manipercept.sim.models.rail_block import RailBlockConfig, rail_block
from manipercept.sim.world import World


@pytest.fixture
def world():
    with World(seed=0) as w:
        w.add_plane()
        yield w


def angle_between(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between two directions in radians, stable for tiny angles."""
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    return float(np.arctan2(np.linalg.norm(np.cross(a, b)), a @ b))


# -- rail block ------------------------------------------------------------------------------------
def test_rail_block_moves_along_its_configured_rail(world):
    yaw = 0.7
    model = rail_block(world, RailBlockConfig(rail_yaw_rad=yaw, position=(0.6, 0.1, 0.0), block_position=0.0))
    axis = model.joint_axis_world(world, "slide")
    assert axis.kind == "prismatic"
    # PyBullet keeps poses to float32 precision (~1e-7), hence 1e-6 against configured values.
    assert angle_between(axis.direction_world, np.array([np.cos(yaw), np.sin(yaw), 0.0])) < 1e-6

    # Pushed sideways and down as well as along, the block can only go along the rail.
    start = model.link_centroid_world(world, "block")
    for _ in range(60):
        p.applyExternalForce(model.body_id, model.link_index["block"], [15.0, 25.0, -10.0], start.tolist(),
                             p.WORLD_FRAME, physicsClientId=world.client)
        world.step()
    moved = model.link_centroid_world(world, "block") - start
    assert np.linalg.norm(moved) > 0.01
    assert angle_between(moved, axis.direction_world) < 1e-6
    assert abs(model.joint_position(world, "slide") - moved @ axis.direction_world) < 1e-6

    # Setting the joint moves the block by exactly that much along the axis.
    before = model.part_centroids_world(world)["block"]
    model.set_joint(world, "slide", model.joint_position(world, "slide") - 0.08)
    shift = model.part_centroids_world(world)["block"] - before
    assert angle_between(-shift, axis.direction_world) < 1e-6
    assert abs(np.linalg.norm(shift) - 0.08) < 1e-6


def test_rail_block_part_centroids(world):
    cfg = RailBlockConfig(position=(0.5, -0.2, 0.1), rail_yaw_rad=-0.4, block_position=0.06)
    model = rail_block(world, cfg)
    T_world_base = make_T(Rotation.from_euler("z", cfg.rail_yaw_rad).as_matrix(), cfg.position)
    truths = {t.name: t for t in model.parts_world(world)}
    assert {t.label for t in truths.values()} == {"rod", "support", "block", "bearing"}
    half, h = cfg.rod_spacing / 2, cfg.rod_height
    expected_base = {"rod_left": [0, half, h], "rod_right": [0, -half, h],
                     "bearing_left": [cfg.block_position, half, h], "bearing_right": [cfg.block_position, -half, h],
                     "block": [cfg.block_position, 0, h + cfg.block_size[2] / 2]}
    for name, point_base in expected_base.items():
        np.testing.assert_allclose(truths[name].centroid_world, apply(T_world_base, point_base), atol=1e-6)
    # A rod and the bearing on it are coaxial: the line joining their centroids is the rail.
    line = truths["bearing_left"].centroid_world - truths["rod_left"].centroid_world
    assert angle_between(line, model.joint_axis_world(world, "slide").direction_world) < 1e-6
    # The moving body (block link + the bearings fixed to it) has the volume-weighted mean of
    # block and bearings as its centroid.
    volumes = {"block": np.prod(cfg.block_size), "bearing": np.pi * cfg.bearing_radius**2 * cfg.bearing_length}
    parts = ["block", "bearing_left", "bearing_right"]
    weights = np.array([volumes[truths[n].label] for n in parts])
    mean = weights @ np.array([truths[n].centroid_world for n in parts]) / weights.sum()
    np.testing.assert_allclose(rigid_centroid_world(model, world, "block"), mean, atol=1e-6)
    # Each labelled part is a link of its own (segmentation masks tell links apart, not shapes).
    by_link = {index: part.name for index, part in parts_by_link(model).items()}
    assert sorted(by_link.values()) == ["bearing_left", "bearing_right", "block", "rod_left", "rod_right"]
    assert all(model.link_index[name] == index for index, name in by_link.items())
    # Scenery unless a scenario registers it; the ground truth is in the record.
    assert model.body_id not in world.objects


# -- cabinets --------------------------------------------------------------------------------------
def test_door_hinge_rotation_keeps_axis_points_fixed(world):
    model = door(world, CabinetConfig(position=(0.9, 0.2, 0.0), yaw_rad=np.pi - 0.3, hinge_side="right"))
    axis = model.joint_axis_world(world, "hinge")
    assert axis.kind == "revolute"
    np.testing.assert_allclose(axis.direction_world, [0, 0, -1], atol=1e-6)
    T_closed = model.T_world_link(world, "door")
    handle_closed = model.part_centroids_world(world)["door_handle"]
    model.set_joint(world, "hinge", 1.0)
    T_open = model.T_world_link(world, "door")
    motion = T_open @ invert(T_closed)  # world-frame motion of the door
    on_axis = axis.point_world + np.outer([-0.3, 0.0, 0.2, 0.5], axis.direction_world)
    np.testing.assert_allclose(apply(motion, on_axis), on_axis, atol=1e-6)
    assert abs(rotation_angle(motion[:3, :3]) - 1.0) < 1e-6
    np.testing.assert_allclose(model.joint_axis_world(world, "hinge").point_world, axis.point_world, atol=1e-6)
    # The handle swings out of the front (towards the cabinet's +x, which faces yaw).
    front = np.array([np.cos(np.pi - 0.3), np.sin(np.pi - 0.3), 0.0])
    assert (model.part_centroids_world(world)["door_handle"] - handle_closed) @ front > 0.1


def test_drawer_pulls_out_along_its_axis(world):
    model = drawer(world, CabinetConfig(position=(0.9, 0.0, 0.0), yaw_rad=np.pi))
    axis = model.joint_axis_world(world, "drawer_slide")
    np.testing.assert_allclose(axis.direction_world, [-1, 0, 0], atol=1e-6)
    before = model.part_centroids_world(world)
    model.set_joint(world, "drawer_slide", 0.2)
    after = model.part_centroids_world(world)
    for name in ("drawer_front", "drawer_handle", "drawer_bottom"):
        np.testing.assert_allclose(after[name] - before[name], 0.2 * axis.direction_world, atol=1e-6)
    np.testing.assert_allclose(after["cabinet_top"], before["cabinet_top"], atol=1e-12)
    # The drawer stays put under gravity and its joint friction.
    world.step(120)
    assert abs(model.joint_position(world, "drawer_slide") - 0.2) < 1e-4


# -- bodies on paths -------------------------------------------------------------------------------
def test_conveyor_carries_a_cube_at_belt_speed_and_stops_with_it(world):
    belt = Conveyor(world, ConveyorConfig(position=(0.5, 0.0, 0.1), yaw_rad=0.3, speed=0.12))
    cube = world.add_box([0.025] * 3, make_T(None, belt.surface_point(-0.5) + [0, 0, 0.025]), mass=0.1)
    world.step(120)  # picks up speed
    start = world.pose(cube)[:3, 3]
    world.step(480)
    velocity = (world.pose(cube)[:3, 3] - start) / (480 * world.time_step)
    assert abs(velocity @ belt.direction_world - 0.12) < 0.05 * 0.12
    assert angle_between(velocity, belt.direction_world) < np.radians(1)
    belt.set_speed(0.0)
    world.step(60)
    stopped = world.pose(cube)[:3, 3]
    world.step(240)
    assert np.linalg.norm(world.pose(cube)[:3, 3] - stopped) < 1e-3
    # The slab itself stays where it was put.
    assert np.linalg.norm(world.pose(belt.body_id)[:3, 3] - belt.surface_point(0.0) + [0, 0, 0.025]) < 1e-3


def test_turntable_rotates_at_its_speed_and_carries_objects(world):
    table = turntable(world, TurntableConfig(position=(0.6, 0.0, 0.05), angular_speed=0.8))
    part = world.add_box([0.02] * 3, make_T(None, [0.7, 0.0, 0.07]), mass=0.1)
    world.step(60)
    yaw0, t0 = Rotation.from_matrix(world.pose(table.body_id)[:3, :3]).as_euler("xyz")[2], world.time
    bearing0 = np.arctan2(*(world.pose(part)[:2, 3] - [0.6, 0.0])[::-1])
    world.step(240)
    yaw1 = Rotation.from_matrix(world.pose(table.body_id)[:3, :3]).as_euler("xyz")[2]
    elapsed = world.time - t0
    assert abs((yaw1 - yaw0) / elapsed - 0.8) < 1e-3
    bearing1 = np.arctan2(*(world.pose(part)[:2, 3] - [0.6, 0.0])[::-1])
    assert abs((bearing1 - bearing0) / elapsed - 0.8) < 0.05 * 0.8
    np.testing.assert_allclose(world.pose(table.body_id)[:3, 3], [0.6, 0.0, 0.04], atol=1e-3)


def test_kinematic_body_follows_linear_and_waypoint_paths(world):
    body = world.add_box([0.05] * 3, make_T(None, [0.0, 0.0, 0.3]), mass=1.0)
    KinematicBody(world, body, LinearPath(make_T(None, [0.0, 0.0, 0.3]), np.array([0.2, -0.1, 0.0])))
    world.step(240)
    np.testing.assert_allclose(world.pose(body)[:3, 3], [0.2, -0.1, 0.3], atol=1e-3)

    poses = np.array([make_T(None, [0.0, 0.0, 0.5]),
                      make_T(Rotation.from_euler("z", 0.6).as_matrix(), [0.4, 0.0, 0.5])])
    path = WaypointPath(np.array([0.0, 2.0]), poses)
    T_mid, velocity, omega = path(1.0)
    np.testing.assert_allclose(T_mid[:3, 3], [0.2, 0.0, 0.5])
    assert abs(rotation_angle(T_mid[:3, :3]) - 0.3) < 1e-6
    np.testing.assert_allclose(velocity, [0.2, 0.0, 0.0])
    np.testing.assert_allclose(omega, [0.0, 0.0, 0.3], atol=1e-12)
    np.testing.assert_allclose(path(5.0)[0], poses[1])


def test_kinematic_body_needs_a_mass(world):
    body = world.add_box([0.05] * 3, make_T(None, [0.0, 0.0, 0.3]), mass=0.0)
    with pytest.raises(ValueError, match="mass"):
        KinematicBody(world, body, LinearPath(np.eye(4), np.zeros(3)))
