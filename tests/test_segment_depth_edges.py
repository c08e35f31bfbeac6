"""Depth-edge segmentation (seed 000) on analytic scenes: a table seen obliquely, a box and a
cylinder lying on it, ray-cast into depth images with known object and face pixels."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from manipercept.core import CameraIntrinsics, Detection, depth_to_point_map
from manipercept.core.config import validate
from manipercept.core.se3 import look_at
from manipercept.errors import InputError
from manipercept.segment import (
    DepthEdgeConfig,
    SkipReason,
    group_surfaces_by_box,
    segment_by_depth_edges,
    surface_patches,
)

TABLE, BOX, CYLINDER = 0, 1, 2
EYE = np.array([0.0, -0.7, 0.7])  # 1 m from the table's origin, 45 degrees above it
BOX_SPEC = ("box", (-0.12, 0.0, 0.03), (0.12, 0.10, 0.06), 0.5)
CYLINDER_SPEC = ("cylinder", (0.12, 0.05, 0.035), 0.035, 0.2, 0.3)


def _camera(width: int = 640, height: int = 480) -> CameraIntrinsics:
    f = 525.0 * width / 640
    return CameraIntrinsics(np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1]]), width, height)


def _yaw(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _hit_box(origin, rays, center, size, R):
    """Ray parameter of the entry into an oriented box (inf: missed) and the entry face 0..5."""
    o, d = (origin - center) @ R, rays @ R
    with np.errstate(divide="ignore", invalid="ignore"):
        t_a, t_b = (-size / 2 - o) / d, (size / 2 - o) / d
    near, far = np.minimum(t_a, t_b), np.maximum(t_a, t_b)
    t_in, axis = near.max(axis=-1), near.argmax(axis=-1)
    face = 2 * axis + (np.take_along_axis(d, axis[..., None], -1)[..., 0] > 0)
    return np.where((t_in <= far.min(axis=-1)) & (t_in > 0), t_in, np.inf), face


def _hit_cylinder(origin, rays, center, radius, length, R):
    """Ray parameter of the first hit on a capped cylinder whose axis is R's x axis."""
    o, d = (origin - center) @ R, rays @ R
    a = d[..., 1] ** 2 + d[..., 2] ** 2
    b = 2 * (o[1] * d[..., 1] + o[2] * d[..., 2])
    disc = b * b - 4 * a * (o[1] ** 2 + o[2] ** 2 - radius ** 2)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (-b - np.sqrt(disc)) / (2 * a)
        hit = (disc >= 0) & (t > 0) & (np.abs(o[0] + t * d[..., 0]) <= length / 2)
        best = np.where(hit, t, np.inf)
        for end in (-length / 2, length / 2):
            t_cap = (end - o[0]) / d[..., 0]
            p = o + t_cap[..., None] * d
            cap = (t_cap > 0) & (p[..., 1] ** 2 + p[..., 2] ** 2 <= radius ** 2)
            best = np.minimum(best, np.where(cap, t_cap, np.inf))
    return best


def render(objects, camera: CameraIntrinsics | None = None, eye: np.ndarray = EYE):
    """Depth (H, W) float32, object ids (0 = table, i + 1 = objects[i]) and box face ids (-1 elsewhere).

    The table is the plane z = 0 of the world; rays are (x, y, 1) in the camera, so the ray
    parameter of a hit is its depth.
    """
    camera = camera or _camera()
    T_world_camera = look_at(eye, np.zeros(3))
    u, v = np.meshgrid(np.arange(camera.width, dtype=np.float64), np.arange(camera.height, dtype=np.float64))
    rays_camera = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones_like(u)], axis=-1)
    rays = rays_camera @ T_world_camera[:3, :3].T
    origin = T_world_camera[:3, 3]
    with np.errstate(divide="ignore"):
        t = np.where(rays[..., 2] < 0, -origin[2] / rays[..., 2], np.inf)
    ids = np.zeros(t.shape, np.int32)
    faces = np.full(t.shape, -1)
    for i, spec in enumerate(objects):
        if spec[0] == "box":
            t_obj, face = _hit_box(origin, rays, np.array(spec[1]), np.array(spec[2]), _yaw(spec[3]))
        else:
            t_obj, face = _hit_cylinder(origin, rays, np.array(spec[1]), spec[2], spec[3], _yaw(spec[4])), -1
        nearer = t_obj < t
        t = np.where(nearer, t_obj, t)
        ids[nearer] = i + 1
        faces = np.where(nearer, face, faces)
    return np.where(np.isfinite(t), t, 0).astype(np.float32), ids, faces


def box_around(mask: np.ndarray, pad: int = 2) -> np.ndarray:
    rows, cols = np.nonzero(mask)
    return np.array([cols.min() - pad, rows.min() - pad, cols.max() + 1 + pad, rows.max() + 1 + pad], float)


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return (a & b).sum() / (a | b).sum()


def boundary(mask: np.ndarray, other: np.ndarray) -> np.ndarray:
    """Pixels of ``mask`` with a 4-neighbour in ``other``."""
    near = np.zeros_like(mask)
    near[1:] |= other[:-1]
    near[:-1] |= other[1:]
    near[:, 1:] |= other[:, :-1]
    near[:, :-1] |= other[:, 1:]
    return mask & near


def far_from(mask: np.ndarray, distance: int) -> np.ndarray:
    """Pixels of ``mask`` at least ``distance`` pixels (chessboard) from anything outside it,
    the image border included."""
    kernel = np.ones((2 * distance + 1,) * 2, np.uint8)
    return cv2.erode(mask.astype(np.uint8), kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)


@pytest.fixture(scope="module")
def scene():
    depth, ids, faces = render([BOX_SPEC, CYLINDER_SPEC])
    return depth_to_point_map(depth, _camera()), depth, ids, faces


def test_plane_normals_equal_the_plane_normal():
    depth, ids, _ = render([])
    point_map = depth_to_point_map(depth, _camera())
    R_world_camera = look_at(EYE, np.zeros(3))[:3, :3]
    table_normal_camera = R_world_camera.T @ np.array([0.0, 0.0, 1.0])
    inner = far_from(depth > 0, 8)
    for config in (DepthEdgeConfig(), DepthEdgeConfig.paper(), DepthEdgeConfig(normal_offset_px=3)):
        normals = surface_patches(point_map, None, config).normals
        angle = np.arccos(np.clip(normals[inner] @ table_normal_camera, -1, 1))
        assert angle.max() < 1e-3, config
        # toward the camera: the normal points back along the ray to the pixel
        assert (np.einsum("ij,ij->i", normals[inner], point_map[inner]) < 0).all()


def test_normals_are_nan_without_depth(scene):
    point_map = scene[0].copy()
    point_map[200:210, 300:310] = np.nan
    maps = surface_patches(point_map)
    assert np.isnan(maps.normals[200:210, 300:310]).all()
    assert not maps.surface[200:210, 300:310].any()
    assert (maps.patch_labels[200:210, 300:310] == -1).all()


def test_edges_along_the_silhouette_and_the_folds(scene):
    point_map, _, ids, faces = scene
    box = ids == BOX
    silhouette = boundary(box, ids != BOX) | boundary(ids != BOX, box)
    fold = np.zeros_like(box)
    for face in np.unique(faces[box]):
        fold |= boundary(box & (faces == face), box & (faces != face))
    assert fold.sum() > 50 and silhouette.sum() > 200
    maps = surface_patches(point_map)
    assert (maps.patch_labels[fold | silhouette] == -1).all()
    face_labels, checked = [], 0
    for face in np.unique(faces[box]):
        labels = maps.patch_labels[box & (faces == face)]
        assert len(np.unique(labels[labels > 0])) == 1  # one patch per face ...
        face_labels.append(labels.max())
        inner = far_from(box & (faces == face), 6)  # none on the side face seen edge-on
        assert maps.surface[inner].all()
        checked += inner.sum() > 100
    assert checked == 2
    table_labels = np.unique(maps.patch_labels[ids == TABLE])
    assert len(set(face_labels)) == len(face_labels) and not set(face_labels) & set(table_labels)  # ... of its own
    assert maps.surface[far_from(ids == TABLE, 8)].mean() > 0.99
    # The paper's one-pixel normals mark folds in a thinner band, and sharper: a pixel whose
    # normal is blended from both faces still leaves some surface specks on the default's band.
    paper = surface_patches(point_map, None, DepthEdgeConfig.paper())
    assert (~paper.surface[fold]).mean() > 0.9 > (~maps.surface[fold]).mean()


def test_depth_term_separates_parallel_faces_the_normals_merge(scene):
    point_map, _, ids, faces = scene
    box = ids == BOX
    top = box & (faces == np.bincount(faces[box]).argmax())  # the top face is the largest here
    with_jump = DepthEdgeConfig()
    without = DepthEdgeConfig(depth_jump=False)
    paper_with_jump = DepthEdgeConfig(**{**DepthEdgeConfig.paper().__dict__, "depth_jump": True})

    def top_in_table(config):
        labels = surface_patches(point_map, None, config).patch_labels
        table_label = np.bincount(labels[(ids == TABLE) & (labels > 0)]).argmax()
        top_labels = labels[top & (labels > 0)]
        return (top_labels == table_label).mean()

    assert top_in_table(without) > 0.95
    assert top_in_table(DepthEdgeConfig.paper()) > 0.95
    assert top_in_table(with_jump) == 0.0
    assert top_in_table(paper_with_jump) == 0.0


def test_algorithm_2_keeps_the_box_faces_and_rejects_the_table(scene):
    point_map, _, ids, faces = scene
    box = ids == BOX
    (result,) = segment_by_depth_edges(point_map, [Detection(box_around(box), "block")])
    assert result.skip is None
    mask = result.full_mask(*box.shape)
    assert result.num_patches == len(np.unique(faces[box]))  # one patch per visible face
    assert (mask & box).sum() / box.sum() > 0.97
    # edge bands split down the middle: at a contact fold that can be a pixel off
    assert (mask & ~box).sum() / mask.sum() < 0.02
    np.testing.assert_array_equal(result.points, point_map[mask])
    # The paper's setting loses the top face: merged with the table, it spills out of the box.
    (paper,) = segment_by_depth_edges(point_map, [Detection(box_around(box), "block")], DepthEdgeConfig.paper())
    paper_mask = paper.full_mask(*box.shape)
    top = box & (faces == np.bincount(faces[box]).argmax())
    assert (paper_mask & top).sum() / top.sum() < 0.05
    assert (paper_mask & box & ~top).sum() / (box & ~top).sum() > 0.6


def test_group_surfaces_by_box_counts_inside_against_expanded():
    labels = np.zeros((50, 50), np.int32)
    labels[10:20, 10:20] = 1  # all inside the box
    labels[30:40, 5:15] = 2  # half of it in the ring: rejected
    labels[21:31, 30:39] = 3  # 81 of 90 pixels inside: kept (>= 90 %)
    labels[30, 30:39] = 3
    labels[0:2, 0:3] = 4  # only in the ring
    box_in_window = (5, 5, 45, 30)  # rows 5..29 inside: patch 3 has rows 21..29 inside
    kept, pixels = group_surfaces_by_box(labels, box_in_window)
    assert kept.tolist() == [False, True, False, True, False]
    np.testing.assert_array_equal(pixels, np.bincount(labels.ravel()))
    kept, _ = group_surfaces_by_box(labels, box_in_window, DepthEdgeConfig(min_inside_fraction=0.95))
    assert kept.tolist() == [False, True, False, False, False]
    kept, _ = group_surfaces_by_box(labels, box_in_window, DepthEdgeConfig(min_patch_pixels=200))
    assert not kept.any()


def test_adjacent_objects_with_their_own_boxes_do_not_mix():
    left = ("box", (-0.06, 0.0, 0.03), (0.1, 0.1, 0.06), 0.0)
    right = ("box", (0.045, 0.0, 0.04), (0.09, 0.1, 0.08), 0.0)  # touching the left one
    depth, ids, _ = render([left, right])
    point_map = depth_to_point_map(depth, _camera())
    detections = [Detection(box_around(ids == 1), "a"), Detection(box_around(ids == 2), "b")]
    masks = [r.full_mask(*ids.shape) for r in segment_by_depth_edges(point_map, detections)]
    assert not (masks[0] & masks[1]).any()
    for i, mask in enumerate(masks):
        truth = ids == i + 1
        assert (mask & ~truth).sum() / mask.sum() < 0.02
        assert iou(mask, truth) > 0.9


def test_bad_boxes_give_skip_reasons(scene):
    point_map = scene[0].copy()
    point_map[:60, :80] = np.nan
    boxes = {
        SkipReason.OUTSIDE_IMAGE: [700, 10, 760, 50],
        SkipReason.EMPTY_BOX: [300, 200, 300, 260],
        SkipReason.NO_DEPTH: [5, 5, 60, 50],
        SkipReason.TOO_FEW_POINTS: [500, 400, 503, 403],  # a bit of table: it spills out
    }
    detections = [Detection(box, "x") for box in boxes.values()]
    detections += [Detection([np.nan, 0, 10, 10], "x"), Detection([50, 50, 10, 10], "x"),
                   Detection([-1e9, -1e9, 1e9, 1e9], "x")]
    results = segment_by_depth_edges(point_map, detections)
    assert [r.skip for r in results[:4]] == list(boxes)
    assert results[4].skip is SkipReason.EMPTY_BOX and results[5].skip is SkipReason.EMPTY_BOX
    for r in results[:6]:
        assert r.points.shape == (0, 3)
    assert results[6].skip is None  # a box over the whole image: nothing spills, all is kept
    assert [r.detection_index for r in results] == list(range(len(detections)))


@pytest.mark.parametrize("sigma_at_1m", [0.001, 0.002])
def test_mask_iou_under_depth_noise(scene, sigma_at_1m):
    _, depth, ids, _ = scene
    rng = np.random.default_rng(7)
    detections = [Detection(box_around(ids == BOX), "block"), Detection(box_around(ids == CYLINDER), "rod")]
    for _ in range(3):
        # Kinect-like: noise grows with the square of depth
        noisy = depth + rng.normal(0, sigma_at_1m, depth.shape).astype(np.float32) * depth ** 2
        results = segment_by_depth_edges(depth_to_point_map(noisy, _camera()), detections)
        for result, object_id in zip(results, (BOX, CYLINDER)):
            assert iou(result.full_mask(*ids.shape), ids == object_id) > 0.8


def test_windows_see_the_whole_image(scene):
    point_map = scene[0]
    full = surface_patches(point_map)
    window = (200, 180, 320, 290)
    part = surface_patches(point_map, window)
    assert part.window == window
    rows, cols = slice(180, 290), slice(200, 320)
    np.testing.assert_array_equal(part.normals, full.normals[rows, cols])
    np.testing.assert_array_equal(part.edge_values, full.edge_values[rows, cols])
    np.testing.assert_array_equal(part.depth_jump, full.depth_jump[rows, cols])
    np.testing.assert_array_equal(part.surface, full.surface[rows, cols])
    empty = surface_patches(point_map, (700, 0, 800, 10))
    assert empty.patch_labels.shape == (10, 0)


def test_config_validation_and_paper_setting():
    paper = DepthEdgeConfig.paper()
    assert (paper.normal_offset_px, paper.normal_stencil, paper.edge_step_px) == (1, "forward", 1)
    assert not paper.depth_jump and paper.reclaim_edge_px == 0 and paper.surface_open_px == 0
    assert (paper.min_normal_dot, paper.expand_ratio, paper.min_inside_fraction) == (0.5, 0.2, 0.9)
    with pytest.raises(InputError, match="normal_offset_px"):
        validate(DepthEdgeConfig(normal_offset_px=0))
    with pytest.raises(InputError, match="normal_stencil"):
        validate(DepthEdgeConfig(normal_stencil="sobel"))


SMALL = _camera(160, 120)
SMALL_SCENE = render([BOX_SPEC, CYLINDER_SPEC], SMALL)


@settings(max_examples=25, deadline=None)
@given(scale=st.floats(0.25, 4.0))
def test_edge_map_is_invariant_to_a_global_depth_scale(scale):
    # Scaling every point scales the scene about the camera: same angles, same relative steps.
    point_map = depth_to_point_map(SMALL_SCENE[0], SMALL)
    scaled = (point_map * np.float32(scale)).astype(np.float32)
    a, b = surface_patches(point_map), surface_patches(scaled)
    np.testing.assert_allclose(b.normals, a.normals, atol=1e-4)
    np.testing.assert_allclose(b.edge_values, a.edge_values, atol=1e-4)
    assert (a.depth_jump == b.depth_jump).mean() > 0.999
    assert (a.surface == b.surface).mean() > 0.995


@settings(max_examples=25, deadline=None)
@given(holes=st.lists(st.tuples(st.integers(0, 159), st.integers(0, 119), st.integers(1, 12), st.integers(1, 12)),
                      max_size=8),
       speckle=st.floats(0.0, 0.3), seed=st.integers(0, 2 ** 16),
       box=st.tuples(st.floats(-20, 170), st.floats(-20, 130), st.floats(1, 90), st.floats(1, 90)))
def test_masks_never_hold_pixels_without_depth(holes, speckle, seed, box):
    depth = SMALL_SCENE[0].copy()
    for x, y, w, h in holes:
        depth[y:y + h, x:x + w] = 0
    depth[np.random.default_rng(seed).random(depth.shape) < speckle] = np.nan
    point_map = depth_to_point_map(depth, SMALL)
    x0, y0, w, h = box
    ids = SMALL_SCENE[1]
    detections = [Detection([x0, y0, x0 + w, y0 + h], "any"), Detection(box_around(ids == BOX), "block")]
    for result in segment_by_depth_edges(point_map, detections):
        assert np.isfinite(result.points).all()
        mask = result.full_mask(*depth.shape)
        assert not (mask & ~(depth > 0)).any()
        assert len(result.points) == mask.sum() or result.skip is not None
