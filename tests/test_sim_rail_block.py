"""The rail-block scenario (seed 000) against its own ground truth: schedule, masks, centroids, rails."""

from __future__ import annotations

import collections
import itertools

import numpy as np
import pybullet as p
import pytest

from manipercept.core.camera import depth_to_point_map
from manipercept.core.se3 import apply, invert, pose_error
from manipercept.sim.models.rail_block import rail_block_travel
from manipercept.sim.noise import DepthNoiseConfig, ImageNoiseConfig
from manipercept.sim.scenarios.rail_block import (
    MOVING,
    PART_NAMES,
    RailBlockSceneConfig,
    build_rail_block_scene,
    episode_schedule,
    frames_per_segment,
    run_episode,
    simulate_rail_block,
)
from manipercept.sim.scenarios.rail_block_views import VIEW_NAMES
from manipercept.sim.world import World

MM, DEG = 1e-3, np.radians(1.0)
# Short episodes at a quarter of the pixels keep the file fast; 100 px here ~ 400 px at 640x480.
SHORT = RailBlockSceneConfig(width=320, height=240, camera_hz=4.0, dwell_s=0.5, move_s=1.0, min_straight_pixels=100)


@pytest.fixture(scope="module")
def episode():
    """A whole short episode with the world still open: (scene, records)."""
    with World(seed=3) as world:
        scene = build_rail_block_scene(world, SHORT, DepthNoiseConfig(), ImageNoiseConfig())
        records = list(run_episode(scene, np.random.default_rng(0)))
        yield scene, records


def surface_distance(points_part: np.ndarray, kind: str, size: tuple[float, ...]) -> np.ndarray:
    """|signed distance| of points (N, 3), in a part's frame, to the surface of its primitive."""
    if kind == "box":
        q = np.abs(points_part) - np.asarray(size) / 2
    else:  # cylinder along z: (radial, axial) distances
        radius, length = size
        radial = np.linalg.norm(points_part[:, :2], axis=1) - radius
        q = np.column_stack([radial, np.abs(points_part[:, 2]) - length / 2])
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    return np.abs(outside + np.minimum(q.max(axis=1), 0.0))


# -- schedule ---------------------------------------------------------------------------------------
def test_default_episode_is_the_papers_schedule():
    config = RailBlockSceneConfig()
    assert [(phase, view) for phase, view, _ in episode_schedule(config)] == [
        ("pos_iso", "pos_iso"), (MOVING, "straight"), ("straight", "straight"), (MOVING, "neg_iso"),
        ("neg_iso", "neg_iso")]
    # 3 x 4 s dwell + 2 x 10 s moves at 15 Hz.
    assert sum(frames_per_segment(d, config.camera_hz) for _, _, d in episode_schedule(config)) == 480


def test_frames_per_phase_rates_and_stamps(episode):
    _, records = episode
    # Dwell 0.5 s and move 1 s at 4 Hz: 2 frames per dwell, 4 per move, in the paper's order.
    runs = [(phase, view, len(list(group))) for (phase, view), group in
            itertools.groupby(records, key=lambda r: (r.phase, r.view))]
    assert runs == [("pos_iso", "pos_iso", 2), (MOVING, "straight", 4), ("straight", "straight", 2),
                    (MOVING, "neg_iso", 4), ("neg_iso", "neg_iso", 2)]
    np.testing.assert_allclose([r.t for r in records], np.arange(len(records)) * 0.25, atol=1e-6)
    assert [r.frame.name for r in records] == [f"{i:06d}" for i in range(len(records))]
    for record in records:
        assert record.frame.stamp == record.t
        assert record.frame.T_world_camera is not None
        assert record.part_mask.shape == (SHORT.height, SHORT.width) and record.part_mask.dtype == np.int32
        assert set(np.unique(record.part_mask)) <= {-1, *record.part_labels}


def test_arm_holds_each_view_and_moves_between_them(episode):
    scene, records = episode
    for record in records:
        error_m, error_rad = pose_error(record.frame.T_world_camera, scene.views[record.view].T_world_camera)
        if record.phase != MOVING:
            assert error_m < 1 * MM and error_rad < 1 * DEG, record.frame.name
    # The views are distinct and around the block: same look-at point, azimuths +-25..35 deg and 0.
    azimuths = {name: np.degrees(view.azimuth_rad) for name, view in scene.views.items()}
    assert azimuths["straight"] == 0.0 and 25 <= azimuths["pos_iso"] <= 35
    assert azimuths["neg_iso"] == -azimuths["pos_iso"]
    block = scene.centroids_world()[0]
    for view in scene.views.values():
        T = view.T_world_camera
        along = invert(T)[:3, :3] @ (block - T[:3, 3])  # block in the camera frame
        assert np.degrees(np.arctan2(np.linalg.norm(along[:2]), along[2])) < 0.5
        assert abs(np.linalg.norm(along) - view.standoff_m) < 1e-9
    # The positive isometric view stands on the base's +y side of the straight one.
    T_base_world = invert(scene.T_world_base)
    y = {name: apply(T_base_world, view.T_world_camera[:3, 3])[1] for name, view in scene.views.items()}
    assert y["pos_iso"] > y["straight"] + 0.05 and y["neg_iso"] < y["straight"] - 0.05


# -- masks and centroids -----------------------------------------------------------------------------
def straight_records(records):
    return [r for r in records if r.phase == "straight"]


def test_straight_view_sees_all_five_parts(episode):
    scene, records = episode
    record = straight_records(records)[-1]
    counts = collections.Counter(record.part_mask[record.part_mask >= 0].tolist())
    ids = record.assemblies[0]
    assert len(ids.block_ids) == 1 and len(ids.bearing_ids) == 2 and len(ids.rod_ids) == 2
    for part_id in (*ids.block_ids, *ids.bearing_ids, *ids.rod_ids):
        assert counts[part_id] >= SHORT.min_straight_pixels, record.part_names[part_id]
    assert {record.part_labels[i] for i in (*ids.block_ids, *ids.bearing_ids, *ids.rod_ids)} == {
        "block", "bearing", "rod"}
    # The arm does not look at itself.
    assert np.count_nonzero(record.capture.instance_mask == scene.arm.body_id) == 0


def test_part_mask_pixels_lie_on_their_part(episode):
    """Back-projected with the true depth, a part's pixels are on the surface of that part."""
    scene, records = episode
    record = straight_records(records)[-1]
    T_world_camera = record.frame.T_world_camera
    points_world = apply(T_world_camera, depth_to_point_map(record.capture.depth_true, record.frame.intrinsics))
    model = scene.models[0]
    truths = {t.name: t for t in model.parts_world(scene.world)}
    specs = {part.name: part for link in model.links.values() for part in link.parts}
    for part_id, name in record.part_names.items():
        if scene.parts[part_id].assembly != 0:
            continue
        part_name = name.split("/", 1)[1]
        pixels = record.part_mask == part_id
        points_part = apply(invert(truths[part_name].T_world_part), points_world[pixels])
        distances = surface_distance(points_part, specs[part_name].kind, specs[part_name].size)
        # Rendered cylinders are faceted prisms, a fraction of a millimetre inside the true surface.
        assert np.percentile(distances, 95) < 1 * MM, part_name
        assert distances.max() < 3 * MM, part_name


def test_centroids_project_into_their_masks(episode):
    """Each centroid projects onto its part, or onto a part of the same rig in front of it
    (a rod's middle is inside its bearing, a bearing's middle under the block)."""
    scene, records = episode
    record = straight_records(records)[-1]
    K_intrinsics = record.frame.intrinsics
    T_camera_world = invert(record.frame.T_world_camera)
    assembly = record.assemblies[0]
    for part_id in (*assembly.block_ids, *assembly.bearing_ids, *assembly.rod_ids):
        centroid_camera = apply(T_camera_world, record.centroids_world[part_id])
        u, v = np.round(K_intrinsics.project(centroid_camera)[0]).astype(int)
        assert 0 <= u < SHORT.width and 0 <= v < SHORT.height
        shown = record.part_mask[v, u]
        if part_id in assembly.block_ids:
            assert shown == part_id  # nothing covers the block in the straight view
        elif shown != part_id:
            assert shown in scene.parts and scene.parts[shown].assembly == 0, record.part_names[part_id]
            assert record.capture.depth_true[v, u] < centroid_camera[2], record.part_names[part_id]


# -- rails, lambda, layout ---------------------------------------------------------------------------
def test_rail_direction_is_the_prismatic_axis(episode):
    scene, records = episode
    truth = records[0].assemblies[0]
    model = scene.models[0]
    direction = truth.rail_direction_world
    assert abs(np.linalg.norm(direction) - 1) < 1e-12
    yaw = truth.config.rail_yaw_rad
    np.testing.assert_allclose(direction, [np.cos(yaw), np.sin(yaw), 0.0], atol=1e-6)
    # Moving the joint moves the block along it (and back, leaving the scene as it was).
    start = model.joint_position(scene.world, "slide")
    before = records[0].centroids_world[truth.block_ids[0]]
    model.set_joint(scene.world, "slide", start - 0.03)
    moved = scene.centroids_world()[truth.block_ids[0]] - before
    model.set_joint(scene.world, "slide", start)
    np.testing.assert_allclose(moved, -0.03 * direction, atol=1e-6)
    # Each rod and its bearing are coaxial along it.
    for rod, bearing in zip(truth.rod_ids, truth.bearing_ids):
        line = records[0].centroids_world[bearing] - records[0].centroids_world[rod]
        assert np.linalg.norm(np.cross(line, direction)) < 1e-6
        assert abs(line @ direction - truth.block_position_m) < 1e-6
    # Off the rail middle (where rod-to-bearing directions are undefined).
    assert abs(truth.block_position_m) >= 0.2 * rail_block_travel(truth.config)
    # Lambda of Eq. 10 from the direction in the robot base frame.
    direction_base = invert(records[0].T_world_base)[:3, :3] @ direction
    np.testing.assert_allclose(truth.rail_direction_base, direction_base, atol=1e-12)
    np.testing.assert_allclose(truth.motion_lambda, [*(1 - np.abs(direction_base)), 1, 1, 1], atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1])
def test_two_assemblies_and_distractors_stay_apart(seed):
    config = RailBlockSceneConfig(width=160, height=120, min_straight_pixels=25, num_assemblies=2, num_distractors=2)
    with World(seed) as world:
        scene = build_rail_block_scene(world, config)
        first, second = scene.models
        # No geometry of one rig within 3 cm of the other's.
        assert not p.getClosestPoints(first.body_id, second.body_id, 0.03, physicsClientId=world.client)
        for body in scene.distractors:
            for model in scene.models:
                assert not p.getClosestPoints(body, model.body_id, 0.02, physicsClientId=world.client)
        truths = scene.assembly_truths()
        assert [t.index for t in truths] == [0, 1]
        assert set(truths[0].block_ids + truths[0].bearing_ids + truths[0].rod_ids).isdisjoint(
            truths[1].block_ids + truths[1].bearing_ids + truths[1].rod_ids)
        labels = scene.part_labels
        assert sorted(labels[i] for i in range(2 * len(PART_NAMES))) == sorted(
            ["block", "bearing", "bearing", "rod", "rod"] * 2)
        # Distractors carry their own class names, which the rail-block pipeline does not know.
        assert {labels[i] for i in labels if scene.parts[i].assembly < 0} <= {"box", "cylinder", "sphere"}


def test_seed_reproduces_the_episode_and_seeds_differ():
    config = RailBlockSceneConfig(width=160, height=120, min_straight_pixels=25)

    def first_record(seed):
        episode = simulate_rail_block(config, DepthNoiseConfig(), ImageNoiseConfig(), seed)
        record = next(episode)
        episode.close()  # closes the world
        return record

    a, b = first_record(7), first_record(7)
    assert a.assemblies[0].config == b.assemblies[0].config
    np.testing.assert_array_equal(a.frame.color, b.frame.color)
    np.testing.assert_array_equal(a.frame.depth, b.frame.depth)
    np.testing.assert_array_equal(a.part_mask, b.part_mask)
    np.testing.assert_array_equal(a.frame.T_world_camera, b.frame.T_world_camera)
    yaws = [first_record(seed).assemblies[0].config.rail_yaw_rad for seed in (7, 8, 9)]
    assert len({round(yaw, 6) for yaw in yaws}) == 3
    assert a.phase == VIEW_NAMES[0]
