"""The stereo front end of seed 001 on rendered turntable frames: triangulated keypoints on the
truth meshes, 2D-3D correspondences that follow the true motion."""

from __future__ import annotations

import cv2
import numpy as np
import open3d as o3d
import pytest

from manipercept.core.camera import CameraIntrinsics
from manipercept.core.records import StereoFrame, StereoKeypoints
from manipercept.core.se3 import invert
from manipercept.errors import InputError
from manipercept.sim.scenarios.turntable_occlusion import (
    MASK_TOOL,
    MASK_WORKPIECE,
    TurntableCell,
    TurntableSceneConfig,
)
from manipercept.sim.world import World
from manipercept.stereo.keypoints import KeypointFrontendConfig, describe_at, match_frames, stereo_keypoints
from manipercept.stereo.rectify import Rectifier

CONFIG = TurntableSceneConfig()  # default resolution and rig; 5 degrees a frame
BODIES = {MASK_WORKPIECE: "workpiece", MASK_TOOL: "tool"}


@pytest.fixture(scope="module")
def captured():
    """Three consecutive frames of the turn, their truth, the meshes and the rectifier."""
    rng = np.random.default_rng(4)
    with World(seed=4) as world:
        cell = TurntableCell(world, CONFIG, rng)
        shots = [cell.capture(360.0 * k / CONFIG.frames, np.eye(4), k, rng) for k in range(3)]
        meshes = {MASK_WORKPIECE: cell.workpiece, MASK_TOOL: cell.tool}
        rectifier = Rectifier(cell.calibration())
    frontend = KeypointFrontendConfig()
    keypoints = [stereo_keypoints(frame, rectifier, frontend) for frame, _ in shots]
    return shots, meshes, rectifier, keypoints


def _labels(keypoints, truth, rectifier):
    mask = rectifier.rectify_mask(truth.mask_left)
    return mask[keypoints.pixels[:, 1].astype(int), keypoints.pixels[:, 0].astype(int)]


@pytest.mark.slow
def test_triangulated_points_lie_on_the_truth_meshes(captured):
    shots, meshes, rectifier, keypoints = captured
    for (_, truth), frame_keypoints in zip(shots, keypoints):
        labels = _labels(frame_keypoints, truth, rectifier)
        T_world_camera = truth.T_world_left @ frame_keypoints.T_left_camera
        for label, T_world_body in ((MASK_WORKPIECE, truth.T_world_workpiece), (MASK_TOOL, truth.T_world_tool)):
            on_body = labels == label
            assert on_body.sum() > (1000 if label == MASK_WORKPIECE else 300), BODIES[label]
            chosen = on_body & frame_keypoints.has_point
            # The thin tool (a 4 mm rod, 9 mm fingers) keeps fewer: its patches meet its edges.
            assert chosen.sum() > (0.35 if label == MASK_WORKPIECE else 0.15) * on_body.sum(), BODIES[label]
            T_body_camera = invert(T_world_body) @ T_world_camera
            points = frame_keypoints.points_camera[chosen] @ T_body_camera[:3, :3].T + T_body_camera[:3, 3]
            scene = o3d.t.geometry.RaycastingScene()
            scene.add_triangles(meshes[label].vertices.astype(np.float32), meshes[label].faces.astype(np.uint32))
            distance = scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()
            assert np.median(distance) < 1e-3, BODIES[label]


@pytest.mark.slow
def test_correspondences_follow_the_true_motion(captured):
    shots, _, rectifier, keypoints = captured
    for k in (1, 2):
        (_, before), (_, after) = shots[k - 1], shots[k]
        matches = match_frames(keypoints[k - 1], keypoints[k])
        labels = _labels(keypoints[k - 1], before, rectifier)[matches.index_prev]
        T_world_camera = before.T_world_left @ keypoints[k].T_left_camera
        for label, key in ((MASK_WORKPIECE, "T_world_workpiece"), (MASK_TOOL, "T_world_tool")):
            # The body's motion from frame k-1 to k, in the (fixed) camera frame.
            motion = invert(T_world_camera) @ getattr(after, key) @ invert(getattr(before, key)) @ T_world_camera
            chosen = labels == label
            assert chosen.sum() >= 50, BODIES[label]
            moved = matches.points_prev[chosen] @ motion[:3, :3].T + motion[:3, 3]
            error = np.linalg.norm(keypoints[k].intrinsics.project(moved) - matches.pixels_curr[chosen], axis=1)
            assert np.median(error) < 0.5 and np.mean(error < 2.0) > 0.75, BODIES[label]


def test_pair_of_the_wrong_size_is_refused():
    with World(seed=0) as world:
        cell = TurntableCell(world, CONFIG, np.random.default_rng(0))
        rectifier = Rectifier(cell.calibration())
    image = np.zeros((100, CONFIG.width), np.uint8)
    small = StereoFrame(left=image, right=image, intrinsics_left=cell.intrinsics, intrinsics_right=cell.intrinsics,
                        T_left_right=cell.T_left_right)
    with pytest.raises(InputError):
        stereo_keypoints(small, rectifier)


def _moving_rod(step: int) -> tuple[np.ndarray, np.ndarray]:
    """Two images of a textured background shifted 1 px and a textured 30 px band (a rod in
    front of it) shifted ``step`` px to the right."""
    rng = np.random.default_rng(0)
    texture = cv2.GaussianBlur(rng.uniform(0, 255, (240, 400)).astype(np.float32), (0, 0), 1.5)
    rod = cv2.GaussianBlur(rng.uniform(0, 255, (240, 30)).astype(np.float32), (0, 0), 1.5)
    images = []
    for shift, rod_u in ((0, 150), (1, 150 + step)):
        image = np.roll(texture, shift, axis=1)
        image[:, rod_u:rod_u + 30] = rod
        images.append(np.clip(image, 0, 255).astype(np.uint8))
    return images[0], images[1]


def _keypoints(image: np.ndarray, pixels: np.ndarray) -> StereoKeypoints:
    keypoints, descriptors = cv2.ORB.create().compute(image, cv2.KeyPoint.convert(pixels.astype(np.float32)))
    pixels = np.array([k.pt for k in keypoints])
    intrinsics = CameraIntrinsics(np.array([[500.0, 0, 200], [0, 500.0, 120], [0, 0, 1]]), 400, 240)
    return StereoKeypoints(pixels, np.column_stack([pixels, np.full(len(pixels), 500.0)]) / 1000.0, descriptors,
                           intrinsics, np.eye(4), image)


def test_points_without_a_gms_match_are_tracked_by_the_pyramid():
    """The rod's points (no GMS match lands on them, the background's are 15 px off) are lost
    by the seeded tracking and placed by the unseeded pyramid."""
    before, after = _moving_rod(15)
    grid = np.stack(np.meshgrid(np.arange(40, 360, 8), np.arange(40, 200, 8)), axis=-1).reshape(-1, 2)
    background = grid[(grid[:, 0] < 135) | (grid[:, 0] > 200)]
    rod = np.stack(np.meshgrid([158, 165, 172], np.arange(40, 200, 10)), axis=-1).reshape(-1, 2)
    previous = _keypoints(before, np.vstack([background, rod]))
    current = _keypoints(after, background + [1, 0])  # only the background is detected again
    on_rod = (previous.pixels[:, 0] > 150) & (previous.pixels[:, 0] < 180)
    placed = {}
    for levels in (0, 3):
        matches = match_frames(previous, current, KeypointFrontendConfig(unseeded_levels=levels))
        mine = on_rod[matches.index_prev]
        motion = matches.pixels_curr[mine] - previous.pixels[matches.index_prev[mine]]
        placed[levels] = np.linalg.norm(motion - [15, 0], axis=1) < 0.5
        background_motion = matches.pixels_curr[~mine] - previous.pixels[matches.index_prev[~mine]]
        assert np.median(np.linalg.norm(background_motion - [1, 0], axis=1)) < 0.1
    assert placed[0].sum() <= 2
    # Tracking back rejects most wrong placements, not all (the PnP of the body does the rest).
    assert placed[3].sum() >= 0.5 * on_rod.sum() and placed[3].mean() >= 0.8


def test_describe_at_gives_the_detectors_upright_descriptors():
    image, _ = _moving_rod(0)
    pixels = np.array([[100.0, 100.0], [200.5, 120.25], [5.0, 5.0]])  # the last: at the border
    descriptors, described = describe_at(image, pixels)
    assert described.tolist() == [True, True, False] and not descriptors[2].any()
    upright = [cv2.KeyPoint(float(u), float(v), 31.0, 0.0) for u, v in pixels[:2]]
    _, expected = cv2.ORB.create(edgeThreshold=31, patchSize=31).compute(image, upright)
    np.testing.assert_array_equal(descriptors[:2], expected)
