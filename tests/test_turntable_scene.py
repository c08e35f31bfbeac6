"""The turntable-occlusion scene (seed 001): cropped renders, motion, moves and truth."""

from __future__ import annotations

import dataclasses

import numpy as np
import open3d as o3d
import pytest
from scipy.spatial.transform import Rotation

from manipercept.core.config import ConfigRule
from manipercept.core.se3 import invert
from manipercept.sim.scenarios.turntable_occlusion import (
    MASK_TOOL,
    MASK_WORKPIECE,
    PAPER_MOVES,
    TurntableCell,
    TurntableSceneConfig,
    generated_workpiece,
    simulate_turntable,
)
from manipercept.sim.world import World

SMALL = TurntableSceneConfig(width=320, height=200, frames=8, reacquire_frames=2)


@pytest.fixture(scope="module")
def episode():
    return simulate_turntable(SMALL, seed=3)


def test_cropped_render_equals_the_full_render_in_its_window():
    with World(seed=0) as world:
        cell = TurntableCell(world, dataclasses.replace(SMALL, crop=False), np.random.default_rng(0))
        cell.set_state(40.0, np.eye(4), 5)
        full = cell.render_view(cell.T_world_left, (0, 0, 320, 200))
        cell.config = SMALL
        window = cell.window(cell.T_world_left)
        cropped = cell.render_view(cell.T_world_left, window)
    x0, y0, x1, y1 = window
    assert (x1 - x0) * (y1 - y0) < 0.8 * 320 * 200  # the crop saves work
    for full_image, cropped_image in zip(full, cropped):
        inside = full_image[y0:y1, x0:x1]
        assert np.mean(np.isclose(inside, cropped_image[y0:y1, x0:x1], atol=1.0)) > 0.995
    # Everything of the workpiece and the tool lies inside the window.
    labels = full[2]
    for label in (MASK_WORKPIECE, MASK_TOOL):
        rows, cols = np.nonzero(labels == label)
        assert rows.size > 50 and rows.min() >= y0 and rows.max() < y1 and cols.min() >= x0 and cols.max() < x1


def test_phases_turn_and_paper_moves(episode):
    assert episode.phases == ["turn"] * 8 + ["T1"] * 2 + ["T2"] * 2 + ["T3"] * 2
    truth = episode.truth
    # One full turn: frame k is turned 45 k degrees about the turntable's (tilted) axis.
    relative = invert(truth[0].T_world_workpiece) @ truth[2].T_world_workpiece
    assert np.isclose(np.degrees(np.linalg.norm(Rotation.from_matrix(relative[:3, :3]).as_rotvec())), 90.0)
    for name, (angles, translation_mm) in PAPER_MOVES.items():
        change = episode.pose_change(name)
        np.testing.assert_allclose(Rotation.from_matrix(change[:3, :3]).as_euler("xyz", degrees=True), angles,
                                   atol=1e-6)
        # A rotation about the initial centroid c plus t: the centroid moves by exactly t.
        c = (invert(truth[0].T_world_left) @ truth[0].T_world_workpiece)[:3, 3]
        np.testing.assert_allclose((change[:3, :3] @ c + change[:3, 3] - c) * 1000.0, translation_mm, atol=1e-6)
    assert all(np.array_equal(t.T_world_left, truth[0].T_world_left) for t in truth)


def test_truth_depth_lies_on_the_meshes_and_the_tool_occludes(episode):
    scenes = {}
    for label, mesh in ((MASK_WORKPIECE, episode.workpiece_mesh), (MASK_TOOL, episode.tool_mesh)):
        scenes[label] = o3d.t.geometry.RaycastingScene()
        scenes[label].add_triangles(mesh.vertices.astype(np.float32), mesh.faces.astype(np.uint32))
    K = episode.frames[0].intrinsics_left
    for truth in episode.truth[::3]:
        for label, T_world_body in ((MASK_WORKPIECE, truth.T_world_workpiece), (MASK_TOOL, truth.T_world_tool)):
            rows, cols = np.nonzero(truth.mask_left == label)
            x0, y0 = truth.window_left[:2]
            depth = truth.depth_left[rows - y0, cols - x0]
            points = K.backproject(np.column_stack([cols, rows]).astype(np.float64), depth)
            T_body_left = invert(T_world_body) @ truth.T_world_left
            in_body = points @ T_body_left[:3, :3].T + T_body_left[:3, 3]
            distance = scenes[label].compute_distance(o3d.core.Tensor(in_body.astype(np.float32))).numpy()
            assert np.median(distance) < 2e-4
    for truth in episode.truth:
        boxes = []
        for label in (MASK_WORKPIECE, MASK_TOOL):
            rows, cols = np.nonzero(truth.mask_left == label)
            boxes.append((cols.min(), rows.min(), cols.max(), rows.max()))
        (a0, b0, a1, b1), (c0, d0, c1, d1) = boxes
        assert a0 < c1 and c0 < a1 and b0 < d1 and d0 < b1  # the tool stands in front of the workpiece


def test_generated_workpieces_have_the_asked_size():
    rng = np.random.default_rng(0)
    for shape in ("box", "cylinder", "hexagon", "irregular"):
        mesh = generated_workpiece(shape, 0.05, rng)
        extent = np.ptp(mesh.vertices, axis=0).max()
        assert 0.035 < extent <= 0.0501


def test_extra_model_file_is_the_workpiece(tmp_path):
    path = tmp_path / "part.stl"
    box = o3d.geometry.TriangleMesh.create_box(0.03, 0.02, 0.04)
    box.compute_triangle_normals()
    o3d.io.write_triangle_mesh(str(path), box)
    config = dataclasses.replace(SMALL, frames=4, reacquire_frames=0, extra_models=(str(path),))
    episode = simulate_turntable(config, seed=0)
    assert episode.workpiece_shape == "part.stl"
    np.testing.assert_allclose(np.ptp(episode.workpiece_mesh.vertices, axis=0), [0.03, 0.02, 0.04], atol=1e-9)
    assert all((t.mask_left == MASK_WORKPIECE).sum() > 20 for t in episode.truth)


def test_config_rules():
    with pytest.raises(ConfigRule):
        TurntableSceneConfig(shapes=("sphere",))
    with pytest.raises(ConfigRule):
        TurntableSceneConfig(tool_depth=0.4)
