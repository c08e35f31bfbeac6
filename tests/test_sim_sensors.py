"""Simulated sensors measured against the geometry they render: depth, projection, masks,
noise statistics, stereo disparity, laser triangulation shadows."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pybullet as p
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from manipercept.core.camera import CameraIntrinsics
from manipercept.core.se3 import apply, compose, invert, look_at, make_T, rotation_from_axis_angle
from manipercept.sim.camera import LightingConfig, RGBDCamera, linearize_depth, link_frame_pose
from manipercept.sim.laser import LaserProfileScanner, linear_sweep
from manipercept.sim.noise import DepthNoiseConfig, ImageNoiseConfig
from manipercept.sim.rays import EXACT_GROUP, MAX_RAYS_PER_BATCH, ExactRays, cast_rays
from manipercept.sim.stereo import ProjectorConfig, StereoRig
from manipercept.sim.world import World

# OpenCV camera looking straight down the world -z axis (x along world x, y along world -y).
R_DOWN = np.diag([1.0, -1.0, -1.0])
CENTRED = CameraIntrinsics.from_fov(160, 120, np.radians(50.0))
OFF_CENTRE = CameraIntrinsics(np.array([[150.0, 0.0, 71.3], [0.0, 172.0, 52.6], [0.0, 0.0, 1.0]]), 160, 120)
NOISE_OFF = DepthNoiseConfig(axial=False, lateral=False, quantization=False, edge_dropout=False, flying_pixels=False,
                             dark_dropout=False, grazing_dropout=False, specular_dropout=False)


@pytest.fixture
def world():
    with World(seed=0) as w:
        yield w


def down_camera(height: float, x: float = 0.0, y: float = 0.0) -> np.ndarray:
    return make_T(R_DOWN, [x, y, height])


def pixel_rays(intrinsics: CameraIntrinsics) -> np.ndarray:
    u, v = np.meshgrid(np.arange(intrinsics.width), np.arange(intrinsics.height))
    return np.stack([(u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy, np.ones(u.shape)], -1)


def mask_centroid(mask: np.ndarray) -> np.ndarray:
    rows, cols = np.nonzero(mask)
    return np.array([cols.mean(), rows.mean()])


# -- RGB-D camera: geometry -------------------------------------------------------------------
@pytest.mark.parametrize("intrinsics", [CENTRED, OFF_CENTRE], ids=["centered", "off-center"])
def test_plane_at_known_distance_reads_that_depth(world, intrinsics):
    world.add_box([3.0, 3.0, 0.05], make_T(t=[0, 0, -0.05]), mass=0.0)  # top face at z = 0
    capture = RGBDCamera(intrinsics, down_camera(0.8)).capture(world, np.random.default_rng(0))
    assert np.abs(capture.frame.depth - 0.8).max() < 1e-3
    assert np.array_equal(capture.frame.depth, capture.depth_true)


@pytest.mark.parametrize("intrinsics", [CENTRED, OFF_CENTRE], ids=["centered", "off-center"])
def test_tilted_plane_depth_matches_ray_intersection_per_pixel(world, intrinsics):
    world.add_box([3.0, 3.0, 0.05], make_T(t=[0, 0, -0.05]), mass=0.0)
    T_world_camera = look_at([0.3, -0.6, 0.7], [0.05, 0.1, 0.0])
    depth = RGBDCamera(intrinsics, T_world_camera).render(world, segmentation=False).depth
    # Depth of the plane z = 0 along each pixel's ray: Z = -t_z / (R r)_z.
    rays_world = pixel_rays(intrinsics) @ T_world_camera[:3, :3].T
    expected = -T_world_camera[2, 3] / rays_world[..., 2]
    inside = (expected > 0) & (expected < 4.5)
    assert inside.mean() > 0.9
    assert np.abs(depth[inside] - expected[inside]).max() < 1e-3


@settings(max_examples=12, deadline=None)
@given(fx=st.floats(60, 250), aspect=st.floats(0.7, 1.4), cx=st.floats(30, 90), cy=st.floats(20, 60),
       eye=st.tuples(st.floats(-0.4, 0.4), st.floats(-0.4, 0.4), st.floats(0.3, 1.2)))
def test_any_pinhole_renders_the_depth_it_models(fx, aspect, cx, cy, eye):
    """Property: for any K (fx != fy, principal point anywhere near the center) and any pose
    looking at the floor, the rendered depth is the ray-plane intersection of every pixel."""
    intrinsics = CameraIntrinsics(np.array([[fx, 0, cx], [0, fx * aspect, cy], [0, 0, 1]]), 120, 80)
    with World() as world:
        world.add_box([4.0, 4.0, 0.05], make_T(t=[0, 0, -0.05]), mass=0.0)
        T_world_camera = look_at(eye, [0.05, -0.03, 0.0])
        depth = RGBDCamera(intrinsics, T_world_camera).render(world, segmentation=False).depth
    rays_world = pixel_rays(intrinsics) @ T_world_camera[:3, :3].T
    expected = -T_world_camera[2, 3] / rays_world[..., 2]
    # Pixels whose ray meets the floor box's top in front of the camera within its 4 m sides (a
    # grazing ray of a wide lens can reach the plane beyond them: nothing is hit there).
    hits_xy = T_world_camera[:2, 3] + expected[..., None] * rays_world[..., :2]
    inside = (expected > 0) & (expected < 4.0) & np.all(np.abs(hits_xy) < 3.9, axis=-1)
    assert inside.mean() > 0.5
    assert np.abs(depth[inside] - expected[inside]).max() < 1e-3


@given(z=st.floats(0.05, 4.99), near=st.floats(0.01, 0.05), far=st.floats(5.0, 20.0))
def test_depth_buffer_linearizes(z, near, far):
    buffer = np.float32((far - far * near / z) / (far - near))  # OpenGL depth of z
    assert float(linearize_depth(np.array([buffer, 1.0]), near, far)[0]) == pytest.approx(z, rel=1e-4)
    assert linearize_depth(np.array([1.0], np.float32), near, far)[0] == 0.0


def test_background_beyond_far_plane_reads_zero(world):
    world.add_box([0.05, 0.05, 0.05], make_T(t=[0, 0, 0.05]), mass=0.0)
    images = RGBDCamera(CENTRED, down_camera(1.0), far=2.0).render(world)
    assert np.all(images.depth[images.instance_mask == -1] == 0)
    assert np.all(images.depth[images.instance_mask >= 0] > 0)


@pytest.mark.parametrize("intrinsics", [CENTRED, OFF_CENTRE], ids=["centered", "off-center"])
def test_known_points_project_to_their_masks(world, intrinsics):
    """Thin squares facing the camera: their image is a square whose centroid is the projected
    center, and whose covered pixels are exactly those with centers inside the projected edges."""
    world.add_plane()
    T_world_camera = look_at([0.25, -0.35, 0.55], [0.0, 0.0, 0.0])
    rng = np.random.default_rng(12)
    grid = np.array([[x, y, 0.1] for x in (-0.1, 0.0, 0.1) for y in (-0.06, 0.04)])
    centers = grid + rng.uniform(-0.01, 0.01, grid.shape)  # random sub-pixel positions
    half = 0.02
    squares = [world.add_box([half, half, 0.0005], make_T(T_world_camera[:3, :3], c), mass=0.0) for c in centers]
    spheres = {world.add_sphere(0.025, make_T(t=c), mass=0.0): c for c in ([-0.05, 0.14, 0.05], [0.15, 0.15, 0.1])}
    capture = RGBDCamera(intrinsics, T_world_camera).capture(world, np.random.default_rng(0))
    T_camera_world = invert(T_world_camera)
    for body, center in zip(squares, centers):
        mask = capture.instance_mask == body
        center_uv = intrinsics.project(apply(T_camera_world, center[None]))[0]
        assert mask[int(round(center_uv[1])), int(round(center_uv[0]))]
        assert np.all(np.abs(mask_centroid(mask) - center_uv) <= 0.5 + 1e-6)
        corners = apply(make_T(T_world_camera[:3, :3], center),
                        np.array([[sx * half, sy * half, 0.0] for sx in (-1, 1) for sy in (-1, 1)]))
        corners_uv = intrinsics.project(apply(T_camera_world, corners))
        rows, cols = np.nonzero(mask)
        lo, hi = corners_uv.min(axis=0), corners_uv.max(axis=0)
        assert mask.sum() == pytest.approx(np.prod(hi - lo), rel=0.2)  # unoccluded
        assert lo[0] - 0.02 <= cols.min() <= lo[0] + 1 and hi[0] - 1 <= cols.max() <= hi[0] + 0.02
        assert lo[1] - 0.02 <= rows.min() <= lo[1] + 1 and hi[1] - 1 <= rows.max() <= hi[1] + 0.02
    for body, center in spheres.items():
        mask = capture.instance_mask == body
        center_uv = intrinsics.project(apply(T_camera_world, np.array([center])))[0]
        assert mask.sum() > 40
        assert np.linalg.norm(mask_centroid(mask) - center_uv) < 0.5  # a tessellated sphere


def test_masks_hold_body_and_link_ids(world):
    plane = world.add_plane()
    box = world.add_box([0.04, 0.04, 0.04], make_T(t=[-0.1, 0, 0.04]), mass=0.0)
    # A two-part body: base sphere at x = +0.1 and a fixed link (a small box) 0.1 further along +x.
    kw = {"physicsClientId": world.client}
    base_visual = p.createVisualShape(p.GEOM_SPHERE, radius=0.03, **kw)
    link_visual = p.createVisualShape(p.GEOM_BOX, halfExtents=[0.03, 0.03, 0.03], **kw)
    linked = p.createMultiBody(0.0, -1, base_visual, [0.1, 0.0, 0.03], [0, 0, 0, 1],
                               linkMasses=[0.0], linkCollisionShapeIndices=[-1], linkVisualShapeIndices=[link_visual],
                               linkPositions=[[0.1, 0.0, 0.0]], linkOrientations=[[0, 0, 0, 1]],
                               linkInertialFramePositions=[[0, 0, 0]], linkInertialFrameOrientations=[[0, 0, 0, 1]],
                               linkParentIndices=[0], linkJointTypes=[p.JOINT_FIXED], linkJointAxis=[[0, 0, 1]], **kw)
    world.register(linked, "gadget", "urdf")
    capture = RGBDCamera(CENTRED, down_camera(0.7, x=0.05)).capture(world, np.random.default_rng(0))
    bodies, links = capture.instance_mask, capture.link_mask
    assert bodies.dtype == np.int32 and links.dtype == np.int32
    assert set(np.unique(bodies)) == {plane, box, linked}
    assert set(np.unique(links[bodies == linked])) == {-1, 0}
    assert np.all(links[bodies == box] == -1)
    # The link's pixels are where the link is: around the center of its top face.
    u, v = np.rint(CENTRED.project(apply(invert(capture.frame.T_world_camera), np.array([[0.2, 0.0, 0.06]])))[0])
    assert bodies[int(v), int(u)] == linked and links[int(v), int(u)] == 0


def test_capture_records_truth_of_the_moment(world):
    world.add_plane()
    falling = world.add_box([0.03, 0.03, 0.03], make_T(t=[0, 0, 0.3]), mass=0.2)
    still = world.add_sphere(0.03, make_T(t=[0.1, 0, 0.03]), mass=0.0)
    world.step(24)
    camera = RGBDCamera(CENTRED, down_camera(1.0))
    capture = camera.capture(world, np.random.default_rng(0))
    assert capture.frame.stamp == pytest.approx(world.time)
    assert set(capture.T_world_object) == {falling, still}
    assert np.allclose(capture.T_world_object[falling], world.pose(falling))
    assert capture.T_world_object[falling][2, 3] < 0.3  # it has fallen since the start
    assert np.allclose(capture.frame.T_world_camera, down_camera(1.0))
    assert capture.frame.intrinsics is CENTRED


def test_noise_off_is_exact_and_noise_on_is_not(world):
    world.add_plane()
    world.add_box([0.05, 0.05, 0.05], make_T(t=[0, 0, 0.05]), mass=0.0)
    rng = np.random.default_rng(0)
    clean = RGBDCamera(CENTRED, down_camera(0.8)).capture(world, rng)
    assert np.array_equal(clean.frame.depth, clean.depth_true)
    assert np.array_equal(clean.frame.color, clean.color_true)
    disabled = RGBDCamera(CENTRED, down_camera(0.8), noise=DepthNoiseConfig(enabled=False),
                          image_noise=ImageNoiseConfig(enabled=False)).capture(world, rng)
    assert np.array_equal(disabled.frame.depth, clean.depth_true)
    assert np.array_equal(disabled.frame.color, clean.color_true)
    noisy = RGBDCamera(CENTRED, down_camera(0.8), noise=DepthNoiseConfig(), image_noise=ImageNoiseConfig()
                       ).capture(world, rng)
    assert np.array_equal(noisy.depth_true, clean.depth_true)
    assert not np.array_equal(noisy.frame.depth, noisy.depth_true)
    assert not np.array_equal(noisy.frame.color, noisy.color_true)
    assert noisy.frame.depth.dtype == np.float32 and noisy.frame.color.dtype == np.uint8


# -- RGB-D camera: noise on rendered scenes ----------------------------------------------------
@pytest.mark.parametrize("height", [0.8, 1.6])
def test_axial_noise_on_a_rendered_plane_matches_sigma_of_z(world, height):
    world.add_box([3.0, 3.0, 0.05], make_T(t=[0, 0, -0.05]), mass=0.0)
    camera = RGBDCamera(CENTRED, down_camera(height), noise=dataclasses.replace(NOISE_OFF, axial=True))
    capture = camera.capture(world, np.random.default_rng(1), segmentation=False)
    error = capture.frame.depth - capture.depth_true
    sigma = 0.0012 + 0.0019 * (height - 0.4) ** 2
    assert error.std() == pytest.approx(sigma, rel=0.15)


def test_dark_box_drops_more_depth_than_white_box(world):
    world.add_plane()
    dark = world.add_box([0.1, 0.1, 0.02], make_T(t=[-0.12, 0, 0.02]), mass=0.0, color=(0.02, 0.02, 0.02, 1))
    white = world.add_box([0.1, 0.1, 0.02], make_T(t=[0.12, 0, 0.02]), mass=0.0, color=(1, 1, 1, 1))
    camera = RGBDCamera(CENTRED, down_camera(0.8), noise=dataclasses.replace(NOISE_OFF, dark_dropout=True))
    capture = camera.capture(world, np.random.default_rng(2))
    dropped = capture.frame.depth == 0
    assert dropped[capture.instance_mask == dark].mean() > 0.5
    assert dropped[capture.instance_mask == white].mean() == 0.0


def test_specular_objects_lose_depth_and_others_do_not(world):
    world.add_plane()
    shiny = world.add_sphere(0.05, make_T(t=[0, 0, 0.05]), mass=0.0)
    matte = world.add_box([0.04, 0.04, 0.04], make_T(t=[0.15, 0, 0.04]), mass=0.0)
    world.objects[shiny].specular = True
    camera = RGBDCamera(CENTRED, down_camera(0.8), noise=dataclasses.replace(NOISE_OFF, specular_dropout=True))
    capture = camera.capture(world, np.random.default_rng(3), segmentation=False)
    assert capture.instance_mask is None  # masks were rendered for the noise, not returned
    truth = camera.render(world).instance_mask
    dropped = capture.frame.depth == 0
    assert dropped[truth == shiny].mean() == pytest.approx(0.6, abs=0.1)
    assert not dropped[truth == matte].any()


# -- RGB-D camera: moving mounts and lighting --------------------------------------------------
def test_camera_on_a_link_follows_it(world):
    world.add_box([3.0, 3.0, 0.05], make_T(t=[0, 0, -0.05]), mass=0.0)
    kw = {"physicsClientId": world.client}
    arm = p.createMultiBody(0.0, -1, -1, [0, 0, 0.5], [0, 0, 0, 1], linkMasses=[0.0], linkCollisionShapeIndices=[-1],
                            linkVisualShapeIndices=[-1], linkPositions=[[0.2, 0.0, 0.1]],
                            linkOrientations=[[0, 0, 0, 1]],
                            linkInertialFramePositions=[[0, 0, 0]], linkInertialFrameOrientations=[[0, 0, 0, 1]],
                            linkParentIndices=[0], linkJointTypes=[p.JOINT_FIXED], linkJointAxis=[[0, 0, 1]], **kw)
    T_link_camera = make_T(R_DOWN, [0.0, 0.0, -0.05])
    camera = RGBDCamera(CENTRED, np.eye(4))
    camera.attach(arm, 0, T_link_camera)
    rng = np.random.default_rng(0)
    first = camera.capture(world, rng, segmentation=False)
    assert np.allclose(first.frame.T_world_camera, make_T(R_DOWN, [0.2, 0.0, 0.55]))
    assert np.abs(first.frame.depth - 0.55).max() < 1e-3
    tilt = rotation_from_axis_angle([1.0, 0.0, 0.0], 0.3)
    world.set_pose(arm, make_T(tilt, [0.1, -0.2, 0.3]))
    second = camera.capture(world, rng, segmentation=False)
    assert np.allclose(second.frame.T_world_camera, compose(link_frame_pose(world, arm, 0), T_link_camera))
    assert np.allclose(second.frame.T_world_camera, compose(make_T(tilt, [0.1, -0.2, 0.3]),
                                                            make_T(t=[0.2, 0.0, 0.1]), T_link_camera))
    center_ray = second.frame.T_world_camera[:3, :3] @ np.array([0.0, 0.0, 1.0])
    center_depth = -second.frame.T_world_camera[2, 3] / center_ray[2]
    assert second.frame.depth[60, 80] == pytest.approx(center_depth, abs=0.01)
    camera.detach()
    world.set_pose(arm, make_T(t=[0, 0, 0.5]))
    assert np.allclose(camera.capture(world, rng, segmentation=False).frame.T_world_camera,
                       second.frame.T_world_camera)


def test_light_direction_changes_shading(world):
    world.add_box([3.0, 3.0, 0.05], make_T(t=[0, 0, -0.05]), mass=0.0, color=(0.8, 0.8, 0.8, 1))
    camera = RGBDCamera(CENTRED, down_camera(0.8))
    overhead = camera.render(world, segmentation=False).color.mean()
    camera.lighting = LightingConfig(direction=(1.0, 0.0, 0.05))
    grazing = camera.render(world, segmentation=False).color.mean()
    camera.lighting = LightingConfig(color=(1.0, 0.2, 0.2))
    tinted = camera.render(world, segmentation=False).color.reshape(-1, 3).mean(axis=0)
    assert overhead > grazing + 20
    assert tinted[0] > tinted[1] + 20


# -- stereo -------------------------------------------------------------------------------------
def test_stereo_sphere_disparity_is_f_b_over_z(world):
    world.add_box([3.0, 3.0, 0.05], make_T(t=[0, 0, -0.05]), mass=0.0, color=(0.9, 0.9, 0.9, 1))
    ball = world.add_sphere(0.03, make_T(t=[0.02, 0.01, 0.25]), mass=0.0, color=(0.9, 0.1, 0.1, 1))
    baseline = 0.06
    rig = StereoRig(OFF_CENTRE, down_camera(1.0, x=-0.03), baseline, image_noise=ImageNoiseConfig())
    capture = rig.capture(world, np.random.default_rng(4))
    frame = capture.frame
    assert np.allclose(frame.T_left_right, make_T(t=[baseline, 0, 0]))
    assert frame.baseline == pytest.approx(baseline)
    assert np.allclose(rig.right.T_world_camera, compose(capture.T_world_left, frame.T_left_right))

    def red(image):
        rgb = image.astype(int)
        return (rgb[..., 0] > 120) & (rgb[..., 1] < 80) & (rgb[..., 2] < 80)

    disparity = mask_centroid(red(frame.left)) - mask_centroid(red(frame.right))
    z = 1.0 - 0.25
    assert disparity[0] == pytest.approx(OFF_CENTRE.fx * baseline / z, abs=0.2)
    assert abs(disparity[1]) < 0.2  # rectified: same row
    for depth, mask in ((capture.depth_true_left, capture.instance_mask_left),
                        (capture.depth_true_right, capture.instance_mask_right)):
        assert depth[mask == ball].min() == pytest.approx(z - 0.03, abs=2e-3)  # top of the ball


def test_projected_dots_texture_both_views_consistently(world):
    world.add_box([3.0, 3.0, 0.05], make_T(t=[0, 0, -0.05]), mass=0.0, color=(0.9, 0.9, 0.9, 1))
    baseline, z = 0.05, 0.7
    intrinsics = CameraIntrinsics.from_fov(200, 150, np.radians(50.0))
    plain = StereoRig(intrinsics, down_camera(z), baseline).capture(world, np.random.default_rng(5))
    active = StereoRig(intrinsics, down_camera(z), baseline, projector=True).capture(world, np.random.default_rng(5))
    assert plain.frame.left[60:90, 90:120].std() < 2.0  # the white plane alone has no texture
    assert active.frame.left[60:90, 90:120].std() > 15.0
    expected = intrinsics.fx * baseline / z
    assert np.allclose(active.disparity_true()[active.depth_true_left > 0], expected, rtol=1e-3)
    gray_left = cv2.cvtColor(active.frame.left, cv2.COLOR_RGB2GRAY).astype(np.float32)
    gray_right = cv2.cvtColor(active.frame.right, cv2.COLOR_RGB2GRAY).astype(np.float32)
    for row, col in [(50, 100), (75, 130), (100, 80)]:
        patch = gray_left[row - 7:row + 8, col - 7:col + 8]
        strip = gray_right[row - 7:row + 8, :]
        score = cv2.matchTemplate(strip, patch, cv2.TM_CCOEFF_NORMED)[0]
        best = int(np.argmax(score))
        assert score[best] > 0.8  # the same dots in both views
        left_of, right_of = score[best - 1], score[best + 1]
        sub_pixel = best + 0.5 * (left_of - right_of) / (left_of - 2 * score[best] + right_of)
        assert (col - 7) - sub_pixel == pytest.approx(expected, abs=0.35)


def segment_hits_box(starts: np.ndarray, end: np.ndarray, box_min, box_max) -> np.ndarray:
    """(N,) bool: the segment from each start (outside the box) to ``end`` passes through the
    axis-aligned box."""
    direction = end - starts
    with np.errstate(divide="ignore", invalid="ignore"):
        t0 = (np.asarray(box_min) - starts) / direction
        t1 = (np.asarray(box_max) - starts) / direction
    t_near = np.nanmax(np.minimum(t0, t1), axis=1)
    t_far = np.nanmin(np.maximum(t0, t1), axis=1)
    return (t_near <= t_far) & (t_near > 1e-3) & (t_near < 1.0)


def test_projector_shadows_leave_occluded_surfaces_unlit(world):
    floor_id = world.add_box([3.0, 3.0, 0.05], make_T(t=[0, 0, -0.05]), mass=0.0, color=(0.9, 0.9, 0.9, 1))
    post_min, post_max = np.array([0.05, -0.03, 0.0]), np.array([0.11, 0.03, 0.3])
    world.add_box((post_max - post_min) / 2, make_T(t=(post_max + post_min) / 2), mass=0.0, color=(0.9, 0.9, 0.9, 1))
    # Every projector pixel lit: only the projector's shadow can make the image darker.
    config = ProjectorConfig(shadows=True, shadow_scale=1.0, dot_density=1.0, dot_sigma_px=0.0, strength=0.5)
    intrinsics = CameraIntrinsics.from_fov(160, 120, np.radians(60.0))
    T_world_left = down_camera(0.6, x=-0.1)
    rigs = [StereoRig(intrinsics, T_world_left, 0.2, projector=True,
                      projector_config=dataclasses.replace(config, shadows=shadows)) for shadows in (False, True)]
    lit, shaded = (rig.capture(world, np.random.default_rng(0)) for rig in rigs)
    darker = shaded.frame.left.astype(int).sum(-1) < lit.frame.left.astype(int).sum(-1) - 60
    projector = (T_world_left @ rigs[1].T_left_projector)[:3, 3]
    depth = lit.depth_true_left
    points = apply(T_world_left, pixel_rays(intrinsics) * depth[..., None])
    occluded = (depth > 0) & segment_hits_box(points.reshape(-1, 3), projector, post_min, post_max).reshape(depth.shape)
    # On the floor (the post's side faces are lit at grazing incidence, where a shadow map is
    # unreliable and a real projector gives little light anyway):
    floor = lit.instance_mask_left == floor_id
    assert (occluded & floor).sum() > 30
    assert np.mean(darker[occluded & floor]) > 0.9  # what the projector cannot see is unlit ...
    assert np.mean(occluded[darker & floor]) > 0.9  # ... and only that


# -- laser profile scanner ------------------------------------------------------------------------
def down_sweep(height: float, y_from: float, y_to: float, profiles: int) -> np.ndarray:
    """Scanner looking down (sensor z = world -z) with its receiver towards world +y (sensor y),
    swept along world y."""
    R_world_sensor = np.diag([-1.0, 1.0, -1.0])
    return linear_sweep(make_T(R_world_sensor, [0, y_from, height]), [0.0, y_to - y_from, 0.0], profiles)


def test_laser_scan_of_a_plane_lies_on_the_plane(world):
    plane = world.add_plane()
    scanner = LaserProfileScanner(num_points_per_profile=100, fov_rad=0.5, max_range=1.0, range_noise_sigma=0.0002)
    path = down_sweep(0.5, -0.2, 0.2, 170)
    assert len(path) * scanner.num_points_per_profile > MAX_RAYS_PER_BATCH  # more than one batch
    result = scanner.scan(world, path, np.random.default_rng(6))
    assert len(result.hit_body_ids) == len(path) * scanner.num_points_per_profile  # nothing shadows a plane
    assert np.all(result.hit_body_ids == plane)
    assert result.num_receiver_shadowed == 0
    points = result.scan.points_world()
    assert result.scan.T_world_sensor.shape == (len(points), 4, 4)
    assert np.abs(points[:, 2]).max() < 5 * 0.0002
    assert points[:, 2].std() < 0.0002 * 1.15
    true_world = np.einsum("nij,nj->ni", result.scan.T_world_sensor[:, :3, :3], result.points_sensor_true) \
        + result.scan.T_world_sensor[:, :3, 3]
    assert np.abs(true_world[:, 2]).max() < 1e-6
    # Each profile is a line across x at its pose's y.
    assert np.allclose(true_world[:, 1], path[result.profile_index, 1, 3])


def test_laser_step_casts_receiver_shadow_away_from_receiver(world):
    plane = world.add_plane()
    box = world.add_box([0.05, 0.05, 0.05], make_T(t=[0, 0, 0.05]), mass=0.0)
    height, baseline, box_top = 0.5, 0.1, 0.1
    scanner = LaserProfileScanner(num_points_per_profile=120, fov_rad=0.4, max_range=1.0,
                                  triangulation_baseline=baseline, range_noise_sigma=0.0)
    path = down_sweep(height, -0.15, 0.15, 151)  # 2 mm between profiles
    result = scanner.scan(world, path, np.random.default_rng(7))
    points = result.scan.points_world()
    on_plane = result.hit_body_ids == plane
    on_box = result.hit_body_ids == box
    assert np.all(np.abs(points[on_box, 2] - box_top) < 1e-5)
    assert np.all(np.abs(points[on_plane, 2]) < 1e-5)
    assert np.all(np.abs(points[on_box, :2]) <= 0.05 + 1e-5)
    assert result.num_receiver_shadowed > 0

    # The receiver sits at +y: plane points within box_top * baseline / height (2 cm) of the
    # box's -y face cannot see it; the same band on the +y side is measured.
    shadow_width = box_top * baseline / height
    central = on_plane & (np.abs(points[:, 0]) < 0.04)
    near_side = central & (points[:, 1] > 0.05 + 0.002) & (points[:, 1] < 0.05 + shadow_width - 0.002)
    far_side = central & (points[:, 1] < -0.05 - 0.002) & (points[:, 1] > -0.05 - shadow_width + 0.002)
    assert near_side.sum() > 50
    assert far_side.sum() == 0
    # Past the shadow the plane is measured again.
    assert np.any(central & (points[:, 1] < -0.05 - shadow_width - 0.004))
    # The laser's own shadow: beside the box along x, beyond its top edge as seen from the emitter.
    beside = on_plane & (np.abs(points[:, 1]) < 0.04)
    laser_shadow_edge = 0.05 * height / (height - box_top)
    assert not np.any(beside & (np.abs(points[:, 0]) > 0.05) & (np.abs(points[:, 0]) < laser_shadow_edge - 0.002))

    blind = dataclasses.replace(scanner, receiver_check=False).scan(world, path, np.random.default_rng(7))
    blind_points = blind.scan.points_world()
    blind_far_side = (blind.hit_body_ids == plane) & (np.abs(blind_points[:, 0]) < 0.04) \
        & (blind_points[:, 1] < -0.052) & (blind_points[:, 1] > -0.05 - shadow_width + 0.002)
    assert blind_far_side.sum() > 50
    assert blind.num_receiver_shadowed == 0


def test_laser_range_noise_is_along_the_beam(world):
    world.add_plane()
    scanner = LaserProfileScanner(num_points_per_profile=200, fov_rad=0.6, range_noise_sigma=0.001)
    result = scanner.scan(world, down_sweep(0.4, 0.0, 0.05, 20), np.random.default_rng(8))
    noisy, true = result.scan.points_sensor, result.points_sensor_true
    range_error = np.linalg.norm(noisy, axis=1) - np.linalg.norm(true, axis=1)
    assert range_error.std() == pytest.approx(0.001, rel=0.1)
    # The error is parallel to the beam: the direction does not change.
    directions = noisy / np.linalg.norm(noisy, axis=1, keepdims=True)
    assert np.allclose(directions, true / np.linalg.norm(true, axis=1, keepdims=True), atol=1e-9)
    assert result.scan.stamp == world.time


# -- exact rays -----------------------------------------------------------------------------------
def rays_scene(world: World) -> tuple[ExactRays, int, int, list[int]]:
    """A floor, a static box and three cylinders at odd poses, cast on by :class:`ExactRays`."""
    floor = world.add_plane()
    center, half = np.array([0.15, 0.0, 0.04]), np.array([0.04, 0.06, 0.04])
    box = world.add_box(half, make_T(t=center), mass=0.0)
    cylinders = []
    for k, (axis, angle) in enumerate((([1, 0, 0], 0.0), ([1, 0, 0], np.pi / 2), ([1, 1, 0], 0.7))):
        body = world.add_cylinder(0.006, 0.015, make_T(rotation_from_axis_angle(np.array(axis) / np.linalg.norm(axis),
                                                                                 angle), [-0.05 + 0.04 * k, 0.0, 0.02]),
                                  mass=0.0)
        p.setCollisionFilterGroupMask(body, -1, EXACT_GROUP, -1, physicsClientId=world.client)
        cylinders.append(body)
    return ExactRays(world, cylinders, floor, [(box, center, half)]), floor, box, cylinders


def cylinder_surface_error(world: World, cylinders: list[int], body_ids: np.ndarray,
                           points_world: np.ndarray) -> np.ndarray:
    """Distance from each point on one of ``rays_scene``'s cylinders to that cylinder's surface."""
    errors = np.full(len(points_world), np.nan)
    for body in cylinders:
        T, on = world.pose(body), body_ids == body
        q = (points_world[on] - T[:3, 3]) @ T[:3, :3]
        side, cap = np.abs(np.hypot(q[:, 0], q[:, 1]) - 0.006), np.abs(np.abs(q[:, 2]) - 0.0075)
        errors[on] = np.minimum(np.maximum(side, np.abs(q[:, 2]) - 0.0075),
                                np.maximum(cap, np.hypot(q[:, 0], q[:, 1]) - 0.006))
    return errors


def test_exact_rays_land_on_the_cylinder_and_box_surfaces_pybullet_misses_by_up_to_a_mm(world):
    caster, floor, box, cylinders = rays_scene(world)
    rng = np.random.default_rng(0)
    starts = np.tile([0.0, 0.0, 0.3], (4000, 1)) + rng.uniform(-0.02, 0.02, (4000, 3))
    # Half the rays over the whole scene, half over the strip the cylinders lie in.
    targets = np.column_stack([np.r_[rng.uniform(-0.08, 0.22, 2000), rng.uniform(-0.06, 0.04, 2000)],
                               np.r_[rng.uniform(-0.08, 0.08, 2000), rng.uniform(-0.01, 0.01, 2000)], np.zeros(4000)])
    ends = starts + 1.2 * (targets - starts)  # every ray reaches the floor
    hits = caster.cast(starts, ends)
    assert set(np.unique(hits.body)) == {floor, box, *cylinders}
    np.testing.assert_allclose(hits.point, starts + hits.fraction[:, None] * (ends - starts), atol=1e-12)
    on_floor = hits.body == floor
    assert np.abs(hits.point[on_floor, 2]).max() < 1e-12
    # On the box's top or a side face, within its extents.
    local = np.abs(hits.point[hits.body == box] - [0.15, 0.0, 0.04]) / [0.04, 0.06, 0.04]
    assert np.all(local <= 1 + 1e-9) and np.abs(local.max(axis=1) - 1).max() < 1e-9
    on_cylinder = np.isin(hits.body, cylinders)
    assert all((hits.body == body).sum() > 20 for body in cylinders)
    assert np.nanmax(cylinder_surface_error(world, cylinders, hits.body, hits.point)) < 1e-9
    assert np.all(np.einsum("ij,ij->i", hits.normal, ends - starts)[on_cylinder | (hits.body == box)] < 0)
    np.testing.assert_allclose(np.linalg.norm(hits.normal[on_cylinder], axis=1), 1.0, atol=1e-12)
    # PyBullet mostly agrees on what was hit, its cylinder hits up to GJK's 1 mm off the surface.
    bullet = cast_rays(world, starts, ends)
    assert (bullet.body == hits.body).mean() > 0.97
    bullet_error = cylinder_surface_error(world, cylinders, bullet.body, bullet.point)
    bullet_error = bullet_error[np.isfinite(bullet_error)]
    assert 1e-4 < bullet_error.max() < 1.2e-3


def test_exact_ray_test_merges_exact_cylinders_into_pybullet_rays(world):
    caster, _, box, cylinders = rays_scene(world)
    # Straight down onto the first cylinder (standing) and, beside it, onto the box.
    starts = np.array([[-0.05, 0.0, 0.2], [0.15, 0.0, 0.2]])
    ends = starts - [0.0, 0.0, 0.19]
    first, second = caster.ray_test(starts, ends, -1)
    assert first[0] == cylinders[0] and first[1] == -1
    assert abs(first[3][2] - (0.02 + 0.0075)) < 1e-12  # its top face, exactly
    np.testing.assert_allclose(first[4], [0.0, 0.0, 1.0], atol=1e-12)
    assert second[0] == box and abs(second[3][2] - 0.08) < 1e-3  # PyBullet's own hit
    # Masked out of the exact group, the ray passes the cylinder: nothing else is below it.
    assert caster.ray_test(starts[:1], ends[:1], ~EXACT_GROUP)[0][0] == -1


def test_laser_scan_casts_on_the_caster_it_is_given(world):
    caster, _, _, cylinders = rays_scene(world)
    scanner = LaserProfileScanner(num_points_per_profile=120, fov_rad=0.5, max_range=0.6, range_noise_sigma=0.0)
    path = down_sweep(0.3, -0.03, 0.03, 61)
    path[:, 0, 3] = -0.01
    calls: list[int] = []

    def counted(ray_from: np.ndarray, ray_to: np.ndarray):
        calls.append(len(ray_from))
        return cast_rays(world, ray_from, ray_to)

    default = scanner.scan(world, path, np.random.default_rng(1))
    given = scanner.scan(world, path, np.random.default_rng(1), caster=counted)
    assert len(calls) == 2 and calls[0] == len(path) * scanner.num_points_per_profile  # laser, then receiver
    np.testing.assert_array_equal(given.scan.points_sensor, default.scan.points_sensor)
    np.testing.assert_array_equal(given.hit_body_ids, default.hit_body_ids)
    assert given.num_receiver_shadowed == default.num_receiver_shadowed > 0
    # On exact rays the cylinder points lie on the surface; PyBullet's stop short of it.
    exact = scanner.scan(world, path, np.random.default_rng(1), caster=caster.cast)
    exact_error, bullet_error = (cylinder_surface_error(world, cylinders, r.hit_body_ids, r.scan.points_world())
                                 for r in (exact, default))
    assert np.isfinite(exact_error).sum() > 100 and np.nanmax(exact_error) < 1e-9
    assert np.nanmax(bullet_error) > 1e-4
