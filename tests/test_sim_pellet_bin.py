"""The pellet-bin cell of seed 004: heap, laser sweep, photo, visibility truth, suction picks."""

from dataclasses import replace

import numpy as np
import pytest

from manipercept.core.se3 import make_T, rotation_angle, rotation_from_axis_angle
from manipercept.sim.scenarios.pellet_bin import PelletBinCell, PelletBinSceneConfig, sensor_mount
from manipercept.sim.world import World

MM, DEG = 1e-3, np.radians(1.0)
SCENE = PelletBinSceneConfig(num_pellets=30, camera_width=612, camera_height=512)
EMPTY = replace(SCENE, num_pellets=0)
R, H = 0.006, 0.015  # the pellets the pick tests place by hand


@pytest.fixture(scope="module")
def heap_cell():
    with World(seed=3) as world:
        yield PelletBinCell(world, SCENE)


@pytest.fixture
def empty_cell():
    with World(seed=0) as world:
        yield PelletBinCell(world, EMPTY)


def _upright(cell: PelletBinCell, xy=(0.6, 0.0)) -> int:
    body = cell.add_pellet(make_T(None, [*xy, cell.floor_z + H / 2]), R, H)
    cell.settle(0.3)
    return body


def _lying(cell: PelletBinCell, xy=(0.6, 0.0)) -> int:
    """A pellet lying on the bin floor, its axis along the world y."""
    body = cell.add_pellet(make_T(rotation_from_axis_angle([1, 0, 0], np.pi / 2), [*xy, cell.floor_z + R]), R, H)
    cell.settle(0.3)
    return body


def _top(cell: PelletBinCell, body: int) -> tuple[np.ndarray, np.ndarray]:
    """(center of the upper flat face, its normal) of an upright pellet."""
    T = cell.world.pose(body)
    axis = T[:3, 2] * np.sign(T[2, 2])
    return T[:3, 3] + axis * H / 2, axis


# -- heap -------------------------------------------------------------------------------------------
def test_the_heap_settles_in_layers_inside_the_bin(heap_cell):
    assert len(heap_cell.bin_pellets()) == SCENE.num_pellets
    # More than two pellets lying on each other, less than the paper's 8 cm.
    assert 4 * R < heap_cell.heap_height() < 0.08
    truth = heap_cell.truth()
    radii, heights = np.array([t.radius for t in truth]), np.array([t.height for t in truth])
    assert np.all(np.abs(radii - R) <= 0.5 * MM) and np.all((heights >= 0.014) & (heights <= 0.017))
    assert np.std(radii) > 0.1 * MM  # sizes vary pellet to pellet
    # Random orientations: axes both near vertical (standing) and near horizontal (lying).
    tilt = np.degrees(np.arccos(np.abs([t.axis[2] for t in truth])))
    assert tilt.min() < 45 < tilt.max()


def test_the_seed_draws_the_heap_and_the_lighting():
    def heap(seed: int):
        with World(seed=seed) as world:
            cell = PelletBinCell(world, replace(SCENE, num_pellets=10))
            return np.array([t.center for t in cell.truth()]), cell.camera.lighting

    (a, light_a), (b, light_b), (c, light_c) = heap(5), heap(5), heap(6)
    np.testing.assert_array_equal(a, b)
    assert light_a == light_b
    assert a.shape != c.shape or np.abs(a - c).max() > 5 * MM
    assert light_c != light_a


# -- laser sweep ------------------------------------------------------------------------------------
def test_the_sensors_sit_a_degree_or_so_off_their_drawing(heap_cell):
    for T_true, offset, squint in ((heap_cell.T_flange_laser, SCENE.laser_offset, SCENE.laser_squint_deg),
                                   (heap_cell.T_flange_camera, SCENE.camera_offset, SCENE.camera_squint_deg)):
        T_drawing = sensor_mount(offset, squint)
        np.testing.assert_allclose(T_true[:3, 3], T_drawing[:3, 3])
        assert 0.5 * DEG < rotation_angle(T_drawing[:3, :3].T @ T_true[:3, :3]) < 3 * DEG
    # On opposite sides of the rod (the flange's z axis), 8 cm out.
    assert heap_cell.T_flange_laser[1, 3] * heap_cell.T_flange_camera[1, 3] < 0


def _points_world(cell: PelletBinCell, scan, points_laser: np.ndarray) -> np.ndarray:
    T = (scan.T_world_flange @ cell.T_flange_laser)[scan.profile_index]
    return np.einsum("nij,nj->ni", T[:, :3, :3], points_laser) + T[:, :3, 3]


@pytest.mark.slow
def test_the_scan_measures_pellet_surfaces_through_the_flange_kinematics(heap_cell):
    before = np.array([t.center for t in heap_cell.truth()])
    scan = heap_cell.scan(np.random.default_rng(0))
    np.testing.assert_array_equal(before, [t.center for t in heap_cell.truth()])  # kinematic sweep
    assert scan.T_world_flange.shape == (SCENE.scan_sweeps * SCENE.scan_profiles, 4, 4)
    # Only the scene is seen, never the arm or the rod.
    assert set(np.unique(scan.hit_body_ids)) <= {0, *heap_cell.bin_ids, *heap_cell.pellet_ids}
    on_pellet = np.isin(scan.hit_body_ids, heap_cell.pellet_ids)
    assert on_pellet.sum() > 2000
    # With the true mounting the noise-free points lie on the pellets they hit (exact rays).
    world = heap_cell.world
    points = _points_world(heap_cell, scan, scan.points_laser_true)
    errors = []
    for body in np.unique(scan.hit_body_ids[on_pellet]):
        T, size = world.pose(body), world.objects[body].size
        local = (points[scan.hit_body_ids == body] - T[:3, 3]) @ T[:3, :3]
        side = np.abs(np.hypot(local[:, 0], local[:, 1]) - size["radius"])
        cap = np.abs(np.abs(local[:, 2]) - size["height"] / 2)
        errors.append(np.minimum(side, cap))
    assert np.concatenate(errors).max() < 1e-6
    # The reported points carry the range noise (0.1 mm along the beam).
    noise = np.linalg.norm(scan.points_laser - scan.points_laser_true, axis=1)
    assert 0.05 * MM < np.sqrt(np.mean(noise**2)) < 0.2 * MM


@pytest.mark.slow
def test_the_receiver_shadows_some_pellet_surface(heap_cell):
    rng = np.random.default_rng(1)
    with_shadows = heap_cell.scan(rng)
    scanner = heap_cell.scanner
    heap_cell.scanner = replace(scanner, receiver_check=False)
    try:
        without = heap_cell.scan(rng)
    finally:
        heap_cell.scanner = scanner
    assert with_shadows.num_receiver_shadowed > 0 and without.num_receiver_shadowed == 0
    seen = np.isin(with_shadows.hit_body_ids, heap_cell.pellet_ids).sum()
    lit = np.isin(without.hit_body_ids, heap_cell.pellet_ids).sum()
    assert 0.7 * lit < seen < 0.99 * lit  # the receiver misses some lit pellet surface


# -- camera -----------------------------------------------------------------------------------------
def test_the_photo_shows_dark_pellets_against_steel_from_one_pose(heap_cell):
    first, second = heap_cell.photo(np.random.default_rng(2)), heap_cell.photo(np.random.default_rng(3))
    assert first.color.shape == (512, 612, 3) and first.color.dtype == np.uint8
    np.testing.assert_array_equal(first.T_world_flange, second.T_world_flange)
    np.testing.assert_array_equal(first.instance_mask, second.instance_mask)
    assert np.any(first.color != second.color)  # image noise
    grey = first.color.mean(axis=2)
    pellets = np.isin(first.instance_mask, heap_cell.pellet_ids)
    walls = np.isin(first.instance_mask, heap_cell.bin_ids[1:])
    assert pellets.sum() > 1000 and walls.sum() > 1000
    assert grey[pellets].mean() < 0.3 * grey[walls].mean()
    # The bin fills most of the image; the arm and the rod stay out of it.
    assert np.isin(first.instance_mask, heap_cell.bin_ids).mean() > 0.6
    assert not np.isin(first.instance_mask, [heap_cell.arm.body_id, heap_cell.gripper.body_id]).any()


def test_visible_fraction_is_one_in_the_open_and_lower_half_covered(empty_cell):
    cell = empty_cell
    alone = _lying(cell, (0.55, 0.04))
    # Straight below the camera a standing pellet shows only its top; a lying pellet held over
    # the top's +x half (not settled: truth only) hides half of it.
    covered = _upright(cell, SCENE.bin_center_xy)
    top, _ = _top(cell, covered)
    cover = cell.add_pellet(make_T(rotation_from_axis_angle([1, 0, 0], np.pi / 2), top + [R, 0.0, 0.01]), R, H)
    fractions = {t.body_id: t.visible_fraction for t in cell.truth()}
    assert fractions[alone] > 0.97 and fractions[cover] > 0.97
    assert 0.35 < fractions[covered] < 0.65


# -- picks ------------------------------------------------------------------------------------------
def test_a_pick_on_the_flat_top_at_the_true_pose_lands_in_the_tray(empty_cell):
    cell = empty_cell
    body = _upright(cell)
    position, normal = _top(cell, body)
    outcome = cell.pick(position, normal, normal, tray_slot=3)
    assert outcome.success and outcome.cause == "ok", outcome
    assert outcome.body_id == body and cell.in_tray(body) and not cell.in_bin(body)
    assert outcome.suction.seal_error_m < 0.1 * MM
    assert outcome.axis_error_rad < 15 * DEG  # a pellet grasped on its face stands upright
    assert body not in [t.body_id for t in cell.truth()]
    assert 3.0 < outcome.cycle_s < 15.0


@pytest.mark.parametrize("off_axis_mm, cause", [(0.0, "ok"), (5.0, "suction: seal")])
def test_a_side_pick_along_the_axis_seals_but_not_over_the_end(empty_cell, off_axis_mm, cause):
    # The 4 mm rim on the 6 mm cylinder: 0.85 mm off a plane, under the 1.2 mm tolerance; moved
    # 5 mm along the axis the rim hangs 1.5 mm past the end face.
    cell = empty_cell
    body = _lying(cell)
    T = cell.world.pose(body)
    crown = T[:3, 3] + [0.0, 0.0, R] + off_axis_mm * MM * T[:3, 2]
    outcome = cell.pick(crown, np.array([0.0, 0.0, 1.0]), T[:3, 2], tray_slot=0)
    assert outcome.cause == cause, outcome
    if cause == "ok":
        assert 0.5 * MM < outcome.suction.seal_error_m < cell.gripper.config.seal_tolerance
        assert cell.in_tray(body) and outcome.axis_error_rad < 10 * DEG  # lying along the tray's x
    else:
        assert cell.in_bin(body) and cell.gripper.held is None


def test_a_pick_5_mm_off_the_top_center_fails_to_seal(empty_cell):
    cell = empty_cell
    body = _upright(cell)
    position, normal = _top(cell, body)
    outcome = cell.pick(position + [5 * MM, 0.0, 0.0], normal, normal, tray_slot=0)
    assert not outcome.success and outcome.cause == "suction: seal", outcome
    assert cell.in_bin(body) and cell.gripper.held is None


@pytest.mark.parametrize("tilt_deg, cause", [(10.0, "ok"), (25.0, "suction: tilt")])
def test_a_pick_tilted_beyond_the_cup_limit_fails_with_tilt(empty_cell, tilt_deg, cause):
    cell = empty_cell
    body = _upright(cell)
    position, normal = _top(cell, body)
    tilted = rotation_from_axis_angle([0, 1, 0], np.radians(tilt_deg)) @ normal
    outcome = cell.pick(position, tilted, normal, tray_slot=1)
    assert outcome.cause == cause, outcome
    assert abs(outcome.suction.tilt_rad - np.radians(tilt_deg)) < 3 * DEG
    assert cell.in_tray(body) == (cause == "ok")


@pytest.mark.parametrize("lean_deg, cause", [(0.0, "ok"), (14.0, "collision")])
def test_a_pick_leaning_into_a_wall_is_a_collision(empty_cell, lean_deg, cause):
    # 15 mm from the +x wall: straight down is free; leaning 14 deg towards the wall (within the
    # cup's tilt limit) brings the rod through the wall below its rim.
    cell = empty_cell
    wall_x = SCENE.bin_center_xy[0] + SCENE.bin_inner_size[0] / 2
    body = _upright(cell, (wall_x - 0.015, 0.0))
    position, normal = _top(cell, body)
    lean = rotation_from_axis_angle([0, 1, 0], np.radians(lean_deg)) @ normal
    outcome = cell.pick(position, lean, normal, tray_slot=2)
    assert outcome.cause == cause, outcome
    assert np.allclose(cell.arm.joint_positions(), cell.home, atol=0.01)  # back home either way


@pytest.mark.parametrize("clearance, cause", [(None, "collision"), (0.005, "arm near the bin")])
def test_a_deep_pick_tilted_toward_a_wall_brings_the_wrist_onto_the_rim(clearance, cause):
    # A pellet on the floor 6 cm from the +y wall, approached 23 deg toward it: the rod clears
    # the rim (Eq. 2), the wrist beyond it does not. Planned against the bin, the pick is not tried.
    with World(seed=0) as world:
        cell = PelletBinCell(world, replace(EMPTY, plan_clearance=clearance))
        wall_y = SCENE.bin_center_xy[1] + SCENE.bin_inner_size[1] / 2
        body = _lying(cell, (0.655, wall_y - 0.058))
        top = cell.world.pose(body)[:3, 3] + [0.0, 0.0, R]
        normal = rotation_from_axis_angle([1, 0, 0], -np.radians(23.0)) @ np.array([0.0, 0.0, 1.0])
        start = world.time
        outcome = cell.pick(top, normal, np.array([0.0, 1.0, 0.0]), tray_slot=0)
        assert outcome.cause == cause, outcome
        assert np.allclose(cell.arm.joint_positions(), cell.home, atol=0.01)
        if clearance is not None:
            assert world.time == start and cell.in_bin(body)  # the arm never moved


def test_shaking_moves_the_heap_and_keeps_it_in_the_bin():
    with World(seed=4) as world:
        cell = PelletBinCell(world, replace(SCENE, num_pellets=20))
        before = {t.body_id: t.center for t in cell.truth()}
        cell.shake(np.random.default_rng(0))
        after = {t.body_id: t.center for t in cell.truth()}
        assert after.keys() == before.keys()
        moved = [np.linalg.norm(after[b] - before[b]) for b in before]
        assert np.median(moved) > 2 * MM


def test_a_full_tray_is_swapped_for_an_empty_one(empty_cell):
    cell = empty_cell
    tray = np.array([*cell.config.tray_center_xy, 0.0])
    body = cell.add_pellet(make_T(None, tray + [0.0, 0.0, cell._tray_floor_z + H / 2 + 0.001]), R, H)
    cell.settle(0.3)
    assert cell.in_tray(body)
    assert cell.swap_tray() == 1
    assert not cell.in_tray(body) and not cell.in_bin(body)
