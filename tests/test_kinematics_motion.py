"""Motion model of a block on rails (seed 000, Sec. III-D): Eq. 8-10, edge cases, variants."""

import dataclasses
import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from manipercept.core.records import ObjectEstimate
from manipercept.core.se3 import angle_between
from manipercept.kinematics import (
    MotionModelConfig,
    assign_constraints,
    average_axis,
    estimate_motion_models,
    lambda_from_direction,
    pair_bearings_with_rods,
    permissible_direction,
    push_plan,
)
from manipercept.track import CentroidTracker, Track


def rig(yaw, block_position=0.05, spacing=0.1, center=(0.6, 0.0, 0.05)):
    """Rail direction, across direction, bearing and rod centroids of a two-rod rig."""
    along = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    across = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
    rods = np.array(center) + np.outer([0.5, -0.5], spacing * across)
    bearings = rods + block_position * along
    return along, across, bearings, rods


def track(track_id, label, centroid, axis=None, observations=10):
    c = np.asarray(centroid, dtype=np.float64)
    extras = {} if axis is None else {"axis": np.asarray(axis, dtype=np.float64)}
    return Track(track_id, label, c, c, c, c, np.zeros(3), np.eye(3) * 1e-4, observations, observations, 0.0, 1.0,
                 extras=extras)


def undirected_error(v, truth):
    return angle_between(v, truth, undirected=True)


@settings(max_examples=40, deadline=None)
@given(yaw=st.floats(-np.pi, np.pi), position=st.floats(0.01, 0.15), sign=st.sampled_from([-1.0, 1.0]))
def test_direction_is_exact_along_the_rail_for_any_yaw(yaw, position, sign):
    along, _, bearings, rods = rig(yaw, sign * position)
    for method in ("nearest", "pairs", "paper"):
        v = permissible_direction(bearings, rods, method)
        assert np.isclose(np.linalg.norm(v), 1.0) and undirected_error(v, along) < 1e-9
    # "paper" keeps Eq. 9's sign: the bearings' side of the rod centers.
    assert permissible_direction(bearings, rods, "paper") @ along == pytest.approx(sign)


def test_one_bearing_one_rod_is_their_line():
    v = permissible_direction([[0.3, 0.2, 0.1]], [[0.1, 0.2, 0.1]])
    np.testing.assert_allclose(v, [1, 0, 0], atol=1e-15)


def test_one_bearing_several_rods_uses_the_first_rod_observed():
    bearing = np.array([[0.0, 0.0, 0.0]])
    rods = np.array([[-0.1, -0.1, 0.0], [-0.05, 0.0, 0.0]])  # the paper ignores the nearer second rod
    for method in ("pairs", "paper"):
        v = permissible_direction(bearing, rods, method)
        assert undirected_error(v, [1, 1, 0]) < 1e-12
    np.testing.assert_allclose(permissible_direction(bearing, rods, "paper"), [np.sqrt(0.5), np.sqrt(0.5), 0])
    np.testing.assert_allclose(permissible_direction(bearing, rods, "nearest"), [1, 0, 0], atol=1e-15)


def test_several_bearings_one_rod_averages_the_lines_from_the_rod():
    rod = np.array([[0.0, 0.0, 0.0]])
    bearings = np.array([[0.1, 0.02, 0.0], [0.1, -0.01, 0.0], [0.2, 0.0, 0.03]])
    expected = (bearings - rod).mean(axis=0)
    for method in ("pairs", "paper"):
        assert undirected_error(permissible_direction(bearings, rod, method), expected) < 1e-12


def pairing_cost(bearings, rods, assignment, method):
    """Eq. 8 written out with the metrics' angle (summed pairwise angles of the lines), or
    the summed squared line lengths for "nearest"."""
    lines = [bearings[i] - rods[j] for i, j in enumerate(assignment)]
    if method == "nearest":
        return sum(float(line @ line) for line in lines)
    return sum(angle_between(a, b, method == "pairs") for a, b in itertools.combinations(lines, 2))


@pytest.mark.parametrize("method", ["paper", "pairs", "nearest"])
@pytest.mark.parametrize(("n", "m"), [(2, 2), (2, 3), (3, 3), (3, 2), (4, 2)])
def test_pairing_minimises_its_cost_over_all_pairings(n, m, method):
    rng = np.random.default_rng(10 * n + m)
    bearings, rods = rng.normal(0, 0.1, (n, 3)), rng.normal(0, 0.1, (m, 3))
    chosen = pair_bearings_with_rods(bearings, rods, method)
    if m >= n:
        candidates = list(itertools.permutations(range(m), n))
        assert len(set(chosen.tolist())) == n
    else:
        candidates = [a for a in itertools.product(range(m), repeat=n) if len(set(a)) == m]
        assert set(chosen.tolist()) == set(range(m))  # every rod has a bearing
    best = min(pairing_cost(bearings, rods, a, method) for a in candidates)
    assert pairing_cost(bearings, rods, chosen, method) == pytest.approx(best, abs=1e-12)


def test_several_of_both_pairs_bearings_with_their_own_rods():
    along, across, bearings, rods = rig(0.7, 0.06)
    bearings = bearings[::-1]  # listed in the other order: the pairing must find the pairs
    for method in ("nearest", "pairs", "paper"):
        assert pair_bearings_with_rods(bearings, rods, method).tolist() == [1, 0]
        assert undirected_error(permissible_direction(bearings, rods, method), along) < 1e-12
    # Each crossed line would be atan(0.1 / 0.06) = 59 degrees off the rail.
    crossed = bearings - rods
    assert all(np.degrees(undirected_error(line, along)) > 55 for line in crossed)


@pytest.mark.parametrize("yaw", [0.0, 0.5, -2.0])
def test_lines_pointing_opposite_ways_defeat_eq8_but_not_the_nearest_pairing(yaw):
    along, across, bearings, rods = rig(yaw, 0.0)
    rods = rods + np.outer([-0.10, 0.09], along)  # rod centers seen on either side of the block
    bearings = bearings + [0.0, 0.0, 0.005]  # and the bearings 5 mm high (the paper's z error)
    assert undirected_error(permissible_direction(bearings, rods, "nearest"), along) < 1e-9
    assert np.degrees(undirected_error(permissible_direction(bearings, rods, "paper"), along)) > 40
    # Undirected Eq. 8 prefers the crossed pairing here: its lines are antiparallel too.
    assert pair_bearings_with_rods(bearings, rods, "pairs").tolist() == [1, 0]
    assert np.degrees(undirected_error(permissible_direction(bearings, rods, "pairs"), along)) > 40
    # Without the z error, undirected Eq. 8 pairs right and aligns the signs; the paper's
    # raw mean of nearly opposite lines is mostly noise.
    flat = rig(yaw, 0.0)[2]
    assert undirected_error(permissible_direction(flat, rods, "pairs"), along) < 1e-9
    exact = rig(yaw, 0.0)[2] - np.outer([0.1, -0.1], along), rig(yaw, 0.0)[3]
    assert permissible_direction(exact[0], exact[1], "paper") is None  # exactly opposite: they cancel
    assert undirected_error(permissible_direction(exact[0], exact[1], "nearest"), along) < 1e-9


def test_no_direction_without_parts_or_when_the_lines_vanish():
    along, across, bearings, rods = rig(0.3, 0.0)  # bearings at the rod centers
    assert permissible_direction(bearings, rods, "nearest") is None
    assert permissible_direction(bearings, rods, "paper") is None
    # Undirected Eq. 8 takes the crossed pairing, whose lines are the rod spacing: across.
    assert undirected_error(permissible_direction(bearings, rods, "pairs"), across) < 1e-9
    assert permissible_direction(np.zeros((0, 3)), rods) is None
    assert permissible_direction(bearings, np.zeros((0, 3))) is None
    with pytest.raises(ValueError):
        permissible_direction(bearings, rods, "diagonal")
    with pytest.raises(ValueError, match="rod_axes"):
        permissible_direction(bearings, rods, "rod_axis")


def test_rod_axis_does_not_depend_on_where_the_bearings_sit():
    rng = np.random.default_rng(4)
    along, _, bearings, rods = rig(1.1, 0.0)  # pairs cannot tell anything here
    axes = np.array([along + rng.normal(0, 0.01, 3), -(along + rng.normal(0, 0.01, 3))])
    v = permissible_direction(bearings, rods, "rod_axis", rod_axes=axes, rod_weights=[30, 10])
    assert np.degrees(undirected_error(v, along)) < 1.5
    # Weights count: a poorly seen rod with few observations hardly moves the result.
    bad = np.array([along, [0.0, 0.0, 1.0]])
    assert np.degrees(undirected_error(average_axis(bad, [99, 1]), along)) < 1.0
    assert average_axis(np.zeros((2, 3))) is None


def test_lambda_of_eq10():
    np.testing.assert_allclose(lambda_from_direction([1, 0, 0]), [0, 1, 1, 1, 1, 1])
    np.testing.assert_allclose(lambda_from_direction([0, -2, 0]), [1, 0, 1, 1, 1, 1])
    half = 1 - np.sqrt(0.5)
    np.testing.assert_allclose(lambda_from_direction([1, -1, 0]), [half, half, 1, 1, 1, 1])


def test_multiple_blocks_get_their_own_parts():
    blocks = [track(0, "block", [0.6, 0.0, 0.05]), track(5, "block", [0.6, 1.0, 0.05])]
    bearings = [track(1, "bearing", [0.62, 0.05, 0.05]), track(6, "bearing", [0.6, 0.95, 0.05]),
                track(9, "bearing", [3.0, 3.0, 0.0])]  # far from both: nobody's
    rods = [track(2, "rod", [0.6, 0.05, 0.05]), track(7, "rod", [0.58, 0.95, 0.05])]
    groups = assign_constraints(blocks, bearings, rods, max_distance=0.5)
    assert {k: ([b.track_id for b in v[0]], [r.track_id for r in v[1]]) for k, v in groups.items()} == {
        0: ([1], [2]), 5: ([6], [7])}
    alone = assign_constraints(blocks[:1], bearings, rods, max_distance=0.5)
    assert [b.track_id for b in alone[0][0]] == [1, 6, 9]  # a single block takes all
    models = estimate_motion_models(blocks + bearings + rods, MotionModelConfig(method="paper"))
    assert [(m.block_id, m.bearing_ids, m.rod_ids) for m in models] == [(0, (1,), (2,)), (5, (6,), (7,))]
    np.testing.assert_allclose(models[0].direction, [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(models[1].direction, [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(models[0].lambda_matrix, np.diag([0, 1, 1, 1, 1, 1]), atol=1e-12)


def test_models_need_a_bearing_and_a_rod_and_respect_the_observation_count():
    parts = [track(0, "block", [0, 0, 0]), track(1, "bearing", [0.05, 0, 0]),
             track(2, "rod", [0, 0, 0], observations=2)]
    assert estimate_motion_models(parts[:2]) == []
    assert len(estimate_motion_models(parts)) == 1
    assert estimate_motion_models(parts, MotionModelConfig(min_observations=3)) == []


def test_rod_axis_method_uses_the_tracks_axes_and_falls_back_to_pairs():
    along = np.array([np.cos(0.3), np.sin(0.3), 0.0])
    parts = [track(0, "block", [0, 0, 0]), track(1, "bearing", [0, 0.05, 0]),
             track(2, "rod", [0, 0.05, 0], axis=along), track(3, "rod", [0, -0.05, 0], axis=-along)]
    (model,) = estimate_motion_models(parts, MotionModelConfig(method="rod_axis"))
    assert model.method == "rod_axis" and undirected_error(model.direction, along) < 1e-12
    no_axes = [parts[0], parts[1], track(2, "rod", [-0.05, 0.05, 0])]
    (fallback,) = estimate_motion_models(no_axes, MotionModelConfig(method="rod_axis"))
    assert fallback.method == "nearest"
    np.testing.assert_allclose(fallback.direction, [1, 0, 0], atol=1e-12)


def test_push_plan_starts_outside_the_face_and_travels_along_the_direction():
    center, extent = np.array([0.6, 0.0, 0.07]), np.array([0.08, 0.14, 0.04])
    start, goal = push_plan(center, extent, [1, 0, 0], approach_offset=0.05, travel=0.1, block_R=np.eye(3))
    np.testing.assert_allclose(start, [0.6 - 0.04 - 0.05, 0.0, 0.07])
    np.testing.assert_allclose(goal, start + [0.1, 0, 0])
    turned = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # block turned 90 deg about z
    start, _ = push_plan(center, extent, [2, 0, 0], block_R=turned)
    np.testing.assert_allclose(start, [0.6 - 0.07 - 0.05, 0.0, 0.07])
    start, goal = push_plan(center, extent, [0, -1, 0])  # orientation unknown: clear the half diagonal
    np.testing.assert_allclose(start, center + [0, 0.5 * np.linalg.norm(extent) + 0.05, 0])
    np.testing.assert_allclose(goal - start, [0, -0.1, 0])


@settings(max_examples=30, deadline=None)
@given(yaw=st.floats(-np.pi, np.pi), push_yaw=st.floats(-np.pi, np.pi))
def test_push_start_clears_the_box_by_the_offset(yaw, push_yaw):
    R = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    extent, d = np.array([0.08, 0.14, 0.04]), np.array([np.cos(push_yaw), np.sin(push_yaw), 0.0])
    start, _ = push_plan(np.zeros(3), extent, d, approach_offset=0.05, block_R=R)
    corners = (np.array(list(itertools.product([-0.5, 0.5], repeat=3))) * extent) @ R.T
    assert (corners @ d).min() - start @ d == pytest.approx(0.05)


def test_end_to_end_from_noisy_estimates_through_the_tracker():
    rng = np.random.default_rng(7)
    along, _, bearings, rods = rig(np.radians(30), 0.06)
    block = bearings.mean(axis=0) + [0, 0, 0.02]
    tracker = CentroidTracker()
    for k in range(50):
        parts = [("block", block)] + [("bearing", b) for b in bearings] + [("rod", r) for r in rods]
        estimates = [ObjectEstimate(label, c + rng.normal(0, 0.002, 3), 100, frame_id="world",
                                    extras={"axis": along + rng.normal(0, 0.02, 3)} if label == "rod" else {})
                     for label, c in parts]
        tracks = tracker.update(estimates, 0.1 * k)
    errors = {}
    for method in ("nearest", "pairs", "paper", "rod_axis"):
        (model,) = estimate_motion_models(tracks, MotionModelConfig(method=method))
        assert model.bearing_ids == (1, 2) and model.rod_ids == (3, 4)
        errors[method] = np.degrees(undirected_error(model.direction, along))
    assert max(errors["nearest"], errors["pairs"], errors["paper"]) < 1.5 and errors["rod_axis"] < 0.3


def test_rod_axis_ignores_a_spurious_rod_track():
    from manipercept.kinematics.motion_model import consensus_axis

    rail = np.array([0.6, 0.8, 0.0])
    axes = np.array([rail, rail + [0, 0, 0.001], [0.0, 0.3, 1.0]])  # third: a confused bearing seen end-on
    weights = np.array([40.0, 38.0, 12.0])
    direction = consensus_axis(axes, weights)
    assert np.arccos(min(1.0, abs(direction @ rail))) < 1e-3


def test_rarely_seen_block_tracks_do_not_take_the_constraints():
    rail = np.array([1.0, 0.0, 0.0])
    block = track(0, "block", [0.0, 0.0, 0.05])
    ghost = dataclasses.replace(track(5, "block", [0.0, 0.06, 0.05], observations=8), num_frames=200)
    parts = [track(1, "bearing", [0.03, 0.05, 0.0]), track(2, "rod", [0.0, 0.05, 0.0], axis=rail),
             track(3, "rod", [0.0, -0.05, 0.0], axis=rail)]
    config = MotionModelConfig(method="rod_axis", min_hit_rate=0.3)
    models = estimate_motion_models([block, ghost, *parts], config)
    assert [m.block_id for m in models] == [0]
    assert not estimate_motion_models([ghost, *parts], config)
