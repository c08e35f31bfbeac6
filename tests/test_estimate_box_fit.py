"""upright_box: a resting box's pose and size from the points of its visible faces."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from manipercept.core.se3 import rotation_from_axis_angle
from manipercept.estimate.box_fit import upright_box


def visible_faces(size, yaw, center, rng, spacing=0.002, noise=0.0):
    """Points on the top and the two faces toward -x and -y of an upright box (what a camera
    above and in front sees), in a world frame with z up."""
    sx, sy, sz = size
    faces = []
    u, v = np.meshgrid(np.arange(-sx / 2, sx / 2, spacing), np.arange(-sy / 2, sy / 2, spacing))
    faces.append(np.column_stack([u.ravel(), v.ravel(), np.full(u.size, sz / 2)]))
    u, w = np.meshgrid(np.arange(-sx / 2, sx / 2, spacing), np.arange(-sz / 2, sz / 2, spacing))
    faces.append(np.column_stack([u.ravel(), np.full(u.size, -sy / 2), w.ravel()]))
    v, w = np.meshgrid(np.arange(-sy / 2, sy / 2, spacing), np.arange(-sz / 2, sz / 2, spacing))
    faces.append(np.column_stack([np.full(v.size, -sx / 2), v.ravel(), w.ravel()]))
    local = np.vstack(faces)
    R = rotation_from_axis_angle([0.0, 0.0, 1.0], yaw)
    return local @ R.T + center + rng.normal(0.0, noise, local.shape)


@settings(max_examples=30, deadline=None)
@given(sx=st.floats(0.04, 0.2), sy=st.floats(0.04, 0.2), sz=st.floats(0.03, 0.15), yaw=st.floats(-np.pi, np.pi))
def test_upright_box_recovers_center_extent_and_yaw(sx, sy, sz, yaw):
    center = np.array([0.4, -0.1, 0.05 + sz / 2])
    points = visible_faces((sx, sy, sz), yaw, center, np.random.default_rng(0))
    box = upright_box(points)
    # The trimmed percentiles shave 1 % per side; a 2 mm grid adds up to one spacing.
    long_side, short_side = max(sx, sy), min(sx, sy)
    assert np.allclose(box.extent, [long_side, short_side, sz], atol=0.006 + 0.02 * max(sx, sy, sz))
    assert np.linalg.norm(box.center - center) < 0.004 + 0.01 * max(sx, sy, sz)
    assert np.allclose(box.R[:, 2], [0.0, 0.0, 1.0])
    assert np.allclose(box.R.T @ box.R, np.eye(3), atol=1e-9)
    if long_side - short_side > 0.01:  # the long axis is the box's x or y axis, either sign
        x_axis, y_axis = np.array([np.cos(yaw), np.sin(yaw), 0.0]), np.array([-np.sin(yaw), np.cos(yaw), 0.0])
        long_axis = x_axis if sx >= sy else y_axis
        assert abs(box.R[:, 0] @ long_axis) > np.cos(np.radians(3.0))


def test_flying_pixels_are_trimmed():
    rng = np.random.default_rng(1)
    center = np.array([0.0, 0.0, 0.05])
    points = visible_faces((0.1, 0.06, 0.1), 0.3, center, rng, noise=0.0005)
    # 0.5 % of the points are mixed pixels: 1-5 cm further along the camera's line of sight
    # (the camera above and in front, toward -x -y +z).
    sight = np.array([1.0, 1.0, -1.0]) / np.sqrt(3.0)
    chosen = points[rng.choice(len(points), len(points) // 200)]
    flyers = chosen + rng.uniform(0.01, 0.05, (len(chosen), 1)) * sight
    box = upright_box(np.vstack([points, flyers]))
    assert np.allclose(box.extent, [0.1, 0.06, 0.1], atol=0.006)
    assert np.linalg.norm(box.center - center) < 0.005


def test_a_tilted_up_vector_gives_a_box_aligned_with_it():
    rng = np.random.default_rng(2)
    tilt = rotation_from_axis_angle([1.0, 0.0, 0.0], np.radians(20.0))
    points = visible_faces((0.12, 0.05, 0.08), 0.0, np.zeros(3), rng) @ tilt.T
    box = upright_box(points, up=tilt @ [0.0, 0.0, 1.0])
    assert np.allclose(box.R[:, 2], tilt[:, 2], atol=1e-9)
    assert np.allclose(box.extent, [0.12, 0.05, 0.08], atol=0.006)
