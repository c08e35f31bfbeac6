"""Property tests: projection round trips, SE(3) algebra, oriented boxes under rotation."""

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from manipercept.core import CameraIntrinsics, apply, compose, depth_to_point_map, invert, make_T, rotation_angle
from manipercept.core.se3 import look_at, rotation_from_axis_angle
from manipercept.estimate import minimal_obb

finite = st.floats(-10, 10, allow_nan=False)


@st.composite
def transforms(draw):
    quat = draw(arrays(np.float64, 4, elements=st.floats(-1, 1)).filter(lambda q: np.linalg.norm(q) > 0.1))
    t = draw(arrays(np.float64, 3, elements=finite))
    return make_T(Rotation.from_quat(quat).as_matrix(), t)


@st.composite
def cameras(draw):
    width = draw(st.integers(32, 2048))
    height = draw(st.integers(32, 2048))
    fx = draw(st.floats(50, 3000))
    fy = fx * draw(st.floats(0.9, 1.1))
    K = np.array([[fx, 0, draw(st.floats(0, width))], [0, fy, draw(st.floats(0, height))], [0, 0, 1]])
    distortion = draw(st.sampled_from([np.zeros(5), np.array([-0.12, 0.03, 0.001, -0.0005, 0.0])]))
    return CameraIntrinsics(K, width, height, distortion)


@given(transforms())
def test_inverse_composes_to_identity(T):
    np.testing.assert_allclose(compose(T, invert(T)), np.eye(4), atol=1e-9)
    np.testing.assert_allclose(invert(invert(T)), T, atol=1e-9)


@given(transforms(), transforms(), transforms(), arrays(np.float64, (5, 3), elements=finite))
def test_compose_is_associative_and_matches_apply(T_a_b, T_b_c, T_c_d, points_d):
    np.testing.assert_allclose(compose(compose(T_a_b, T_b_c), T_c_d), compose(T_a_b, compose(T_b_c, T_c_d)), atol=1e-8)
    np.testing.assert_allclose(apply(compose(T_a_b, T_b_c), points_d), apply(T_a_b, apply(T_b_c, points_d)), atol=1e-8)


@given(arrays(np.float64, 3, elements=st.floats(-1, 1)).filter(lambda a: np.linalg.norm(a) > 0.1),
       st.floats(0, np.pi))
def test_rotation_angle_of_axis_angle(axis, angle):
    assert abs(rotation_angle(rotation_from_axis_angle(axis, angle)) - angle) < 1e-6


@settings(max_examples=60)
@given(cameras(), st.floats(0.05, 1), st.floats(0.05, 1), st.floats(0.1, 20))
def test_project_backproject_round_trip(camera, fu, fv, depth):
    pixel = np.array([[fu * camera.width, fv * camera.height]])
    # The distortion polynomial describes a lens within its field of view; beyond ~50 degrees
    # off axis it folds over and has no unique inverse (the radial factor stops growing).
    if camera.has_distortion:
        assume(np.hypot((pixel[0, 0] - camera.cx) / camera.fx, (pixel[0, 1] - camera.cy) / camera.fy) < 1.2)
    point = camera.backproject(pixel, np.array([depth]))
    assert abs(point[0, 2] - depth) < 1e-9
    np.testing.assert_allclose(camera.project(point), pixel, atol=1e-3)


def test_depth_to_point_map_matches_backproject_and_marks_missing():
    camera = CameraIntrinsics(np.array([[500.0, 0, 310.0], [0, 520.0, 250.0], [0, 0, 1]]), 64, 48)
    depth = np.random.default_rng(0).uniform(0.5, 2.0, (48, 64)).astype(np.float32)
    depth[3, 4] = 0
    depth[5, 6] = np.nan
    point_map = depth_to_point_map(depth, camera)
    rows, cols = np.mgrid[0:48, 0:64]
    expected = camera.backproject(np.column_stack([cols.ravel(), rows.ravel()]), depth.ravel()).reshape(48, 64, 3)
    valid = np.isfinite(depth) & (depth > 0)
    np.testing.assert_allclose(point_map[valid], expected[valid], rtol=1e-5)
    assert np.isnan(point_map[3, 4]).all() and np.isnan(point_map[5, 6]).all()


def test_scaled_intrinsics_project_to_scaled_pixels():
    camera = CameraIntrinsics(np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]]), 640, 480)
    half = camera.scaled(0.5)
    point = np.array([[0.1, -0.05, 1.3]])
    # Pixel edges scale exactly: (u + 0.5) * 0.5 - 0.5.
    np.testing.assert_allclose(half.project(point), (camera.project(point) + 0.5) * 0.5 - 0.5, atol=1e-9)
    assert (half.width, half.height) == (320, 240)


def test_look_at_points_the_optical_axis_at_the_target():
    T = look_at(np.array([1.0, 0.5, 1.0]), np.array([0.0, 0.0, 0.1]))
    target_camera = apply(invert(T), np.array([0.0, 0.0, 0.1]))
    assert abs(target_camera[0]) < 1e-9 and abs(target_camera[1]) < 1e-9 and target_camera[2] > 0
    assert T[:3, 1] @ np.array([0, 0, 1.0]) < 0  # image "down" points down in the world


@settings(max_examples=20, deadline=None)
@given(transforms(), st.integers(0, 1000))
def test_minimal_obb_is_invariant_under_rigid_motion(T, seed):
    rng = np.random.default_rng(seed)
    extent = rng.uniform(0.02, 0.3, 3)
    points = rng.uniform(-0.5, 0.5, (400, 3)) * extent
    box = minimal_obb(points)
    moved = minimal_obb(apply(T, points))
    np.testing.assert_allclose(np.sort(moved.extent), np.sort(box.extent), rtol=0.02, atol=1e-4)
    np.testing.assert_allclose(moved.center, apply(T, box.center), atol=0.02 * extent.max())  # near-ties between boxes
    # The box of uniform samples of a box is close to that box.
    np.testing.assert_allclose(np.sort(box.extent), np.sort(extent), rtol=0.1)


def test_minimal_obb_of_a_flat_patch_has_zero_thickness():
    rng = np.random.default_rng(1)
    points = np.column_stack([rng.uniform(-0.1, 0.1, 500), rng.uniform(-0.03, 0.03, 500), np.zeros(500)])
    R = Rotation.from_euler("xyz", [0.3, -0.2, 1.0]).as_matrix()
    box = minimal_obb(points @ R.T + [0.2, 0.1, 1.0])
    np.testing.assert_allclose(np.sort(box.extent), [0.0, 0.06, 0.2], atol=0.004)
    np.testing.assert_allclose(box.center, [0.2, 0.1, 1.0], atol=0.003)
    assert abs(np.linalg.det(box.R) - 1) < 1e-9


def test_minimal_obb_contains_the_points_and_matches_open3d():
    import open3d as o3d

    rng = np.random.default_rng(5)
    for trial in range(5):
        # A depth-camera-like view of a box: three visible faces with noise.
        extent = rng.uniform(0.03, 0.2, 3)
        faces = [np.column_stack([rng.uniform(-0.5, 0.5, (300, 2)) * extent[[1, 2]], np.full(300, 0.5) * extent[0]]),
                 np.column_stack([rng.uniform(-0.5, 0.5, 300) * extent[0], np.full(300, 0.5) * extent[1],
                                  rng.uniform(-0.5, 0.5, 300) * extent[2]]),
                 np.column_stack([rng.uniform(-0.5, 0.5, (300, 2)) * extent[[0, 1]], np.full(300, 0.5) * extent[2]])]
        points = np.vstack(faces)[:, [2, 1, 0]] if trial % 2 else np.vstack(faces)
        points = points + rng.normal(0, 0.0005, points.shape)
        points = points @ Rotation.random(random_state=trial).as_matrix().T + rng.uniform(-1, 1, 3)
        box = minimal_obb(points)
        local = (points - box.center) @ box.R
        assert np.all(np.abs(local) <= box.extent / 2 + 1e-9)
        assert abs(np.linalg.det(box.R) - 1) < 1e-9
        reference = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)).get_minimal_oriented_bounding_box()
        assert np.prod(box.extent) <= 1.02 * np.prod(reference.extent)
