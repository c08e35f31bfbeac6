"""Centroid tracker (seed 000, Sec. III-C): Eq. 4-7, gating, association, occlusion."""

import dataclasses

import numpy as np
import pytest
from scipy.linalg import solve_discrete_lyapunov

from manipercept.core.config import apply_overrides
from manipercept.core.records import ObjectEstimate, OrientedBox
from manipercept.track import CentroidTracker, TrackerConfig, constant_velocity_transition, q_discrete_white_noise


def estimate(label, centroid, extent=None, **extras):
    box = None if extent is None else OrientedBox(np.asarray(centroid, float), np.asarray(extent, float), np.eye(3))
    return ObjectEstimate(label, np.asarray(centroid, dtype=np.float64), 100, obb=box, frame_id="world",
                          extras={k: np.asarray(v, dtype=np.float64) for k, v in extras.items()})


def test_q_is_eq7_and_filterpy_discrete_white_noise():
    Q = q_discrete_white_noise(0.1, 1.0)
    I3 = np.eye(3)
    eq7 = 1e-4 * np.block([[0.25 * I3, 5 * I3], [5 * I3, 100 * I3]])
    np.testing.assert_allclose(Q, eq7, rtol=1e-12, atol=0)
    # filterpy Q_discrete_white_noise(dim=2, dt=0.1, var=1) = [[dt^4/4, dt^3/2], [dt^3/2, dt^2]].
    np.testing.assert_allclose(Q[[0, 3]][:, [0, 3]], [[2.5e-5, 5e-4], [5e-4, 1e-2]], rtol=1e-12)
    assert np.all(np.linalg.eigvalsh(q_discrete_white_noise(0.033, 2.0)) >= -1e-18)


def _steady_state_position_std(sigma_true: float, dt: float = 0.1) -> float:
    """Per-axis position std of the paper's filter at steady state on a static point (1-D)."""
    F, Q = np.array([[1.0, dt], [0.0, 1.0]]), np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]])
    H, P = np.array([[1.0, 0.0]]), 1000.0 * np.eye(2)
    for _ in range(500):
        P = F @ P @ F.T + Q
        K = P @ H.T / (P[0, 0] + 0.25**2)
        P = (np.eye(2) - K @ H) @ P
    A = (np.eye(2) - K @ H) @ F  # error recursion e_k = A e_{k-1} + K v_k on a static truth
    return float(np.sqrt(solve_discrete_lyapunov(A, sigma_true**2 * K @ K.T)[0, 0]))


def test_kalman_converges_on_static_points_with_the_papers_tuning():
    rng = np.random.default_rng(3)
    sigma, frames = 0.01, 50
    truths = np.column_stack([np.arange(300) * 10.0, np.zeros(300), np.full(300, 0.3)])  # far apart: one track each
    tracker = CentroidTracker(TrackerConfig(gate_default=0.5))
    for k in range(frames):
        noisy = truths + rng.normal(0.0, sigma, truths.shape)
        tracks = tracker.update([estimate("part", c) for c in noisy], stamp=0.1 * k)
    assert len(tracks) == 300 and all(t.num_observations == frames for t in tracks)
    errors = np.array([t.centroid_filtered for t in tracks]) - truths
    averages = np.array([t.centroid_average for t in tracks]) - truths
    # Unbiased, and the spread is the steady state of P, R, Q (0.44 sigma): the paper's R is
    # far larger than this noise, so the filter smooths rather than tracks.
    assert abs(errors.mean()) < 0.05 * sigma  # ~3.5 standard errors of the mean
    expected = _steady_state_position_std(sigma)
    assert 0.40 * sigma < expected < 0.47 * sigma
    assert abs(errors.std() / expected - 1.0) < 0.08
    assert abs(averages.std() / (sigma / np.sqrt(10)) - 1.0) < 0.08
    assert np.sqrt(np.mean(errors**2)) < sigma / 2  # the filter clearly beats one measurement


def test_first_observation_starts_at_the_measurement_with_zero_velocity():
    tracker = CentroidTracker()
    (track,) = tracker.update([estimate("block", [0.9, 0.0, 0.26])], stamp=0.0)
    np.testing.assert_allclose(track.centroid_filtered, [0.9, 0.0, 0.26])
    np.testing.assert_allclose(track.velocity, 0.0)
    assert np.all(np.diag(track.position_covariance) < 0.25**2 * 1.001)


def test_constant_velocity_is_tracked_and_coasts_through_occlusion():
    config = TrackerConfig(coast_velocity_half_life=float("inf"))
    tracker = CentroidTracker(config)
    velocity = np.array([0.1, -0.05, 0.0])
    for k in range(60):
        tracks = tracker.update([estimate("block", velocity * 0.1 * k)], stamp=0.1 * k)
    np.testing.assert_allclose(tracks[0].velocity, velocity, atol=2e-3)
    for k in range(60, 70):  # occluded for a second: the constant-velocity prediction goes on
        tracks = tracker.update([], stamp=0.1 * k)
    np.testing.assert_allclose(tracks[0].centroid_filtered, velocity * 6.9, atol=3e-3)
    assert tracks[0].num_observations == 60 and tracks[0].last_seen == pytest.approx(5.9)


def test_process_noise_fixed_equals_scaled_at_the_papers_rate_and_differs_otherwise():
    def run(config, dt):
        tracker = CentroidTracker(config)
        rng = np.random.default_rng(0)
        for k in range(20):
            tracks = tracker.update([estimate("rod", rng.normal(0, 0.01, 3))], stamp=dt * k)
        return tracks[0].centroid_filtered

    fixed, scaled = TrackerConfig(process_noise="fixed"), TrackerConfig(process_noise="scaled")
    np.testing.assert_allclose(run(fixed, 0.1), run(scaled, 0.1), atol=1e-12)
    assert not np.allclose(run(fixed, 0.033), run(scaled, 0.033), atol=1e-6)
    np.testing.assert_allclose(constant_velocity_transition(0.5)[:3, 3:], 0.5 * np.eye(3))


def test_moving_average_is_the_mean_of_the_last_ten():
    tracker = CentroidTracker(TrackerConfig(output="average"))
    centroids = np.array([[0.01 * k, 0.002 * (k % 3), 0.0] for k in range(15)])
    for k, c in enumerate(centroids):
        tracks = tracker.update([estimate("bearing", c)], stamp=0.1 * k)
        seen = centroids[max(0, k - 9): k + 1]
        np.testing.assert_allclose(tracks[0].centroid_average, seen.mean(axis=0), atol=1e-15)
        np.testing.assert_allclose(tracks[0].centroid, tracks[0].centroid_average)
        np.testing.assert_array_equal(tracks[0].last_centroid, c)
    assert not np.allclose(tracks[0].centroid_filtered, tracks[0].centroid_average)


def test_kalman_can_measure_the_average_instead():
    tracker = CentroidTracker(TrackerConfig(kalman_measurement="average"))
    tracker.update([estimate("rod", [0.0, 0.0, 0.0])], 0.0)
    (track,) = tracker.update([estimate("rod", [0.2, 0.0, 0.0])], 0.1)
    # The filter saw the mean 0.1, not 0.2: its estimate lies between the state and 0.1.
    assert 0.0 < track.centroid_filtered[0] < 0.1 + 1e-12


def static_tracker(labels, config=TrackerConfig()):
    """A tracker with one track per label, seen five times at rest at the origin."""
    tracker = CentroidTracker(config)
    for k in range(5):
        tracker.update([estimate(label, [0, 0, 0]) for label in labels], 0.1 * k)
    return tracker


@pytest.mark.parametrize(("label", "inside", "outside"), [("bearing", 0.29, 0.31), ("rod", 0.49, 0.51),
                                                          ("block", 4.0, 5.1), ("other", 0.49, 0.51)])
def test_gates_follow_the_label(label, inside, outside):
    tracker = static_tracker([label])
    tracker.update([estimate(label, [0, inside, 0])], 0.5)
    assert tracker.last_track_ids == [0]
    tracker = static_tracker([label])
    tracker.update([estimate(label, [0, 0, outside])], 0.5)
    assert tracker.last_track_ids == [1]


def test_labels_never_mix():
    tracker = static_tracker(["bearing"])
    tracks = tracker.update([estimate("rod", [0, 0, 0])], 0.5)
    assert tracker.last_track_ids == [1] and [t.label for t in tracks] == ["bearing", "rod"]


def test_label_gates_and_overrides_from_the_command_line():
    config = apply_overrides(TrackerConfig(), ["label_gates=cylinder:0.1,handle:0.2", "association=greedy"])
    assert config.gates()["cylinder"] == 0.1 and config.gates()["handle"] == 0.2 and config.association == "greedy"
    tracker = static_tracker(["cylinder"], config)
    tracker.update([estimate("cylinder", [0.15, 0, 0]), estimate("other", [0, 0, 0])], 0.5)
    assert tracker.last_track_ids == [1, 2]
    with pytest.raises(ValueError, match="label:metres"):
        TrackerConfig(label_gates=("cylinder",)).gates()
    with pytest.raises(ValueError, match="label:metres"):
        TrackerConfig(label_gates=("cylinder:wide",)).gates()


def two_bearings_then_ambiguous_frame(association):
    # A gate below the bearings' 0.1 m spacing: with the paper's 0.3 m the greedy rule merges
    # them into one track in the first frame (see the test below).
    tracker = CentroidTracker(TrackerConfig(association=association, gate_bearing=0.08))
    for k in range(5):
        tracker.update([estimate("bearing", [0, 0.05, 0]), estimate("bearing", [0, -0.05, 0])], 0.1 * k)
    # Both estimates are nearest bearing 0; bearing 1 (at -0.05) is 0.06 m from the second.
    tracks = tracker.update([estimate("bearing", [0, 0.045, 0]), estimate("bearing", [0, 0.01, 0])], 0.5)
    return tracker, tracks


def test_one_to_one_assignment_keeps_two_close_bearings_apart():
    tracker, tracks = two_bearings_then_ambiguous_frame("assignment")
    assert tracker.last_track_ids == [0, 1]
    assert [t.num_observations for t in tracks] == [6, 6]


def test_greedy_variant_reproduces_the_papers_rule():
    tracker, tracks = two_bearings_then_ambiguous_frame("greedy")
    assert tracker.last_track_ids == [0, 0]  # each estimate goes to its nearest track
    assert [t.num_observations for t in tracks] == [7, 5]
    # Within a frame, a track started by one estimate is a candidate for the next, so two
    # bearings 0.1 m apart (the rig's rod spacing) become one track under the paper's gates.
    greedy = CentroidTracker(TrackerConfig(association="greedy"))
    greedy.update([estimate("bearing", [0, 0.05, 0]), estimate("bearing", [0, -0.05, 0])], 0.0)
    assert greedy.last_track_ids == [0, 0]
    paired = CentroidTracker()
    paired.update([estimate("bearing", [0, 0.05, 0]), estimate("bearing", [0, -0.05, 0])], 0.0)
    assert paired.last_track_ids == [0, 1]


def test_assignment_pairs_as_many_as_the_gates_allow():
    tracker = CentroidTracker()
    for k in range(5):
        tracker.update([estimate("bearing", [0, 0, 0]), estimate("bearing", [0.5, 0, 0])], 0.1 * k)
    # Nearest-first would give the 0.24 estimate to track 0, leaving -0.02 with no track
    # within 0.3 m; the assignment keeps both inside their gates.
    tracker.update([estimate("bearing", [0.24, 0, 0]), estimate("bearing", [-0.02, 0, 0])], 0.5)
    assert tracker.last_track_ids == [1, 0]


def test_occluded_tracks_persist_and_are_found_again():
    rng = np.random.default_rng(2)
    rod, bearing = np.array([0.5, 0.1, 0.05]), np.array([0.55, 0.1, 0.05])
    tracker = CentroidTracker()  # velocity half-life 0.5 s while unobserved
    for k in range(20):
        tracks = tracker.update([estimate("rod", rod + rng.normal(0, 0.003, 3)), estimate("bearing", bearing)], 0.1 * k)
    seen, velocity = tracks[0].centroid_filtered, tracks[0].velocity
    assert np.linalg.norm(velocity) > 1e-4  # noise gives the static rod a small velocity
    for k in range(20, 320):  # thirty seconds without the rod
        tracks = tracker.update([estimate("bearing", bearing)], 0.1 * k)
    rod_track = tracks[0]
    assert rod_track.label == "rod" and rod_track.num_observations == 20 and rod_track.last_seen == pytest.approx(1.9)
    # It coasts along a geometric series of damped velocities: a bounded drift, not v * 30 s.
    decay = 0.5 ** (0.1 / 0.5)
    np.testing.assert_allclose(rod_track.centroid_filtered - seen, velocity * 0.1 / (1 - decay), rtol=1e-6, atol=1e-12)
    assert np.linalg.norm(rod_track.centroid_filtered - rod) < 0.01
    tracker.update([estimate("rod", rod + [0.01, 0, 0])], 32.0)
    assert tracker.last_track_ids == [0]


def test_velocity_of_an_unobserved_track_decays_with_the_half_life():
    tracker = CentroidTracker(TrackerConfig(coast_velocity_half_life=0.5))
    for k in range(30):
        tracker.update([estimate("block", [0.1 * 0.1 * k, 0, 0])], 0.1 * k)
    before = tracker.tracks()[0].velocity[0]
    for k in range(30, 35):
        tracks = tracker.update([], 0.1 * k)
    assert tracks[0].velocity[0] == pytest.approx(before * 0.5, rel=1e-9)


def test_tracks_are_dropped_after_max_unseen_time():
    tracker = CentroidTracker(TrackerConfig(max_unseen_time=1.0))
    tracker.update([estimate("rod", [0, 0, 0]), estimate("block", [1, 0, 0])], 0.0)
    assert len(tracker.update([estimate("block", [1, 0, 0])], 1.0)) == 2
    tracks = tracker.update([estimate("block", [1, 0, 0])], 1.05)
    assert [t.track_id for t in tracks] == [1]


def test_boxes_with_a_side_over_300_mm_are_rejected():
    tracker = CentroidTracker()
    tracks = tracker.update([
        estimate("block", [0, 0, 0], extent=[0.31, 0.1, 0.1]),
        estimate("rod", [0, 0, 0], extent=[0.05, 0.29, 0.01]),
        estimate("bearing", [0, 0, 0]),  # no box: passes
    ], 0.0)
    assert tracker.last_track_ids == [None, 0, 1] and [t.label for t in tracks] == ["rod", "bearing"]
    exempt = CentroidTracker(TrackerConfig(box_check_exempt_labels=("rod",)))
    exempt.update([estimate("rod", [0, 0, 0], extent=[0.4, 0.012, 0.012])], 0.0)
    assert exempt.last_track_ids == [0]


def test_axis_extras_are_averaged_with_signs_aligned():
    rng = np.random.default_rng(1)
    rail = np.array([np.cos(0.4), np.sin(0.4), 0.0])
    tracker = CentroidTracker()
    for k in range(40):
        axis = (rail + rng.normal(0, 0.02, 3)) * (1 if k % 2 else -1) * 3.0  # any sign, any length
        tracks = tracker.update([estimate("rod", [0, 0, 0], axis=axis, normal=[0, 0, 1 + 0.1 * (k % 2)])], 0.1 * k)
    axis = tracks[0].axis
    assert np.isclose(np.linalg.norm(axis), 1.0) and abs(axis @ rail) > np.cos(np.radians(1.0))
    np.testing.assert_allclose(tracks[0].extras["normal"], [0, 0, 1.05])  # directed extras: plain mean
    with pytest.raises(ValueError):
        tracks[0].axis[0] = 0.0  # records are read-only


def test_extent_is_a_high_percentile_per_sorted_side():
    tracker = CentroidTracker(TrackerConfig(extent_percentile=90.0))
    sides = [[0.04, 0.14, 0.08]] * 18 + [[0.2, 0.05, 0.05], [0.03, 0.1, 0.07]]  # one outlier, one partial view
    for k, extent in enumerate(sides):
        tracks = tracker.update([estimate("block", [0, 0, 0], extent=extent)], 0.1 * k)
    np.testing.assert_allclose(tracks[0].extent, [0.14, 0.08, 0.04])
    np.testing.assert_array_equal(tracker.tracks()[0].extent, tracks[0].extent)


def test_bad_input_is_refused():
    tracker = CentroidTracker()
    tracker.update([estimate("rod", [0, 0, 0])], 1.0)
    with pytest.raises(ValueError, match="earlier"):
        tracker.update([], 0.5)
    with pytest.raises(ValueError, match="camera frame"):
        tracker.update([dataclasses.replace(estimate("rod", [0, 0, 0]), frame_id="camera")], 2.0)
    with pytest.raises(ValueError, match="works in 'world'"):
        tracker.update([dataclasses.replace(estimate("rod", [0, 0, 0]), frame_id="base")], 2.0)
    tracker.reset()
    assert tracker.update([], 0.0) == []


def test_filter_equals_a_plain_six_state_kalman_filter_with_eq5_to_eq7():
    """The tracker keeps one 2 x 2 covariance per track; a textbook 6 x 6 filter must agree."""
    rng = np.random.default_rng(5)
    config = TrackerConfig(coast_velocity_half_life=float("inf"))
    tracker = CentroidTracker(config)
    x, P = None, None
    H, R = np.hstack([np.eye(3), np.zeros((3, 3))]), 0.25**2 * np.eye(3)
    stamp = 0.0
    for k in range(40):
        stamp += rng.uniform(0.02, 0.2)
        z = np.array([0.5, 0.1, 0.2]) + 0.3 * stamp * np.array([1.0, -0.5, 0.2]) + rng.normal(0, 0.01, 3)
        seen = not (15 <= k < 22)  # an occlusion in the middle
        tracks = tracker.update([estimate("block", z)] if seen else [], stamp)
        if x is None:
            x, P, last = np.hstack([z, np.zeros(3)]), 1000.0 * np.eye(6), stamp
        else:
            F, Q = constant_velocity_transition(stamp - last), q_discrete_white_noise(stamp - last)
            x, P, last = F @ x, F @ P @ F.T + Q, stamp
        if seen:
            K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
            x, P = x + K @ (z - H @ x), (np.eye(6) - K @ H) @ P
        np.testing.assert_allclose(tracks[0].centroid_filtered, x[:3], rtol=0, atol=1e-12)
        np.testing.assert_allclose(tracks[0].velocity, x[3:], rtol=0, atol=1e-10)
        np.testing.assert_allclose(tracks[0].position_covariance, P[:3, :3], rtol=1e-9, atol=1e-15)


def test_axes_are_weighted_by_their_length_and_hit_rate_counts_frames():
    tracker = CentroidTracker()
    good, poor = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    tracker.update([estimate("rod", [0, 0, 0], axis=10.0 * good)], 0.0)
    tracker.update([estimate("rod", [0, 0, 0], axis=-1.0 * good)], 0.1)
    (rod,) = tracker.update([estimate("rod", [0, 0, 0], axis=0.5 * poor)], 0.2)
    assert np.arccos(abs(rod.axis @ good)) < np.arctan(0.5 / 11.0) + 1e-9
    for k in range(3):
        (rod,) = tracker.update([], 0.3 + 0.1 * k)
    assert rod.num_frames == 6 and rod.hit_rate == pytest.approx(0.5)


def test_axis_gate_keeps_a_stray_axis_out():
    tracker = CentroidTracker(TrackerConfig(axis_gate_rad=0.05))
    rail = np.array([1.0, 0.0, 0.0])
    for k in range(3):
        tracker.update([estimate("rod", [0, 0, 0], axis=rail)], 0.1 * k)
    (rod,) = tracker.update([estimate("rod", [0, 0, 0], axis=100.0 * np.array([0.0, 1.0, 0.0]))], 0.3)
    assert np.allclose(rod.axis, rail)


def test_axis_gate_lets_a_track_recover_from_stray_first_axes():
    tracker = CentroidTracker(TrackerConfig(axis_gate_rad=0.05))
    rail, across = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    for k in range(3):  # the rod first seen end-on: three heavy axes across the rail
        tracker.update([estimate("rod", [0, 0, 0], axis=50.0 * across)], 0.1 * k)
    for k in range(3, 7):  # then seen whole, any sign: the held axes outnumber and outweigh by the 4th
        (rod,) = tracker.update([estimate("rod", [0, 0, 0], axis=(-1) ** k * 60.0 * rail)], 0.1 * k)
        assert (abs(rod.axis @ across) > 0.999) == (k < 6)
    assert abs(rod.axis @ rail) > 0.999
    (rod,) = tracker.update([estimate("rod", [0, 0, 0], axis=500.0 * across)], 0.7)
    assert abs(rod.axis @ rail) > 0.999  # the strays, now held, do not win back with one more
