"""``bench kitchen-fronts``: per-front estimation (plane, axis, handle; seed 002), ours against the
Open3D chain a user would write.

Frames: :data:`VIEWS`, drawers and doors of ``sim/models/cabinets.py`` (hinge on either side,
some in a row of units and ajar) rendered by a Kinect-like 640x480 camera with depth noise
from 0.8-1.4 m and -35 to 35 deg, once before any timing. Detections come from the rendered
segmentation (:func:`render_front`). Ours: the per-front stages of
:class:`KitchenFrontsPipeline` (its own timings: points, plane, rectangle, handle, joint).
Baseline: the mask's points, Open3D's ``segment_plane`` (5 mm, 1000 hypotheses, its
defaults' order), the PCA normal of the inliers (``compute_mean_and_covariance``), the
paper's hinge rule (the side edge of the mask farther from the handle's box) and a line fit
(PCA) of that edge's pixels with depth, the handle at its points' mean. Both are scored
against the truth on the same frames (:func:`score_front`). A second comparison, ``plane``,
times the RANSAC plane alone on the same subsample of each front: ``core.planes``'s numpy
``fit_plane_ransac`` ("ours") against Open3D's ``segment_plane`` (``fit_plane_open3d``); the
pipeline's ``plane.ransac`` takes the faster, Open3D.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Literal

import numpy as np

from manipercept.bench.timing import time_interleaved
from manipercept.core.camera import CameraIntrinsics, depth_to_point_map
from manipercept.core.records import Detection, RGBDFrame
from manipercept.core.se3 import angle_between, apply, invert, look_at, make_T

INTRINSICS = CameraIntrinsics.from_fov(640, 480, np.radians(45.0))
"""A Kinect-like camera: 640x480, 45 deg vertical field of view."""


@dataclass(frozen=True)
class FrontTruth:
    """World-frame truth of the one front in a rendered frame.

    Attributes:
        kind: "prismatic" or "revolute".
        axis_point, axis_direction: the joint axis (a point on it; unit, a positive joint
            value opens the front).
        plane_point, plane_normal: a point on the front's outer face and its normal out of the front.
        handle_position: the handle bar's center.
    """

    kind: str
    axis_point: np.ndarray
    axis_direction: np.ndarray
    plane_point: np.ndarray
    plane_normal: np.ndarray
    handle_position: np.ndarray


def _box(mask: np.ndarray) -> np.ndarray:
    rows, cols = np.nonzero(mask)
    return np.array([cols.min(), rows.min(), cols.max() + 1, rows.max() + 1], dtype=np.float64)


@dataclass(frozen=True)
class Unit:
    """One cabinet of a rendered row: a drawer ("prismatic") or a door ("revolute").

    Attributes:
        kind: "prismatic" or "revolute".
        hinge_side: a door's, as ``sim/models/cabinets.py`` names it (its "left" is the
            camera's right).
        opening: the joint's position (m or rad).
        size: (depth, width, height) of the carcass in metres.
        y: the cabinet's position along the row (world y, metres).
    """

    kind: str
    hinge_side: Literal["left", "right"] = "left"
    opening: float = 0.0
    size: tuple[float, float, float] = (0.40, 0.45, 0.60)
    y: float = 0.0


def render_units(units: list[Unit], T_world_camera: np.ndarray, noise: bool = False, seed: int = 0,
                 neighbours: bool = False) -> tuple[RGBDFrame, list[Detection], list[FrontTruth]]:
    """Renders a row of cabinets facing the world's -x at x = 1 m: the frame, the detections
    (front then handle of each unit, in order) and each unit's truth.

    ``neighbours`` closes the row with a plain unit at either end, flush with the carcasses.
    Detections: the front is the moving link's mask (its handle included, as a front's
    instance mask would be), label "front_translational" or "front_rotational"; the
    "handle" is the part of that link standing out of the panel's face, read in the link
    frame from the true depth.
    """
    from manipercept.sim.camera import RGBDCamera
    from manipercept.sim.models.cabinets import CabinetConfig, door, drawer
    from manipercept.sim.noise import DepthNoiseConfig
    from manipercept.sim.world import World

    with World(seed=seed) as world:
        loaded = []
        for index, unit in enumerate(units):
            config = CabinetConfig(position=(1.0, unit.y, 0.0), yaw_rad=float(np.pi), size=unit.size,
                                   hinge_side=unit.hinge_side, opening=unit.opening)
            model = (drawer if unit.kind == "prismatic" else door)(world, config, name=f"unit{index}")
            loaded.append((unit, config, model, "drawer" if unit.kind == "prismatic" else "door"))
        if neighbours:
            ends = (max(units, key=lambda u: u.y), 1.0), (min(units, key=lambda u: u.y), -1.0)
            for unit, side in ends:
                depth, width, height = unit.size
                world.add_box((depth / 2, 0.15, height / 2), make_T(None, [1.0, unit.y + side * (width / 2 + 0.151),
                                                                           height / 2]),
                              mass=0.0, color=(0.85, 0.85, 0.8, 1.0), label="unit")
        camera = RGBDCamera(INTRINSICS, T_world_camera, noise=DepthNoiseConfig() if noise else None)
        capture = camera.capture(world, np.random.default_rng(seed))
        truths, links = [], []
        for unit, config, model, link in loaded:
            axis = model.joint_axis_world(world, "drawer_slide" if link == "drawer" else "hinge")
            T_world_link = model.T_world_link(world, link)
            links.append(T_world_link)
            truths.append(FrontTruth(unit.kind, axis.point_world, axis.direction_world,
                                     apply(T_world_link, [config.panel_thickness, 0.0, 0.0]),
                                     T_world_link[:3, 0].copy(), model.part_centroids_world(world)[f"{link}_handle"]))
    assert capture.instance_mask is not None and capture.link_mask is not None
    points = depth_to_point_map(capture.depth_true, INTRINSICS).reshape(-1, 3)
    detections = []
    for (unit, config, model, link), T_world_link in zip(loaded, links):
        link_pixels = (capture.instance_mask == model.body_id) & (capture.link_mask == model.link_index[link])
        in_link = apply(invert(T_world_link) @ capture.frame.T_world_camera, points).reshape(*link_pixels.shape, 3)
        with np.errstate(invalid="ignore"):
            handle_pixels = link_pixels & (in_link[..., 0] > config.panel_thickness + 1e-3)
        label = "front_translational" if unit.kind == "prismatic" else "front_rotational"
        detections += [Detection(_box(link_pixels), label, 1.0, link_pixels),
                       Detection(_box(handle_pixels), "handle", 1.0, handle_pixels)]
    return capture.frame, detections, truths


def render_front(kind: str, hinge_side: Literal["left", "right"] = "left", standoff: float = 1.0,
                 view_yaw_deg: float = 0.0, opening: float = 0.0, noise: bool = False, seed: int = 0,
                 size: tuple[float, float, float] = (0.40, 0.45, 0.60),
                 neighbours: bool = False) -> tuple[RGBDFrame, list[Detection], FrontTruth]:
    """One unit of :func:`render_units` seen from ``standoff`` in front of it, raised 0.5 / 1.1
    of that, ``view_yaw_deg`` around the vertical, looking at the front's center."""
    from manipercept.sim.models.cabinets import CabinetConfig

    center = np.array([1.0 - size[0] / 2 - CabinetConfig().panel_thickness, 0.0, size[2] / 2])
    yaw = np.radians(view_yaw_deg)
    eye = center + np.array([-np.cos(yaw), np.sin(yaw), 0.5])
    eye = center + standoff * (eye - center) / np.linalg.norm(eye - center)
    frame, detections, truths = render_units([Unit(kind, hinge_side, opening, size)], look_at(eye, center), noise,
                                             seed, neighbours)
    return frame, detections, truths[0]


VIEWS: tuple[dict, ...] = (
    {"kind": "prismatic", "standoff": 1.0, "view_yaw_deg": 20.0},
    {"kind": "prismatic", "standoff": 1.3, "view_yaw_deg": -30.0, "size": (0.45, 0.6, 0.25)},
    {"kind": "revolute", "hinge_side": "left", "standoff": 0.8, "view_yaw_deg": 10.0},
    {"kind": "revolute", "hinge_side": "right", "standoff": 1.1, "view_yaw_deg": -25.0},
    {"kind": "revolute", "hinge_side": "left", "standoff": 1.4, "view_yaw_deg": 35.0, "neighbours": True},
    {"kind": "revolute", "hinge_side": "right", "standoff": 1.0, "view_yaw_deg": 0.0, "opening": 0.1,
     "neighbours": True},
)
"""The benchmark's frames: ``render_front`` keyword arguments (all with depth noise, seed = index)."""


def _line_distance(point: np.ndarray, direction: np.ndarray, query: np.ndarray) -> float:
    offset = np.asarray(query, dtype=np.float64) - point
    return float(np.linalg.norm(offset - (offset @ direction) * direction))


def score_front(truth: FrontTruth, axis_point: np.ndarray | None, axis_direction: np.ndarray | None,
                normal: np.ndarray | None, handle: np.ndarray | None) -> dict:
    """Errors of one front's estimate, world frame: axis direction (deg, undirected), rotation
    axis position (mm, the true axis point's distance from the estimated line), normal (deg)
    and handle position (mm); NaN where not estimated (or, position, for a drawer)."""
    nan = float("nan")
    direction_deg = nan if axis_direction is None else float(
        np.degrees(angle_between(axis_direction, truth.axis_direction, undirected=True)))
    position_mm = nan
    if truth.kind == "revolute" and axis_point is not None and axis_direction is not None:
        unit = np.asarray(axis_direction) / np.linalg.norm(axis_direction)
        position_mm = 1e3 * _line_distance(np.asarray(axis_point), unit, truth.axis_point)
    return {"axis_deg": direction_deg, "axis_position_mm": position_mm,
            "normal_deg": nan if normal is None else float(np.degrees(angle_between(normal, truth.plane_normal,
                                                                                    undirected=True))),
            "handle_mm": nan if handle is None else 1e3 * float(np.linalg.norm(handle - truth.handle_position))}


def _baseline_front(point_map: np.ndarray, front: Detection, handle: Detection, kind: str) -> tuple:
    """The Open3D chain on one front: (axis point, axis direction, normal, handle), camera frame."""
    import open3d as o3d

    assert front.mask is not None and handle.mask is not None  # the rendered detections have masks
    points = point_map[front.mask]
    points = points[np.isfinite(points[:, 2])].astype(np.float64)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    _, inliers = cloud.segment_plane(0.005, 3, 1000)
    mean, covariance = cloud.select_by_index(inliers).compute_mean_and_covariance()
    normal = np.linalg.eigh(covariance)[1][:, 0]
    normal = -normal if normal @ mean > 0 else normal
    handle_points = point_map[handle.mask]
    handle_position = np.nanmean(handle_points, axis=0)
    if kind == "prismatic":
        return mean, normal, normal, handle_position
    # The paper's rule: the hinge on the side edge of the mask farther from the handle.
    rows, cols = np.nonzero(front.mask)
    handle_u = (handle.box[0] + handle.box[2]) / 2
    left_u, right_u = cols.min(), cols.max()
    first = np.full(front.mask.shape[0], front.mask.shape[1])
    last = np.full(front.mask.shape[0], -1)
    np.minimum.at(first, rows, cols)
    np.maximum.at(last, rows, cols)
    edge_cols = first if handle_u - left_u > right_u - handle_u else last
    edge_rows = np.flatnonzero(last >= 0)
    edge = point_map[edge_rows, edge_cols[edge_rows]]
    edge = edge[np.isfinite(edge[:, 2])].astype(np.float64)
    center = edge.mean(axis=0)
    direction = np.linalg.svd(edge - center, full_matrices=False)[2][0]
    return center, direction, normal, handle_position


def bench_kitchen_fronts(repeats: int) -> dict:
    """Per-front estimation over :data:`VIEWS`, ours against the Open3D chain (module docstring).

    Times are per frame summed over its front (one per frame); ``accuracy`` holds both sides'
    median errors on the same frames and the share of doors whose hinge side each got right.
    """
    from manipercept.core.planes import fit_plane_open3d, fit_plane_ransac
    from manipercept.pipelines.kitchen_fronts import KitchenFrontsPipeline
    from manipercept.segment.fronts import front_points

    rendered = [render_front(**view, noise=True, seed=index) for index, view in enumerate(VIEWS)]
    point_maps = [depth_to_point_map(frame.depth_image(), frame.intrinsics) for frame, _, _ in rendered]
    pipeline = KitchenFrontsPipeline()

    def ours() -> float:
        return sum(pipeline.run(frame, detections).fronts[0].timings_ms["total"]
                   for frame, detections, _ in rendered)

    def baseline() -> float:
        start = time.perf_counter_ns()
        for (_, detections, truth), point_map in zip(rendered, point_maps):
            _baseline_front(point_map, detections[0], detections[1], truth.kind)
        return (time.perf_counter_ns() - start) / 1e6

    timing = time_interleaved(ours, baseline, repeats, self_timed=True)
    # The plane alone, on the same subsample of each front's points: which RANSAC to use.
    config = pipeline.config.plane
    samples = []
    for index, ((_, detections, _), point_map) in enumerate(zip(rendered, point_maps)):
        points, _ = front_points(point_map, detections[0], pipeline.config.front_points, config.refine_points)
        samples.append(points[np.random.default_rng(index).integers(0, len(points), config.sample_points)])

    def ours_plane() -> None:
        rng = np.random.default_rng(0)
        for points in samples:
            fit_plane_ransac(points, config.distance_at_1m_m, config.iterations, rng, config.min_inlier_fraction)

    def open3d_plane() -> None:
        for index, points in enumerate(samples):
            fit_plane_open3d(points, config.distance_at_1m_m, config.iterations, index, config.min_inlier_fraction)

    plane = time_interleaved(ours_plane, open3d_plane, repeats)
    plane["what"] = (f"RANSAC plane on {config.sample_points} points x {len(samples)} fronts, "
                     f"{config.iterations} hypotheses (numpy vs Open3D segment_plane, the pipeline's)")
    ours_scores, baseline_scores = [], []
    for (frame, detections, truth), point_map in zip(rendered, point_maps):
        front = pipeline.run(frame, detections).fronts[0]
        ours_scores.append(score_front(truth, front.axis_point, front.axis_direction, front.plane_normal,
                                       front.handle_position))
        T = frame.T_world_camera
        assert T is not None
        point, direction, normal, handle = _baseline_front(point_map, detections[0], detections[1], truth.kind)
        baseline_scores.append(score_front(truth, apply(T, point), T[:3, :3] @ direction, T[:3, :3] @ normal,
                                           apply(T, handle)))
    accuracy = {side: {key: float(np.nanmedian([s[key] for s in scores])) for key in scores[0]}
                for side, scores in (("ours", ours_scores), ("baseline", baseline_scores))}
    for side, scores in (("ours", ours_scores), ("baseline", baseline_scores)):
        doors = [s for s, (_, _, truth) in zip(scores, rendered) if truth.kind == "revolute"]
        accuracy[side]["axes_within_10deg_5cm"] = float(np.mean(
            [s["axis_deg"] <= 10.0 and s["axis_position_mm"] <= 50.0 for s in doors]))
    timing["what"] = f"plane, axis and handle of {len(rendered)} fronts, per frame summed (vs Open3D chain)"
    return {"frames": len(rendered), "estimation": timing, "plane": plane, "accuracy": accuracy,
            "per_front": {"ours": ours_scores, "baseline": baseline_scores}}
