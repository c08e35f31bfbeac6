"""The part estimator factory: each method and shape gives the estimator it names."""

import numpy as np
import pytest

from manipercept.core.se3 import rotation_from_axis_angle
from manipercept.estimate import minimal_obb, part_estimator
from manipercept.estimate.box_fit import upright_box

MM = 1e-3


def visible_box_faces(size, yaw, rng, count=3000):
    """Points on the top and front faces of an upright box centered at the origin, turned by ``yaw``."""
    half = np.asarray(size) / 2
    top = rng.uniform(-half, half, (count, 3))
    top[:, 2] = half[2]
    front = rng.uniform(-half, half, (count, 3))
    front[:, 0] = half[0]
    return np.vstack([top, front]) @ rotation_from_axis_angle([0.0, 0.0, 1.0], yaw).T


def test_unknown_method_or_shape_is_refused():
    with pytest.raises(ValueError, match="centroid method"):
        part_estimator("median")
    with pytest.raises(ValueError, match="shape"):
        part_estimator("obb", "sphere")


def test_point_methods_give_the_minimal_box_and_the_named_centroid():
    points = visible_box_faces((0.08, 0.14, 0.04), 0.3, np.random.default_rng(0))
    mean = part_estimator("mean")("block", points, "world")
    obb = part_estimator("obb")("block", points, "world")
    np.testing.assert_array_equal(mean.centroid, points.mean(axis=0))
    np.testing.assert_array_equal(obb.centroid, minimal_obb(points).center)
    np.testing.assert_array_equal(mean.obb.extent, obb.obb.extent)
    assert mean.label == "block" and mean.frame_id == "world" and mean.num_points == len(points)
    assert not mean.extras and not obb.extras


def test_a_rod_carries_its_long_axis_whatever_the_method():
    rng = np.random.default_rng(1)
    axis = np.array([np.cos(0.4), np.sin(0.4), 0.0])
    points = np.outer(rng.uniform(-0.15, 0.15, 2000), axis) + rng.normal(0.0, 0.002, (2000, 3))
    for method in ("mean", "obb"):
        estimate = part_estimator(method, "rod")("rod", points, "world")
        assert abs(abs(estimate.extras["axis"] @ axis) - 1.0) < 1e-4
    assert "axis" not in part_estimator("obb", "cylinder")("bearing", points, "world").extras


def test_the_shape_fit_of_a_box_is_upright_only_when_gravity_is_known():
    points = visible_box_faces((0.08, 0.14, 0.04), 0.3, np.random.default_rng(2))
    fit = part_estimator("shape", "box")
    upright = fit("block", points, "world", up=np.array([0.0, 0.0, 1.0]))
    np.testing.assert_array_equal(upright.centroid, upright_box(points).center)
    assert np.linalg.norm(upright.centroid) < 2 * MM  # the unseen half completed
    unposed = fit("block", points, "static_camera")
    np.testing.assert_array_equal(unposed.centroid, minimal_obb(points).center)


def test_the_shape_fit_of_a_cylinder_weighs_its_axis_by_points_and_length():
    rng = np.random.default_rng(3)
    theta, along = rng.uniform(-1.2, 1.2, 4000), rng.uniform(-0.1, 0.1, 4000)
    radius = 0.012
    # The visible half of a cylinder along x, seen from above (the viewpoint at z = 0.5).
    points = np.column_stack([along, radius * np.sin(theta), radius * np.cos(theta)])
    estimate = part_estimator("shape", "cylinder")("bearing", points, "world", viewpoint=np.array([0.0, 0.0, 0.5]))
    assert np.linalg.norm(estimate.centroid) < 1 * MM
    weight = np.linalg.norm(estimate.extras["axis"])
    length = estimate.obb.extent[0]
    assert weight == pytest.approx(len(points) * length**2)
    assert abs(estimate.extras["axis"][0]) / weight > 1 - 1e-4
