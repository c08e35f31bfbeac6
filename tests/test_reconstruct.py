"""reconstruct/: factor graph, loop closure, fused model and baselines on a synthetic turntable."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest
from reconstruct_scene import (
    BASELINE,
    INTRINSICS,
    box_mesh,
    frame_motion,
    relative_errors,
    triangulate,
    turntable_sequence,
)

from manipercept.core.se3 import apply, invert, make_T, rotation_from_axis_angle
from manipercept.errors import InputError
from manipercept.reconstruct.factor_graph import BodyTracker, _smoothness_error
from manipercept.reconstruct.loop_closure import KeyframeDescriptors, LoopClosureConfig, find_loop
from manipercept.reconstruct.model import (
    ModelConfig,
    fuse_model,
    measure_relative_pose,
    pose_measurement_stats,
    registration_rmse,
    sample_surface,
)
from manipercept.reconstruct.registration import RegistrationConfig, register_sequence


def _track(sequence, observations, descriptors: bool, global_ba: bool = True):
    """Runs a tracker with the segmentation's T_init (PnP motion on the last estimate) and
    the open-loop chain of the same motions; then, with ``global_ba``, the batch BA."""
    tracker = BodyTracker(INTRINSICS, BASELINE)
    chain = [make_T(t=triangulate(observations[0]).mean(axis=0))]
    T_estimate = chain[0]
    for k, obs in enumerate(observations):
        if k > 0:
            motion = frame_motion(observations[k - 1], obs)
            chain.append(motion @ chain[-1])
            T_estimate = motion @ T_estimate
        T_estimate = tracker.add_frame(k, obs.ids, obs.left, obs.right, T_estimate,
                                       obs.descriptors if descriptors else None)
    if global_ba:
        tracker.global_ba()
    return tracker, chain


@pytest.fixture(scope="module")
def turntable():
    sequence = turntable_sequence()
    with_loop, chain = _track(sequence, sequence.box, descriptors=True)
    without_loop, _ = _track(sequence, sequence.box, descriptors=False)
    return sequence, with_loop, without_loop, chain


def _poses(tracker, count):
    return [tracker.pose(k) for k in range(count)]


@pytest.mark.slow
def test_ba_reduces_pose_error_against_the_open_loop_chain(turntable):
    sequence, tracker, _, chain = turntable
    frames = len(sequence.box)
    rotation, translation = relative_errors(_poses(tracker, frames), sequence.T_camera_object)
    rotation_chain, translation_chain = relative_errors(chain, sequence.T_camera_object)
    assert rotation.mean() < 0.6 * rotation_chain.mean()
    assert translation.mean() < 0.5 * translation_chain.mean()
    assert rotation.max() < 0.3 and translation.max() < 0.2  # degrees, mm
    stats = tracker.timer.stats()
    assert stats["frame"]["count"] == frames
    print(f"frame ms median {stats['frame']['median']:.1f}, local BA {stats['local_ba']['median']:.1f}, "
          f"loop closure {stats['loop_closure']['median']:.0f}")


@pytest.mark.slow
def test_loop_closes_after_a_full_turn_and_reduces_drift(turntable):
    sequence, with_loop, without_loop, _ = turntable
    assert len(with_loop.loops) == 1 and not without_loop.loops
    loop = with_loop.loops[0]
    true_turn = 5.0 * loop.frame_index  # the scene turns 5 deg per frame
    assert true_turn >= math.degrees(LoopClosureConfig().min_rotation)
    assert loop.matched_frame_index <= 12 and len(loop.observations) >= 30
    frames = len(sequence.box)
    closed, _ = relative_errors(_poses(with_loop, frames), sequence.T_camera_object)
    open_, _ = relative_errors(_poses(without_loop, frames), sequence.T_camera_object)
    assert closed[loop.frame_index:].mean() < open_[loop.frame_index:].mean()
    assert closed.mean() < open_.mean()


@pytest.mark.slow
def test_the_loops_pose_graph_moves_the_landmarks_with_their_keyframes(turntable):
    sequence, _, without_loop, _ = turntable
    tracker, _ = _track(sequence, sequence.box, descriptors=True, global_ba=False)
    assert len(tracker.loops) == 1
    # Every keyframe's triangulated points still lie on the landmarks it observed.
    offsets = np.concatenate([
        np.linalg.norm(apply(kf.pose.matrix(), kf.points_camera)
                       - np.array([tracker.landmarks[int(i)] for i in kf.landmark_ids]), axis=1)
        for kf in tracker.keyframes])
    print(f"landmark offsets mm median {1e3 * np.median(offsets):.3f}")
    assert np.median(offsets) < 0.35e-3
    frames = len(sequence.box)
    closed, _ = relative_errors(_poses(tracker, frames), sequence.T_camera_object)
    open_, _ = relative_errors(_poses(without_loop, frames), sequence.T_camera_object)
    print(f"rotation error deg mean closed {closed.mean():.3f} open {open_.mean():.3f}")
    assert closed.mean() < 1.1 * open_.mean()


@pytest.mark.slow
def test_model_beats_every_baseline_on_drifting_input(turntable):
    sequence, tracker, _, chain = turntable
    keyframes = tracker.keyframe_indices
    T_mesh_model = invert(sequence.T_camera_object[0]) @ tracker.pose(0)

    def rmse(points):
        return registration_rmse(points, sequence.mesh_vertices, sequence.mesh_faces, T_mesh_model)

    ours = rmse(fuse_model([sequence.box_clouds[k] for k in keyframes], [tracker.pose(k) for k in keyframes]))
    assert ours < 0.15e-3
    assert ours < rmse(fuse_model(sequence.box_clouds, [c @ invert(chain[0]) @ tracker.pose(0) for c in chain]))
    first = tracker.pose(0)
    for method in ("open_loop", "icp", "gicp"):
        baseline = register_sequence(sequence.box_clouds, RegistrationConfig(method=method),
                                     T_camera_object_first=first)
        assert baseline.T_camera_object.shape == (len(sequence.box), 4, 4)
        assert ours < rmse(baseline.model_points), method
    # Unsegmented, ICP fails within a quarter turn (the tool's points smear the model).
    unsegmented = register_sequence(sequence.scene_clouds[:20], RegistrationConfig(method="icp"),
                                    T_camera_object_first=first)
    assert ours < rmse(unsegmented.model_points)


@pytest.mark.slow
def test_the_tool_is_tracked_as_its_own_body(turntable):
    sequence = turntable[0]
    tracker, chain = _track(sequence, sequence.tool, descriptors=False)
    frames = len(sequence.tool)
    _, translation = relative_errors(_poses(tracker, frames), sequence.T_camera_tool)
    _, translation_chain = relative_errors(chain, sequence.T_camera_tool)
    assert translation.mean() < translation_chain.mean() and translation.max() < 0.5


def test_smoothness_factor_is_zero_at_constant_velocity_and_its_jacobians_are_right():
    step = make_T(rotation_from_axis_angle([0.2, -1.0, 0.3], 0.08), [0.01, 0.002, -0.003])
    X0 = make_T(rotation_from_axis_angle([1.0, 0.0, 0.0], 0.4), [0.0, 0.1, 0.3])
    poses = [X0, X0 @ step @ step, X0 @ step @ step @ step]  # frames 0, 2, 3
    keys = [gtsam.symbol("x", i) for i in range(3)]
    factor = gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(6), keys, _smoothness_error((2, 1)))
    values = gtsam.Values()
    for key, pose in zip(keys, poses):
        values.insert(key, gtsam.Pose3(pose))
    assert np.abs(factor.unwhitenedError(values)).max() < 1e-9
    # Perturbed: the analytic Jacobians match central differences.
    values.update(keys[2], gtsam.Pose3(poses[2]).retract(np.array([0.01, -0.02, 0.0, 0.001, 0.0, 0.002])))
    jacobian = factor.linearize(values).jacobian()[0]
    assert np.abs(factor.unwhitenedError(values)).max() > 1e-3
    for column in range(18):
        delta = np.zeros(6)
        delta[column % 6] = 1e-6
        shifted = []
        for sign in (1, -1):
            moved = gtsam.Values(values)
            key = keys[column // 6]
            moved.update(key, values.atPose3(key).retract(sign * delta))
            shifted.append(factor.unwhitenedError(moved))
        numeric = (shifted[0] - shifted[1]) / 2e-6
        np.testing.assert_allclose(jacobian[:, column], numeric, atol=1e-5)


def test_find_loop_accepts_the_true_geometry_and_rejects_a_scrambled_one():
    rng = np.random.default_rng(3)
    landmarks = rng.uniform(-0.02, 0.02, size=(80, 3))
    descriptors = rng.integers(0, 256, size=(80, 32), dtype=np.uint8)
    T_camera_object = make_T(rotation_from_axis_angle([0.0, 1.0, 0.0], 0.3), [0.0, 0.0, 0.35])
    pixels = INTRINSICS.project(apply(T_camera_object, landmarks))
    early = KeyframeDescriptors(0, np.arange(80), descriptors, 0.0)
    current = KeyframeDescriptors(50, np.arange(1000, 1080), descriptors, math.radians(350.0))
    config = LoopClosureConfig()
    match = find_loop(current, pixels, [early], dict(enumerate(landmarks)), INTRINSICS.K, config)
    assert match is not None and match.matched_frame_index == 0 and len(match.observations) >= 75
    np.testing.assert_allclose(match.T_camera_object, T_camera_object, atol=1e-6)
    scrambled = dict(enumerate(landmarks[rng.permutation(80)]))
    assert find_loop(current, pixels, [early], scrambled, INTRINSICS.K, config) is None
    too_early = KeyframeDescriptors(50, current.landmark_ids, descriptors, math.radians(200.0))
    assert find_loop(too_early, pixels, [early], dict(enumerate(landmarks)), INTRINSICS.K, config) is None


def test_registration_rmse_is_the_distance_to_the_surface():
    vertices, faces = box_mesh()
    rng = np.random.default_rng(1)
    points, normals = sample_surface(vertices, faces, 3000, rng)
    assert registration_rmse(points, vertices, faces) < 1e-5
    # 0.5 mm outwards along the normals: a larger box, which no alignment brings closer.
    offset = registration_rmse(points + 0.0005 * normals, vertices, faces)
    assert 0.0004 < offset < 0.00051
    # Fusion from true poses stays close to the surface; a 2-degree error on half the frames does not.
    sequence = turntable_sequence(frames=12, landmarks=50)
    exact = fuse_model(sequence.box_clouds, sequence.T_camera_object)
    wrong = [T @ make_T(rotation_from_axis_angle([0.0, 0.0, 1.0], math.radians(2.0 if k % 2 else 0.0)))
             for k, T in enumerate(sequence.T_camera_object)]
    rmse_exact = registration_rmse(exact, vertices, faces)
    assert rmse_exact < 0.15e-3
    assert registration_rmse(fuse_model(sequence.box_clouds, wrong), vertices, faces) > 1.5 * rmse_exact


def test_relative_pose_between_two_models_and_its_statistics():
    vertices, faces = box_mesh()
    rng = np.random.default_rng(2)
    model_a = apply(make_T(t=[0.0, 0.0, 0.35]), sample_surface(vertices, faces, 20000, rng)[0])
    T1 = make_T(rotation_from_axis_angle([0.0, 1.0, 0.0], math.radians(10.0)), [-0.010, 0.0, 0.050])
    # Started 0.5 degrees and 1 mm off, as a commanded move would start it.
    T_init = make_T(rotation_from_axis_angle([1.0, 0.0, 0.0], math.radians(0.5)), [0.001, 0.0, 0.0]) @ T1
    measured = []
    for _ in range(3):
        model_b = apply(T1, model_a[rng.permutation(len(model_a))[:15000]]) + rng.normal(scale=5e-5, size=(15000, 3))
        measured.append(measure_relative_pose(model_a, model_b, T_init=T_init))
    stats = pose_measurement_stats(measured, T1)
    assert stats["rotation_error_deg_mean"] < 0.05 and stats["translation_error_mm_mean"] < 0.05
    np.testing.assert_allclose(stats["euler_mean_deg"], [0.0, 10.0, 0.0], atol=0.05)
    np.testing.assert_allclose(stats["translation_mean_mm"], [-10.0, 0.0, 50.0], atol=0.05)
    off = pose_measurement_stats([make_T(t=[0.001, 0.0, 0.0]) @ T1], T1)
    assert off["translation_abs_error_max_mm"] == pytest.approx([1.0, 0.0, 0.0], abs=1e-9)


def test_bad_frames_are_refused():
    tracker = BodyTracker(INTRINSICS, BASELINE)
    left = np.column_stack([np.linspace(500, 700, 20), np.linspace(300, 500, 20)])
    right = left - [40.0, 0.0]
    with pytest.raises(InputError, match="ids"):
        tracker.add_frame(0, np.arange(19), left, right, np.eye(4))
    with pytest.raises(InputError, match="depth"):
        tracker.add_frame(0, np.arange(20), left, left + [5.0, 0.0], np.eye(4))
    tracker.add_frame(3, np.arange(20), left, right, make_T(t=[0, 0, 0.4]))
    with pytest.raises(InputError, match="increasing"):
        tracker.add_frame(3, np.arange(20), left, right, make_T(t=[0, 0, 0.4]))


@pytest.mark.parametrize("method", ["open_loop", "icp", "gicp"])
def test_each_baseline_follows_a_short_turn(method):
    sequence = turntable_sequence(frames=6, landmarks=50)
    result = register_sequence(sequence.box_clouds, RegistrationConfig(method=method),
                               T_camera_object_first=sequence.T_camera_object[0])
    rotation, _ = relative_errors(list(result.T_camera_object), sequence.T_camera_object)
    # Degrees over 25 degrees of turning: point-to-plane ICP slips 2-4 degrees on the box's
    # planes when the tool hides part of frame 1; GICP holds.
    assert rotation.max() < (1.0 if method == "gicp" else 5.0)
    assert len(result.model_points) > 1000


def test_the_model_is_written_as_ply(tmp_path):
    from manipercept.io.clouds import read_cloud
    from manipercept.reconstruct.model import write_model

    points = np.random.default_rng(4).uniform(-0.02, 0.02, size=(500, 3))
    write_model(tmp_path / "model.ply", points)
    np.testing.assert_allclose(read_cloud(tmp_path / "model.ply")[0], points)
    with pytest.raises(InputError, match="poses"):
        fuse_model([points], [])


def test_a_wrong_initial_pose_is_replaced_by_pnp_on_the_known_landmarks():
    sequence = turntable_sequence(frames=10, landmarks=400)
    tracker = BodyTracker(INTRINSICS, BASELINE)
    T_estimate = make_T(t=triangulate(sequence.box[0]).mean(axis=0))
    for k, obs in enumerate(sequence.box):
        if k > 0:
            T_estimate = frame_motion(sequence.box[k - 1], obs) @ T_estimate
        if k == 6:  # a planar PnP flip: half a turn about the viewing ray
            T_estimate = make_T(rotation_from_axis_angle([0.0, 0.0, 1.0], math.pi)) @ T_estimate
        T_estimate = tracker.add_frame(k, obs.ids, obs.left, obs.right, T_estimate)
    rotation, translation = relative_errors(_poses(tracker, 10), sequence.T_camera_object)
    assert tracker.replaced_initial_poses == [6]
    assert rotation.max() < 0.3 and translation.max() < 0.2


def test_the_fused_model_is_projected_onto_its_local_planes():
    """Stereo-like noise along the normals of a box's surface: the plane projection takes most
    of it off; without it the voxel averaging keeps it."""
    vertices, faces = box_mesh()
    rng = np.random.default_rng(5)
    points, normals = sample_surface(vertices, faces, 60000, rng)
    noisy = points + rng.normal(scale=1.5e-4, size=(len(points), 1)) * normals
    rough = registration_rmse(fuse_model([noisy], [np.eye(4)], ModelConfig(plane_radius=0.0)), vertices, faces)
    smooth = registration_rmse(fuse_model([noisy], [np.eye(4)], ModelConfig()), vertices, faces)
    assert rough > 1.2e-4 and smooth < 0.5 * rough


def test_descriptors_given_as_a_function_are_asked_for_at_keyframes_only():
    sequence = turntable_sequence(frames=8, landmarks=80)
    tracker = BodyTracker(INTRINSICS, BASELINE)
    asked: list[int] = []
    T_estimate = make_T(t=triangulate(sequence.box[0]).mean(axis=0))
    for k, obs in enumerate(sequence.box):
        if k > 0:
            T_estimate = frame_motion(sequence.box[k - 1], obs) @ T_estimate

        def describe(k=k, obs=obs):
            asked.append(k)
            return obs.descriptors

        T_estimate = tracker.add_frame(k, obs.ids, obs.left, obs.right, T_estimate, describe)
    assert asked == tracker.keyframe_indices and 1 < len(asked) < len(sequence.box)
