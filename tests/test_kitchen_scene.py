"""The kitchen-fronts scene: renders, truth consistent with the images and the joints, extra
PartNet-Mobility models, seeds reproduce."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pybullet as p
import pytest
from partnet_model import DOOR, DRAWER, write_partnet_model

from manipercept.core.config import ConfigRule
from manipercept.core.se3 import apply, invert, look_at, rotation_from_axis_angle
from manipercept.errors import InputError
from manipercept.sim.scenarios.kitchen_fronts import (
    KINECT_K,
    KitchenSceneConfig,
    build_kitchen,
    kinect_intrinsics,
    simulate_kitchen,
)
from manipercept.sim.world import World

CLEAN = dataclasses.replace(KitchenSceneConfig(), depth_noise=dataclasses.replace(KitchenSceneConfig().depth_noise,
                                                                                  enabled=False))


def _pixel(intrinsics, T_camera_world, point_world) -> np.ndarray:
    return intrinsics.project(apply(T_camera_world, np.asarray(point_world)[None]))[0]


@pytest.fixture(scope="module")
def episode():
    world, scene, views = simulate_kitchen(CLEAN, seed=3)
    yield world, scene, views
    world.close()


def test_view_renders_with_kinect_camera_and_labels(episode):
    _, scene, views = episode
    view = views[0]
    assert view.frame.color.shape == (480, 640, 3) and view.frame.depth.shape == (480, 640)
    np.testing.assert_allclose(view.frame.intrinsics.K, KINECT_K)
    assert view.frame.T_world_camera is not None
    assert set(np.unique(view.instance_mask)) - {-1} <= set(view.labels)
    assert set(view.labels.values()) <= {"front_translational", "front_rotational", "handle"}
    for handle, front in view.front_of_handle.items():
        assert view.labels[handle] == "handle" and view.labels[front].startswith("front_")
    assert view.visible_fronts, "the camera looks at the fronts"
    kinds = {front.kind for front in scene.fronts}
    assert kinds <= {"prismatic", "revolute"} and len(scene.fronts) >= 2


def test_handle_center_projects_into_its_handle_and_normals_face_the_camera(episode):
    _, scene, views = episode
    view = views[0]
    T_camera_world = invert(view.frame.T_world_camera)
    eye = view.frame.T_world_camera[:3, 3]
    checked = 0
    for front in view.fronts:
        if front.name not in view.visible_fronts:
            continue
        assert (eye - front.front_center_world) @ front.front_normal_world > 0, front.name
        handle_pixels = int(np.count_nonzero(view.instance_mask == front.handle_instance_id))
        if handle_pixels < 20:
            continue
        u, v = np.round(_pixel(view.frame.intrinsics, T_camera_world, front.handle_center_world)).astype(int)
        window = view.instance_mask[max(v - 1, 0):v + 2, max(u - 1, 0):u + 2]
        assert np.any(window == front.handle_instance_id), front.name
        checked += 1
    assert checked >= 1


def test_joint_moves_the_front_along_its_axis(episode):
    world, scene, _ = episode
    for closed in scene.fronts:
        half = 0.5 * (closed.limits[0] + closed.limits[1])
        scene.set_joint(world, closed, half)
        assert scene.joint_position(world, closed) == pytest.approx(half)
        moved = next(front for front in scene.truth(world) if front.name == closed.name)
        if closed.kind == "prismatic":
            expected = closed.front_center_world + half * closed.axis_direction_world
        else:
            R = rotation_from_axis_angle(closed.axis_direction_world, half)
            expected = closed.axis_point_world + R @ (closed.front_center_world - closed.axis_point_world)
            # Opening a door moves its center out, toward its normal's side.
            assert (moved.front_center_world - closed.front_center_world) @ closed.front_normal_world > 0
        np.testing.assert_allclose(moved.front_center_world, expected, atol=1e-5)
        scene.set_joint(world, closed, closed.limits[0])


def test_hinge_side_is_the_side_a_viewer_in_front_sees():
    config = dataclasses.replace(CLEAN, units_min=3, units_max=3, wall_unit_probability=1.0)
    world, scene, _ = simulate_kitchen(dataclasses.replace(config, views=1), seed=11)
    try:
        doors = [front for front in scene.fronts if front.hinge_side in ("left", "right")]
        assert doors
        for door in doors:
            eye = door.front_center_world + 1.5 * door.front_normal_world
            T_camera_world = invert(look_at(eye, door.front_center_world))
            intrinsics = kinect_intrinsics(640, 480)
            u_axis = _pixel(intrinsics, T_camera_world, door.axis_point_world)[0]
            u_center = _pixel(intrinsics, T_camera_world, door.front_center_world)[0]
            assert (u_axis < u_center) == (door.hinge_side == "left"), door.name
    finally:
        world.close()


def test_flaps_and_handles_near_the_hinge_are_config_switches():
    config = dataclasses.replace(CLEAN, flaps=True, flap_probability=1.0, wall_unit_probability=1.0,
                                 hinge_side_handle_probability=1.0, units_min=2, units_max=2)
    world, scene, _ = simulate_kitchen(config, seed=4)
    try:
        flaps = [front for front in scene.fronts if front.hinge_side in ("bottom", "top")]
        assert len(flaps) == 2 and all(front.front_label == "front_rotational" for front in flaps)
        for front in scene.fronts:
            if front.kind == "revolute":  # the handle is nearer the axis than the front's center is
                to_axis = front.handle_center_world - front.axis_point_world
                radial = to_axis - (to_axis @ front.axis_direction_world) * front.axis_direction_world
                assert np.linalg.norm(radial) < 0.5 * min(front.front_size), front.name
    finally:
        world.close()
    world, scene, _ = simulate_kitchen(dataclasses.replace(config, flaps=False), seed=4)
    try:
        assert not [front for front in scene.fronts if front.hinge_side in ("bottom", "top")]
    finally:
        world.close()


def test_fronts_open_under_a_pull_and_stop_at_their_limits(episode):
    world, scene, _ = episode
    drawer = next(front for front in scene.fronts if front.kind == "prismatic")
    p.setJointMotorControl2(drawer.body_id, drawer.joint_index, p.VELOCITY_CONTROL, targetVelocity=0.5, force=50.0,
                            physicsClientId=world.client)
    world.step(480)
    position = scene.joint_position(world, drawer)
    assert drawer.limits[0] + 0.2 < position <= drawer.limits[1] + 0.01
    p.setJointMotorControl2(drawer.body_id, drawer.joint_index, p.VELOCITY_CONTROL, targetVelocity=0.0, force=1.0,
                            physicsClientId=world.client)
    world.step(240)  # joint friction holds it where the pull left it
    assert scene.joint_position(world, drawer) == pytest.approx(position, abs=0.01)
    scene.set_joint(world, drawer, drawer.limits[0])


@pytest.mark.parametrize("door_flipped, drawer_handle", [(False, True), (True, False)])
def test_extra_partnet_model_loads_with_its_truth(tmp_path, door_flipped, drawer_handle):
    folder = write_partnet_model(tmp_path / "cabinet_7128", door_flipped, drawer_handle)
    config = dataclasses.replace(CLEAN, extra_models=(str(folder),), extra_model_height=0.8, units_min=1,
                                 units_max=1)
    world, scene, views = simulate_kitchen(config, seed=2)
    try:
        extra = {front.joint_name: front for front in scene.fronts if front.source == str(folder)}
        door, drawer = extra["joint_0"], extra["joint_1"]
        scale = 0.8
        assert door.kind == "revolute" and door.hinge_side == "left" and door.handle_kind == "mesh"
        np.testing.assert_allclose(door.axis_direction_world, DOOR["axis"], atol=1e-9)
        np.testing.assert_allclose(door.limits, DOOR["limits"])
        np.testing.assert_allclose(door.front_size, np.multiply(DOOR["size"], scale), atol=1e-6)
        np.testing.assert_allclose(door.front_normal_world, [1.0, 0.0, 0.0], atol=1e-9)
        offset = np.multiply(DOOR["handle_center"], scale) - np.multiply(DOOR["center"], scale)
        np.testing.assert_allclose(door.handle_center_world - door.front_center_world, offset, atol=1e-6)
        assert drawer.kind == "prismatic" and drawer.hinge_side is None
        if drawer_handle:
            assert drawer.handle_kind == "mesh" and drawer.handle_instance_id is not None
            np.testing.assert_allclose(drawer.handle_center_world - drawer.front_center_world,
                                       np.subtract(DRAWER["handle_center"], DRAWER["center"]) * scale, atol=1e-6)
        else:  # the limitation case: a flat drawer front
            assert drawer.handle_kind == "none" and drawer.handle_instance_id is None
        np.testing.assert_allclose(drawer.limits, np.multiply(DRAWER["limits"], scale))
        np.testing.assert_allclose(drawer.front_size, np.multiply(DRAWER["size"], scale), atol=1e-6)
        np.testing.assert_allclose(drawer.front_center_world - door.front_center_world,
                                   (np.subtract(DRAWER["center"], DOOR["center"])) * scale, atol=1e-6)
        assert door.front_center_world[2] == pytest.approx(DOOR["center"][2] * scale, abs=1e-6)  # on the floor
        mask = views[0].instance_mask
        assert views[0].labels[door.handle_instance_id] == "handle"
        assert views[0].front_of_handle[door.handle_instance_id] == door.front_instance_id
        if door.name in views[0].visible_fronts:
            assert np.count_nonzero(mask == door.handle_instance_id) > 0
        assert scene.joint_position(world, door) == pytest.approx(0.0)
        scene.set_joint(world, door, 0.5)
        assert scene.joint_position(world, door) == pytest.approx(0.5)
        moved = next(front for front in scene.truth(world) if front.name == door.name)
        R = rotation_from_axis_angle(door.axis_direction_world, 0.5)
        np.testing.assert_allclose(moved.front_center_world,
                                   door.axis_point_world + R @ (door.front_center_world - door.axis_point_world),
                                   atol=1e-5)
    finally:
        world.close()


@pytest.mark.slow
def test_seed_reproduces_the_episode_and_another_differs():
    runs = []
    for seed in (8, 8, 9):
        world, scene, views = simulate_kitchen(KitchenSceneConfig(), seed=seed)
        runs.append(([front.name for front in scene.fronts], views[0].frame.color, views[0].frame.depth,
                     views[0].instance_mask))
        world.close()
    assert runs[0][0] == runs[1][0]
    for a, b in zip(runs[0][1:], runs[1][1:]):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(runs[0][1], runs[2][1])


@pytest.mark.slow
def test_static_camera_views_share_the_pose_and_one_view_is_fast():
    config = dataclasses.replace(KitchenSceneConfig(), views=2, camera_moves=False)
    start = time.perf_counter()
    world, _, views = simulate_kitchen(dataclasses.replace(config, views=1), seed=5)
    elapsed = time.perf_counter() - start
    world.close()
    assert elapsed < 10.0  # scene build + one 640 x 480 render with noise: about 1 s here
    world, _, views = simulate_kitchen(config, seed=5)
    world.close()
    np.testing.assert_array_equal(views[0].frame.T_world_camera, views[1].frame.T_world_camera)
    assert [view.frame.name for view in views] == ["0000", "0001"]


def test_config_rules():
    with pytest.raises(ConfigRule):
        KitchenSceneConfig(units_min=3, units_max=2)
    with pytest.raises(ConfigRule):
        KitchenSceneConfig(handle_weights=(0.0, 0.0, 0.0))


def test_extra_model_folder_errors_are_input_errors(tmp_path):
    missing = dataclasses.replace(CLEAN, extra_models=(str(tmp_path / "nothing"),))
    with pytest.raises(InputError, match="no mobility.urdf"):
        simulate_kitchen(missing, seed=0)
    folder = write_partnet_model(tmp_path / "broken")
    (folder / "textured_objs" / "original-3.obj").unlink()
    with pytest.raises(InputError, match="not found"):
        simulate_kitchen(dataclasses.replace(CLEAN, extra_models=(str(folder),)), seed=0)


def test_truth_geometry_holds_on_every_front_of_several_kitchens():
    config = dataclasses.replace(CLEAN, flaps=True, mixed_handles=True, hinge_side_handle_probability=0.3)
    for seed in range(3):
        world = World(seed)
        try:
            scene = build_kitchen(world, config, np.random.default_rng(seed))
            for front in scene.fronts:
                normal, axis = front.front_normal_world, front.axis_direction_world
                up = np.array([0.0, 0.0, 1.0]) - normal[2] * normal
                up /= np.linalg.norm(up)
                right = np.cross(up, normal)
                grip = front.handle_center_world - front.front_center_world
                assert abs(grip @ right) <= front.front_size[0] / 2 and abs(grip @ up) <= front.front_size[1] / 2
                assert -1e-9 <= grip @ normal <= 0.05, front.name  # on or just off the face
                if front.kind == "prismatic":
                    np.testing.assert_allclose(normal, axis, atol=1e-9)
                    continue
                assert abs(normal @ axis) < 1e-9
                to_axis = front.axis_point_world - front.front_center_world
                vertical = front.hinge_side in ("left", "right")
                # The axis runs along the hinge edge of the front's outer face.
                assert abs(to_axis @ (right if vertical else up)) == pytest.approx(
                    front.front_size[0 if vertical else 1] / 2, abs=1e-6)
                assert abs(to_axis @ normal) < 1e-9
        finally:
            world.close()
