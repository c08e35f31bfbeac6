"""The hard cases of real table-top frames in simulation: backgrounds, touching objects, meshes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from manipercept.core.camera import CameraIntrinsics, depth_to_point_map
from manipercept.core.se3 import apply, invert
from manipercept.sim.camera import RGBDCamera
from manipercept.sim.scenarios.rail_block import RailBlockSceneConfig, _set_arm_angles, build_rail_block_scene
from manipercept.sim.scenarios.tabletop import (
    TabletopSceneConfig,
    build_tabletop,
    irregular_mesh,
    sample_camera_pose,
    simulate_views,
)
from manipercept.sim.world import World, mesh_centroid

SMALL = dict(width=320, height=240)


def test_tabletop_background_stands_1_to_3_m_from_the_camera():
    scene = TabletopSceneConfig(views=3, elevation_deg_min=35.0, elevation_deg_max=40.0, **SMALL)
    seen = []
    with World(0) as world:
        background = build_tabletop(world, scene).background
        assert len(background) >= 4  # the walls, at least
        intrinsics = CameraIntrinsics.from_fov(320, 240, np.radians(45.0))
        for _ in range(scene.views):
            camera = RGBDCamera(intrinsics, sample_camera_pose(world.rng, scene))
            capture = camera.capture(world, np.random.default_rng(0))
            assert capture.instance_mask is not None
            seen.append(capture.frame.depth[np.isin(capture.instance_mask, background)])
    depths = np.concatenate(seen)
    # Low views see past the table: a wall or shelf over a good part of the image, 1-3 m away.
    assert len(depths) > 0.05 * 320 * 240 * scene.views
    assert 1.0 < np.percentile(depths, 2) and np.percentile(depths, 98) < 3.0


def test_without_the_new_cases_the_scene_is_the_old_one():
    old = TabletopSceneConfig(table_half_extents=(0.6, 0.45), background_walls=False, touching_fraction=0.0,
                              mesh_fraction=0.0)
    with World(4) as world:
        scene = build_tabletop(world, old)
        assert not scene.background and not scene.touching
        shapes = {world.objects[body].shape for body in scene.objects}
        assert shapes <= {"box", "cylinder", "sphere"}


def test_touching_objects_stay_in_contact_after_settling():
    scene = TabletopSceneConfig(touching_fraction=1.0, num_objects_min=5, num_objects_max=5, background_walls=False)
    gaps = []
    for seed in range(4):
        with World(seed) as world:
            built = build_tabletop(world, scene)
            # Every object but spheres and the first touches one placed before it.
            non_spheres = [b for b in built.objects if world.objects[b].shape != "sphere"]
            assert len(built.touching) >= len(non_spheres) - 2
            gaps += [world.distance(a, b) for a, b in built.touching]
            for body in built.objects:  # nothing fell off the table or sank into it
                assert world.centroid_world(body)[2] > 0.4
    gaps = np.array(gaps)
    # Measured: 0.1-0.8 mm for most pairs; a rocking mesh can move a few mm as the scene settles.
    assert np.all(gaps > -0.001) and np.mean(gaps < 0.001) > 0.75 and np.all(gaps < 0.01)


def test_irregular_mesh_is_closed_outward_and_centered():
    dims = np.array([0.08, 0.05, 0.1])
    vertices, faces = irregular_mesh(np.random.default_rng(3), dims)
    np.testing.assert_allclose(mesh_centroid(vertices, faces), 0.0, atol=1e-12)
    assert np.all(np.abs(vertices) <= dims)  # within the size drawn (shifted by the centroid)
    # Closed: every edge is shared by exactly two faces, once in each direction.
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    assert len({tuple(e) for e in edges}) == len(edges)
    assert {tuple(e) for e in edges} == {tuple(e) for e in edges[:, ::-1]}
    # Outward: the signed volume is positive and not one random point cloud's sliver.
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    assert np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6 > 0.1 * np.prod(dims)


def test_a_mesh_object_renders_and_its_truth_lies_inside_its_points():
    scene = TabletopSceneConfig(mesh_fraction=1.0, touching_fraction=0.0, background_walls=False, views=1, **SMALL)
    for _, world, frame, capture, labels in simulate_views(scene, seed=2):
        assert set(labels.values()) == {"irregular"}
        points_camera = depth_to_point_map(frame.depth, frame.intrinsics)
        assert frame.T_world_camera is not None and capture.instance_mask is not None
        T_camera_world = invert(frame.T_world_camera)
        for body in labels:
            assert world.objects[body].shape == "mesh"
            pixels = capture.instance_mask == body
            if pixels.sum() < 100:
                continue
            points = points_camera[pixels]
            centroid = apply(T_camera_world, world.centroid_world(body))
            # The truth lies behind the visible surface and among its points across the view.
            spread = points.max(axis=0) - points.min(axis=0)
            assert np.all(np.abs(centroid[:2] - points[:, :2].mean(axis=0)) < spread[:2] / 2)
            assert points[:, 2].min() < centroid[2] < points[:, 2].min() + 0.12


@pytest.mark.slow
def test_rail_block_background_changes_nothing_else():
    config = RailBlockSceneConfig(width=160, height=120, min_straight_pixels=25)
    with World(0) as world:
        plain = build_rail_block_scene(world, config)
        plain_views = {name: view.q.copy() for name, view in plain.views.items()}
        plain_rigs = plain.rigs
    with World(0) as world:
        scene = build_rail_block_scene(world, dataclasses.replace(config, background_walls=True))
        assert scene.rigs == plain_rigs and not plain.background and len(scene.background) >= 4
        for name, q in plain_views.items():
            np.testing.assert_array_equal(scene.views[name].q, q)
        depths = []
        for view in scene.views.values():
            _set_arm_angles(scene.arm, world.client, view.q)
            capture = scene.camera.capture(world, np.random.default_rng(0), segmentation=True)
            assert capture.instance_mask is not None
            depths.append(capture.frame.depth[np.isin(capture.instance_mask, scene.background)])
    depths = np.concatenate(depths)
    depths = depths[depths > 0]  # past the far plane (3 m) reads nothing
    assert len(depths) > 100 and 1.0 < depths.min()
