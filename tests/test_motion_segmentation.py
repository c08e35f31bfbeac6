"""Seed 001's motion segmentation on synthetic 2D-3D correspondences with known motions."""

from __future__ import annotations

import numpy as np
import pytest

from manipercept.bench.turntable import synthetic_correspondences
from manipercept.core.se3 import pose_error
from manipercept.errors import InputError
from manipercept.eval.segmentation import body_f1
from manipercept.segment.motion_segmentation import (
    MotionSegmentationConfig,
    needs_resegmentation,
    p3p_batch,
    se3_log,
    segment_motions,
)


def _check(pair, segmentation, bodies: int) -> None:
    f1, matched = body_f1(segmentation.labels, pair.truth)
    assert len(segmentation.bodies) == bodies and matched == bodies
    assert f1.min() >= 0.97, f1
    for label, body in enumerate(segmentation.bodies):  # the pose moves the body's points as the truth does
        truth = np.bincount(pair.truth[(segmentation.labels == label) & (pair.truth >= 0)]).argmax()
        points = pair.points_prev[pair.truth == truth]
        moved_by = [points @ T[:3, :3].T + T[:3, 3] for T in (body.T_curr_prev, pair.T_curr_prev[truth])]
        assert np.linalg.norm(moved_by[0] - moved_by[1], axis=1).mean() < 1e-3  # mostly along the view
        assert pose_error(body.T_curr_prev, pair.T_curr_prev[truth])[1] < np.radians(0.2)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_workpiece_and_tool_of_the_paper_sizes_with_outliers(seed):
    pair = synthetic_correspondences(np.random.default_rng(seed), outlier_fraction=0.25)
    segmentation = segment_motions(pair.points_prev, pair.pixels_curr, pair.K, rng=np.random.default_rng(seed))
    _check(pair, segmentation, 2)
    assert segmentation.bodies[0].num_inliers > segmentation.bodies[1].num_inliers  # workpiece = O_1
    assert segmentation.timings_ms["total"] > 0


@pytest.mark.parametrize("seed", [0, 1])
def test_three_bodies_workpiece_tool_and_a_static_fixture(seed):
    pair = synthetic_correspondences(np.random.default_rng(seed), background_points=800)
    _check(pair, segment_motions(pair.points_prev, pair.pixels_curr, pair.K, rng=np.random.default_rng(seed)), 3)


def test_p3p_recovers_an_exact_pose():
    rng = np.random.default_rng(0)
    points = rng.uniform(-0.03, 0.03, (50, 3)) + [0.0, 0.0, 0.5]
    angle = 0.1
    R = np.array([[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]])
    t = np.array([0.01, -0.02, 0.03])
    rays = points @ R.T + t
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    rotations, translations, fourth = p3p_batch(points, rays, np.array([[0, 1, 2, 3], [4, 5, 6, 7]]))
    assert np.allclose(rotations, R, atol=1e-8) and np.allclose(translations, t, atol=1e-8)
    assert (fourth < 1e-12).all()


def test_one_body_without_outliers():
    pair = synthetic_correspondences(np.random.default_rng(3), tool_points=0, outlier_fraction=0.0)
    _check(pair, segment_motions(pair.points_prev, pair.pixels_curr, pair.K, rng=np.random.default_rng(3)), 1)


def test_thirty_percent_outliers_equal_sizes():
    pair = synthetic_correspondences(np.random.default_rng(4), workpiece_points=1000, tool_points=1000,
                                     outlier_fraction=0.3)
    _check(pair, segment_motions(pair.points_prev, pair.pixels_curr, pair.K, rng=np.random.default_rng(4)), 2)


def test_the_same_seed_gives_the_same_segmentation():
    pair = synthetic_correspondences(np.random.default_rng(5))
    first, second = (segment_motions(pair.points_prev, pair.pixels_curr, pair.K, rng=np.random.default_rng(7))
                     for _ in range(2))
    assert np.array_equal(first.labels, second.labels)
    assert np.allclose(first.bodies[0].T_curr_prev, second.bodies[0].T_curr_prev)


def test_too_few_points_give_no_bodies_and_a_reason():
    pair = synthetic_correspondences(np.random.default_rng(6), workpiece_points=10, tool_points=0)
    segmentation = segment_motions(pair.points_prev, pair.pixels_curr, pair.K)
    assert segmentation.bodies == () and (segmentation.labels == -1).all()
    assert "min_body_points" in segmentation.reason


def test_bad_input_is_an_input_error():
    K = np.diag([500.0, 500.0, 1.0])
    with pytest.raises(InputError, match="pixels_curr"):
        segment_motions(np.ones((20, 3)), np.ones((19, 2)), K)
    with pytest.raises(InputError, match="in front"):
        segment_motions(-np.ones((20, 3)), np.ones((20, 2)), K)


def test_se3_log_of_a_pure_translation_and_a_turn():
    assert np.allclose(se3_log(np.zeros((1, 3)), np.array([[0.1, 0.2, 0.3]])), [[0.1, 0.2, 0.3, 0, 0, 0]])
    # A turn of pi/2 about z with rho = (1, 0, 0): t = V rho = (sin, 1 - cos, 0) / theta.
    theta = np.pi / 2
    t = np.array([[np.sin(theta), 1 - np.cos(theta), 0.0]]) / theta
    assert np.allclose(se3_log(np.array([[0, 0, theta]]), t), [[1, 0, 0, 0, 0, theta]])


def test_resegmentation_when_a_body_keeps_too_few_points():
    config = MotionSegmentationConfig(resegment_points=50)
    assert needs_resegmentation([], config) and needs_resegmentation([400, 49], config)
    assert not needs_resegmentation([400, 50], config)


def test_body_f1_matches_bodies_one_to_one():
    truth = np.array([0, 0, 0, 1, 1, -1])
    f1, matched = body_f1(np.array([1, 1, 1, 0, 0, 0]), truth)  # names swapped, one outlier taken
    assert matched == 2 and np.isclose(f1[0], 1.0) and np.isclose(f1[1], 2 * (2 / 3) / (2 / 3 + 1))
