"""Pose of cylindrical pellets from surface patches (seed 004, Algorithms 1 and 2).

Algorithm 1 turns each smooth patch of the scan into a pellet estimate: flat or cylindrical
by its mean curvature, the surface centroid, the approach normal (flat: the mean normal;
cylindrical: tangent x normal gives the axis, the points projected on the cross-sectional
plane give the approach normal by PCA), the patch's length and breadth in the object frame,
and a size check against the known pellet: qualified, occluded (smaller, verified in the
image) or merged (larger, refined in the image). Algorithm 2 searches the image only inside
the patch's projection: a circle on a flat top, two edges across a side.

What we add to make it accurate, and why:

- Mean curvature per patch, not averaged per point: a 0.2 mm range noise alone gives a flat
  point's k-neighbourhood a surface variation (~0.02) several times that of a 6 mm cylinder
  at the same scale (~0.004). Regressing the normals' tangential part on position over the
  whole patch gives the shape operator S; H = trace(S) / 2 is 0 on a top and 1 / (2 r) =
  83 m^-1 on a side, and the patch's hundreds of points average the noise away.
- The surface centroid lies on the surface, not at the pellet's center, and a partly hidden
  face shifts it. Tops: the least-squares plane, the patch grown back onto that plane over
  the rim band that region growing leaves out (its normals mix top and side), and a circle
  of the known radius fitted to the convex hull of the face; hull vertices on an occluder's
  chord lie inside the circle and are dropped. The center is half a nominal height below.
  Sides: a Gauss-Newton cylinder fit (axis direction and position, radius with a prior of
  the known radius) started from the paper's axis and approach normal; the center lies on
  the axis, halfway between the ends, and an end hidden under a higher surface is replaced
  by the visible end minus the nominal height.
- Both faces of a tilted pellet become patches; :func:`suppress_duplicates` keeps the more
  confident estimate of centers closer than a radius.

Directions: ``approach_normal`` points out of the surface toward the sensor (``toward``);
``axis`` is the pellet's axis, turned the same way. Confidence is a heuristic score, not
a calibrated probability: visible share of the expected face times the fit quality.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Annotated, Literal

import cv2
import numba
import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.spatial import ConvexHull, QhullError, cKDTree

from manipercept.core.camera import CameraIntrinsics
from manipercept.core.config import Range, require_order
from manipercept.core.se3 import apply, invert
from manipercept.estimate.cylinder import gated_normal_equations, surface_residuals, surface_step
from manipercept.segment.region_growing import SurfaceNormals

Surface = Literal["flat", "cylindrical"]
Status = Literal["qualified", "occluded", "merged"]

UP = np.array([0.0, 0.0, 1.0])
TANGENT_SAMPLES = 64  # points per patch for the paper's tangent step: enough for a mean axis
FIT_SAMPLES = 400  # points per patch for the cylinder fit
FIT_RMS_SCALE = 0.0005  # residual RMS at which the fit quality falls to one half


@dataclass(frozen=True)
class PelletGeometry:
    """The known pellet. Attributes:
    radius: nominal radius, metres.
    radius_tolerance: the radius varies within +- this, metres.
    height_min: shortest pellet, metres.
    height_max: longest pellet, metres.
    """

    radius: Annotated[float, Range(0.0005, 0.1)] = 0.006
    radius_tolerance: Annotated[float, Range(0.0, 0.01)] = 0.0005
    height_min: Annotated[float, Range(0.001, 0.5)] = 0.014
    height_max: Annotated[float, Range(0.001, 0.5)] = 0.017

    def __post_init__(self) -> None:
        require_order(self, ("height_min", "height_max"))


    @property
    def height_mid(self) -> float:
        return 0.5 * (self.height_min + self.height_max)


@dataclass(frozen=True)
class PelletEstimateConfig:
    """Attributes:
    cylindrical_curvature: fraction of a side's mean curvature 1 / (2 r) above which a patch
        is cylindrical.
    size_tolerance: relative; a patch longer than the pellet's largest size by more is merged.
    occluded_fraction: a patch shorter (or narrower) than this share of the expected size is
        occluded.
    plane_tolerance: metres; points this close to a top's plane are grown back onto it.
    occluder_height: metres; scan points this far above a side's continuation beyond an end
        hide that end.
    fit_iterations: Gauss-Newton steps of the cylinder fit.
    """

    cylindrical_curvature: Annotated[float, Range(0.0, 10.0)] = 0.5
    size_tolerance: Annotated[float, Range(0.0, 10.0)] = 0.2
    occluded_fraction: Annotated[float, Range(0.0, 1.0)] = 0.75
    plane_tolerance: Annotated[float, Range(0.0, 0.1)] = 0.0006
    occluder_height: Annotated[float, Range(0.0, 0.1)] = 0.001
    fit_iterations: Annotated[int, Range(1, 1000)] = 10


@dataclass(frozen=True)
class PelletEstimate:
    """One pellet, world frame.

    Attributes:
        center: (3,) the pellet's center (on its axis, halfway between the faces), metres.
        surface_point: (3,) the pick point on the visible surface, metres: a qualified top's
            fitted circle center, else the patch's centroid on the fitted surface.
        axis: (3,) unit pellet axis, pointing toward the sensor's side.
        approach_normal: (3,) unit surface normal at ``surface_point``, out of the surface
            toward the sensor.
        surface: "flat" (a top) or "cylindrical" (a side).
        status: "qualified", "occluded" (patch smaller than the pellet) or "merged" (larger).
        confidence: heuristic score in [0, 1].
        extent: (2,) length and breadth of the patch in the object frame, metres.
        num_points: points of the patch.
    """

    center: np.ndarray
    surface_point: np.ndarray
    axis: np.ndarray
    approach_normal: np.ndarray
    surface: Surface
    status: Status
    confidence: float
    extent: np.ndarray
    num_points: int


def estimate_pellets(points: np.ndarray, surface: SurfaceNormals, patches: list[np.ndarray],
                     pellet: PelletGeometry = PelletGeometry(), config: PelletEstimateConfig = PelletEstimateConfig(),
                     toward: np.ndarray = UP) -> list[PelletEstimate]:
    """Algorithm 1 for every patch.

    Args:
        points: (N, 3) the conditioned cloud, world frame (a top-down scan: xy is the view plane).
        surface: its normals, curvature and neighbourhoods.
        patches: point indices of each patch (region growing).
        pellet: the known pellet.
        config: thresholds.
        toward: (3,) unit direction toward the sensor.

    Returns:
        One estimate per patch, in the patches' order.
    """
    toward = np.asarray(toward, dtype=np.float64)
    if not patches:
        return []
    # Hidden ends are probed in the view plane: a 2-D tree over the points across ``toward``.
    across = _basis_across(toward)
    scene = _Scene(points, surface, points @ toward, across, cKDTree(points @ across), toward)
    # Patch statistics in a few batched calls: numpy calls on 3x3 matrices cost ~50 us each,
    # and made patch by patch they took most of Algorithm 1's time (~80 -> ~50 ms a scan).
    means, covariances, frames, curvature = _patch_moments(points, surface.normals, patches)
    sides = np.flatnonzero(curvature > config.cylindrical_curvature / (2.0 * pellet.radius))
    side_starts: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    if len(sides):
        axes, normals = _paper_axes_and_normals([patches[i] for i in sides], scene, covariances[sides])
        side_starts = {int(i): (axis, normal) for i, axis, normal in zip(sides, axes, normals)}
    return [_side_estimate(patch, scene, *side_starts[i], pellet, config) if i in side_starts
            else _top_estimate(patch, scene, means[i], frames[i], pellet, config)
            for i, patch in enumerate(patches)]


def patch_mean_curvature(points: np.ndarray, normals: np.ndarray) -> float:
    """Mean curvature H of a patch, 1/m: half the trace of its least-squares shape operator.

    Args:
        points: (M, 3) patch points, M >= 3.
        normals: (M, 3) their unit normals (one orientation).
    """
    return float(_patch_moments(points, normals, [np.arange(len(points))])[3][0])


def _patch_moments(points: np.ndarray, normals: np.ndarray, patches: list[np.ndarray]):
    """Means (P, 3), covariances (P, 3, 3), principal frames (P, 3, 3: columns by rising
    variance) and mean curvatures (P,) of the patches.

    The shape operator S maps a step in the tangent plane to the change of the normal: the
    least-squares fit of y = normals . T on x = (points - mean) . T, T the two largest
    principal directions, is S = (X'X)^-1 X'(Y - mean Y), both from per-patch sums.
    """
    flat = np.concatenate(patches)
    starts = np.concatenate([[0], np.cumsum([len(p) for p in patches])[:-1]])
    counts = np.array([len(p) for p in patches], dtype=np.float64)[:, None, None]
    reference = points[flat].mean(axis=0)  # sums of products about a near point stay exact
    p, n = points[flat] - reference, normals[flat]
    mean_p = np.add.reduceat(p, starts, axis=0) / counts[:, :, 0]
    mean_n = np.add.reduceat(n, starts, axis=0) / counts[:, :, 0]
    covariance = np.add.reduceat(p[:, :, None] * p[:, None, :], starts, axis=0) / counts \
        - mean_p[:, :, None] * mean_p[:, None, :]
    cross = np.add.reduceat(p[:, :, None] * n[:, None, :], starts, axis=0) / counts \
        - mean_p[:, :, None] * mean_n[:, None, :]
    _, frames = np.linalg.eigh(covariance)
    tangent = frames[:, :, 1:]
    # A tiny ridge keeps the batch solvable when a patch is a line of points.
    xx = np.einsum("pai,pab,pbj->pij", tangent, covariance, tangent) + 1e-14 * np.eye(2)
    xy = np.einsum("pai,pab,pbj->pij", tangent, cross, tangent)
    shape = np.linalg.solve(xx, xy)
    return mean_p + reference, covariance, frames, 0.5 * np.trace(shape, axis1=1, axis2=2)


def suppress_duplicates(estimates: list[PelletEstimate], min_distance: float) -> list[PelletEstimate]:
    """Keeps the most confident of estimates whose centers lie closer than ``min_distance``.

    The top and the side of one pellet give two patches and two estimates of one center.
    Returns the kept estimates, most confident first.
    """
    ranked = sorted(estimates, key=lambda e: -e.confidence)
    if not ranked:
        return []
    centers = np.array([e.center for e in ranked])
    close = np.linalg.norm(centers[:, None] - centers[None], axis=2) < min_distance
    kept = np.zeros(len(ranked), dtype=bool)
    for i in range(len(ranked)):  # greedy in rank order: a few hundred estimates at most
        kept[i] = not (close[i, :i] & kept[:i]).any()
    return [estimate for estimate, keep in zip(ranked, kept) if keep]


@dataclass(frozen=True)
class _Scene:
    points: np.ndarray
    surface: SurfaceNormals
    heights: np.ndarray  # (N,) points . toward
    across: np.ndarray  # (3, 2) basis of the view plane
    view_tree: cKDTree
    toward: np.ndarray


def _basis_across(toward: np.ndarray) -> np.ndarray:
    seed = np.array([1.0, 0.0, 0.0]) if abs(toward[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(toward, seed)
    u /= np.linalg.norm(u)
    return np.column_stack([np.cross(u, toward), u])


def _facing(vector: np.ndarray, toward: np.ndarray) -> np.ndarray:
    """Unit ``vector`` turned to the sensor's side."""
    vector = vector / np.linalg.norm(vector)
    return -vector if vector @ toward < 0 else vector


def _top_estimate(patch: np.ndarray, scene: _Scene, centroid: np.ndarray, vectors: np.ndarray,
                  pellet: PelletGeometry, config: PelletEstimateConfig) -> PelletEstimate:
    """A flat top: plane, face grown back over the rim band, known-radius circle on its hull.

    ``centroid`` (3,) and ``vectors`` (3, 3, principal directions by rising variance): the patch's.
    """
    # The paper's mean normal; the patch's least-squares plane is its noise-free version.
    normal = _facing(vectors[:, 0], scene.toward)
    face = _grow_onto_surface(patch, scene, lambda p: (p - centroid) @ normal, config.plane_tolerance)
    face_points = scene.points[face]
    residual = (face_points - centroid) @ normal
    in_plane = vectors[:, 1:][:, ::-1]  # (3, 2): largest direction first
    coords = (face_points - centroid) @ in_plane
    center_2d = _face_circle(coords, pellet.radius)
    top_center = centroid + in_plane @ center_2d
    extent = np.ptp(coords, axis=0)
    diameter = 2.0 * pellet.radius
    status = _status(extent[0] > diameter * (1 + config.size_tolerance),
                     extent[1] < diameter * config.occluded_fraction)
    if status == "merged":  # a circle over two faces means nothing: keep the centroid
        top_center = centroid
    confidence = _confidence(extent, np.array([diameter, diameter]), float(np.sqrt(np.mean(residual ** 2))),
                             float(normal @ scene.toward), status)
    # The cup seals with the most margin on the face's center; on a face seen only in part
    # (occluded), the centroid keeps it on what was seen.
    pick_point = top_center if status == "qualified" else centroid
    return PelletEstimate(top_center - 0.5 * pellet.height_mid * normal, pick_point, normal, normal, "flat",
                          status, confidence, extent, len(face))


def _grow_onto_surface(patch: np.ndarray, scene: _Scene, off_surface, tolerance: float) -> np.ndarray:
    """The patch plus its points' neighbours that lie on its fitted surface.

    Region growing leaves out the band along a crease (its points' normals mix both faces);
    one neighbourhood (~2 mm) takes it back, not so far as a touching neighbour's face.
    ``off_surface`` maps (M, 3) points to their (M,) distances from the surface.
    """
    # Boolean marks over the cloud: ~3.5x faster than setdiff1d / union1d on these sizes.
    marked = np.zeros(len(scene.points), dtype=bool)
    marked[scene.surface.neighbours[patch].ravel()] = True
    marked[patch] = False
    candidates = np.flatnonzero(marked)
    marked[candidates[np.abs(off_surface(scene.points[candidates])) >= tolerance]] = False
    marked[patch] = True
    return np.flatnonzero(marked)


def _face_circle(coords: np.ndarray, radius: float) -> np.ndarray:
    """Center (2,) of the known-radius circle through the face's convex hull.

    Hull vertices on the rim lie at the radius from the center; those on the chord an
    occluder cuts lie inside, those on a touching neighbour's face outside: after the first
    fits, vertices off the circle by more than 0.7 mm are dropped.
    """
    start = coords.mean(axis=0)
    try:
        vertices = np.ascontiguousarray(coords[ConvexHull(coords).vertices])
    except QhullError:  # a degenerate face (a line of points): its mean is all there is
        return start
    center = _fit_circle(vertices, start, radius, 0.0007)
    return center if np.linalg.norm(center - start) < radius else start


@numba.njit(cache=True)
def _fit_circle(vertices: np.ndarray, start: np.ndarray, radius: float, trim: float) -> np.ndarray:
    """Gauss-Newton on |v - c| - radius over c (2x2 normal equations); trimmed from the third step.

    numba: 12 steps over a few dozen vertices cost more in numpy calls than in arithmetic
    (a face took 0.6 ms with numpy's lstsq, 0.13 ms now, the hull included).
    """
    cx, cy = start[0], start[1]
    n = len(vertices)
    keep = np.ones(n, dtype=np.bool_)
    for iteration in range(12):
        if iteration >= 2:
            kept = 0
            for i in range(n):
                distance = np.hypot(vertices[i, 0] - cx, vertices[i, 1] - cy)
                keep[i] = abs(distance - radius) < trim
                kept += keep[i]
            if kept < 3:
                keep[:] = True
        a = b = c = gx = gy = 0.0
        for i in range(n):
            if not keep[i]:
                continue
            dx, dy = vertices[i, 0] - cx, vertices[i, 1] - cy
            rho = max(np.hypot(dx, dy), 1e-12)
            jx, jy, r = -dx / rho, -dy / rho, rho - radius
            a += jx * jx
            b += jx * jy
            c += jy * jy
            gx -= jx * r
            gy -= jy * r
        det = a * c - b * b
        if det <= 1e-18:
            break
        sx, sy = (c * gx - b * gy) / det, (a * gy - b * gx) / det
        cx, cy = cx + sx, cy + sy
        if np.hypot(sx, sy) < 1e-7:
            break
    return np.array([cx, cy])


def _side_estimate(patch: np.ndarray, scene: _Scene, axis: np.ndarray, approach: np.ndarray,
                   pellet: PelletGeometry, config: PelletEstimateConfig) -> PelletEstimate:
    """A cylindrical side: from the paper's axis and approach normal, a cylinder fit."""
    points = scene.points[patch]
    centroid = points.mean(axis=0)
    # Uniform samples of the visible half seen from above sit, on average, pi r / 4 in
    # front of the axis: the fit's start.
    sample = np.ascontiguousarray(points[:: -(-len(points) // FIT_SAMPLES)])
    start = centroid - 0.25 * np.pi * pellet.radius * approach
    prior_sigma = pellet.radius_tolerance / np.sqrt(3.0)  # a uniform +- tolerance
    on_axis, axis, radius, rms = _fit_side(sample, start, axis, pellet.radius, prior_sigma, config.fit_iterations)
    axis = _facing(axis, scene.toward) if abs(axis @ scene.toward) > 1e-9 else axis
    offset = centroid - on_axis
    t_centroid = offset @ axis
    approach = offset - t_centroid * axis
    approach = _facing(approach, scene.toward)
    surface_point = on_axis + t_centroid * axis + radius * approach
    chord = np.cross(axis, approach)

    def off_surface(p: np.ndarray) -> np.ndarray:
        offset = p - on_axis
        return np.linalg.norm(offset - np.outer(offset @ axis, axis), axis=1) - radius

    grown = _grow_onto_surface(patch, scene, off_surface, config.plane_tolerance)
    side = scene.points[grown]
    along = (side - on_axis) @ axis
    extent = np.array([np.ptp(along), np.ptp((side - on_axis) @ chord)])
    t_low, t_high = along.min(), along.max()
    if extent[0] < pellet.height_min:
        hidden_low, hidden_high = (_end_hidden(scene, on_axis, axis, approach, radius, t, sign, config)
                                   for t, sign in ((t_low, -1.0), (t_high, 1.0)))
        if hidden_low and not hidden_high:
            t_low = t_high - pellet.height_mid
        elif hidden_high and not hidden_low:
            t_high = t_low + pellet.height_mid
    status = _status(extent[0] > pellet.height_max * (1 + config.size_tolerance)
                     or extent[1] > 2 * pellet.radius * (1 + config.size_tolerance),
                     extent[0] < pellet.height_min * config.occluded_fraction
                     or extent[1] < 2 * pellet.radius * config.occluded_fraction)
    confidence = _confidence(extent, np.array([pellet.height_mid, 2 * pellet.radius]), rms,
                             float(approach @ scene.toward), status)
    center = on_axis + 0.5 * (t_low + t_high) * axis
    return PelletEstimate(center, surface_point, axis, approach, "cylindrical", status, confidence, extent, len(grown))


def _paper_axes_and_normals(patches: list[np.ndarray], scene: _Scene,
                            covariances: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Algorithm 1 steps 9-11 for side patches: axes (P, 3) and approach normals (P, 3).

    The tangent at a point is the direction in which its neighbours' normals deviate most
    (the principal direction of their scatter); tangent x normal runs along the axis, and
    the principal direction of these per-point axes (their signs are arbitrary) is the
    patch's. Its points projected onto the cross-sectional plane have the axis as their
    smallest principal direction and the approach normal as the second.
    ``covariances``: (P, 3, 3) of each patch's points.
    """
    samples = [patch[:: -(-len(patch) // TANGENT_SAMPLES)] for patch in patches]
    starts = np.concatenate([[0], np.cumsum([len(sample) for sample in samples])[:-1]])
    sample = np.concatenate(samples)
    neighbour_normals = scene.surface.normals[scene.surface.neighbours[sample]]  # (S, k, 3)
    deviation = neighbour_normals - neighbour_normals.mean(axis=1, keepdims=True)
    _, vectors = np.linalg.eigh(np.einsum("ski,skj->sij", deviation, deviation))
    point_axes = np.cross(vectors[:, :, 2], scene.surface.normals[sample])
    _, axis_vectors = np.linalg.eigh(np.add.reduceat(point_axes[:, :, None] * point_axes[:, None, :], starts, axis=0))
    axes = axis_vectors[:, :, 2]
    # The patch covariance projected onto the plane across the axis: (I - a a') C (I - a a').
    projector = np.eye(3)[None] - axes[:, :, None] * axes[:, None, :]
    _, section = np.linalg.eigh(projector @ covariances @ projector)  # rising: axis, approach, chord
    approach = section[:, :, 1] * np.where(section[:, :, 1] @ scene.toward < 0, -1.0, 1.0)[:, None]
    return axes, approach


def _end_hidden(scene: _Scene, on_axis: np.ndarray, axis: np.ndarray, approach: np.ndarray, radius: float,
                t_end: float, sign: float, config: PelletEstimateConfig) -> bool:
    """Whether something higher than the side's continuation covers the view beyond one end.

    Were the pellet longer, its surface would continue past ``t_end``; the scanner sees there
    either the cap or lower things (a real end), or a surface above the continuation (a hidden
    end). Probes 1, 2 and 3 mm past the end, in the view plane.
    """
    probes = on_axis + (t_end + sign * np.array([0.001, 0.002, 0.003]))[:, None] * axis + radius * approach
    for probe, near in zip(probes, scene.view_tree.query_ball_point(probes @ scene.across, 0.001)):
        if near and np.any(scene.heights[near] > probe @ scene.toward + config.occluder_height):
            return True
    return False


def _status(larger: bool, smaller: bool) -> Status:
    return "merged" if larger else "occluded" if smaller else "qualified"


def _confidence(extent: np.ndarray, expected: np.ndarray, rms: float, facing: float, status: Status) -> float:
    """Visible share of the expected face x fit quality x facing, halved for a merged patch.

    ``facing`` is the cosine between the face's normal and the view: the scanner samples a
    face tilted by theta cos(theta) times as densely across its tilt, so a steep face's
    edges, where its center is found, are known that much more coarsely.
    """
    coverage = float(np.clip(np.prod(np.minimum(extent / expected, 1.0)), 0.0, 1.0))
    quality = 1.0 / (1.0 + (rms / FIT_RMS_SCALE) ** 2)
    return coverage * quality * max(facing, 0.0) * (0.5 if status == "merged" else 1.0)


@numba.njit(cache=True)
def _fit_side(points: np.ndarray, center: np.ndarray, axis: np.ndarray, prior_radius: float, prior_sigma: float,
              iterations: int):
    """Gauss-Newton on r_i = |(p_i - c) x a| - radius, with a prior on the radius.

    Unknowns: tilt of a (2), shift of c across a (2), radius (1). A short, partly hidden arc
    pins the radius poorly, so the known radius enters as one more residual
    (radius - prior) / prior_sigma, weighed against the points' own noise. Points off the
    surface by more than 2.5 robust sigmas (at least 0.5 mm) leave the step. numba, as in
    ``estimate/cylinder.py`` (0.05 ms there against 1.7 ms in numpy): it runs for every side
    patch, ~90 a scan, 0.04 ms each.

    Returns:
        A point on the axis (3,), the unit axis (3,), the radius and the inliers' RMS.
    """
    c = center.copy()
    a = axis.copy()
    radius = prior_radius
    n = len(points)
    residual = np.empty(n)
    jacobian = np.empty((n, 5))
    rms = 0.0
    for _ in range(iterations):
        u, v = surface_residuals(points, c, a, radius, residual, jacobian)
        sigma = 1.4826 * np.median(np.abs(residual - np.median(residual)))
        normal, gradient, count, sum_squares = gated_normal_equations(residual, jacobian, max(2.5 * sigma, 5e-4))
        if count < 6:
            break
        rms = np.sqrt(sum_squares / count)
        weight = (max(rms, 1e-5) / prior_sigma) ** 2  # the prior counts as one point of the data's noise
        normal[4, 4] += weight
        gradient[4] -= weight * (radius - prior_radius)
        c, a, radius, converged = surface_step(c, a, radius, u, v, np.linalg.solve(normal, gradient))
        if converged:
            break
    return c, a, radius, rms


@dataclass(frozen=True)
class ImageRefineConfig:
    """Attributes:
    roi_margin: the ROI is the patch's projection grown by this share of the projected radius.
    canny_high: upper Canny threshold of the circle search (HoughCircles' param1).
    circle_votes: accumulator votes a circle needs, as a share of its circumference in pixels.
    agreement: the image's center must lie within this share of the radius of the 3-D one.
    edge_share: edges across a side must reach this share of the profile's strongest edge.
    """

    roi_margin: Annotated[float, Range(0.0, 10.0)] = 0.6
    canny_high: Annotated[float, Range(1.0, 1000.0)] = 80.0
    circle_votes: Annotated[float, Range(0.01, 1.0)] = 0.3
    agreement: Annotated[float, Range(0.0, 10.0)] = 0.25
    edge_share: Annotated[float, Range(0.0, 1.0)] = 0.3


def refine_with_image(estimate: PelletEstimate, patch_points_world: np.ndarray, image: np.ndarray,
                      intrinsics: CameraIntrinsics, T_world_camera: np.ndarray,
                      pellet: PelletGeometry = PelletGeometry(),
                      config: ImageRefineConfig = ImageRefineConfig()) -> list[PelletEstimate]:
    """Algorithm 2: the patch's image region refines, verifies or splits its estimate.

    The patch projected into the image masks a ROI; its histogram is equalised (a black
    pellet's few grey levels spread over the full range, whatever the lighting). A top's
    circle (HoughCircles, radius from the known one at the patch's depth) gives its center,
    back-projected onto the top's plane; a side's two edges across the projected axis, one
    pellet length apart, give the center halfway between them on the axis. A merged patch
    splits into the pellets the image shows. Where the image agrees, the estimate becomes
    qualified and more confident; where it finds nothing, the 3-D estimate stays as it was.

    Args:
        estimate: the patch's 3-D estimate.
        patch_points_world: (M, 3) the patch's points, world frame.
        image: (H, W) grey or (H, W, 3) RGB uint8 image of the camera at ``T_world_camera``.
        intrinsics: the camera's model, the image's size.
        T_world_camera: (4, 4) camera pose.
        pellet: the known pellet.
        config: search parameters.

    Returns:
        The refined estimate, or one per pellet the image finds in a merged patch.
    """
    grey = image if image.ndim == 2 else cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)
    T_camera_world = invert(T_world_camera)
    points_camera = apply(T_camera_world, patch_points_world)
    points_camera = points_camera[points_camera[:, 2] > 0]
    if len(points_camera) < 3:
        return [estimate]
    depth = float(np.median(points_camera[:, 2]))
    radius_px = 0.5 * (intrinsics.fx + intrinsics.fy) * pellet.radius / depth
    pixels = intrinsics.project(points_camera)
    if estimate.surface == "cylindrical":
        # The side's edges lie past its visible points: the ROI covers the whole pellet length.
        reach = 0.5 * estimate.extent[0] + max(pellet.height_max - estimate.extent[0], 0.0) + 0.002
        ends = patch_points_world.mean(axis=0) + np.outer([-reach, reach], estimate.axis)
        pixels = np.vstack([pixels, intrinsics.project(apply(T_camera_world, ends))])
    roi = _equalised_roi(grey, pixels, int(np.ceil(config.roi_margin * radius_px)))
    if roi is None:
        return [estimate]
    window, origin, mask = roi
    camera = (intrinsics, T_world_camera, T_camera_world)
    if estimate.surface == "flat":
        found = _image_tops(estimate, window, origin, mask, radius_px, camera, pellet, config)
    else:
        found = _image_sides(estimate, patch_points_world, window, origin, camera, pellet, config)
    return found or [estimate]


def _equalised_roi(grey: np.ndarray, pixels: np.ndarray, margin: int):
    """Equalised ROI around the projected points, its (x0, y0) and the mask of the projection."""
    hull = cv2.convexHull(np.round(pixels).astype(np.int32))
    x, y, w, h = cv2.boundingRect(hull)
    x0, y0 = max(x - margin, 0), max(y - margin, 0)
    x1, y1 = min(x + w + margin, grey.shape[1]), min(y + h + margin, grey.shape[0])
    if x1 - x0 < 8 or y1 - y0 < 8:
        return None
    mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.fillConvexPoly(mask, hull - np.array([x0, y0], dtype=np.int32), 1)
    mask = cv2.dilate(mask, np.ones((2 * margin + 1, 2 * margin + 1), np.uint8)) if margin > 0 else mask
    window = cv2.equalizeHist(np.ascontiguousarray(grey[y0:y1, x0:x1]))
    return window, np.array([x0, y0], dtype=np.float64), mask.astype(bool)


def _ray_plane(pixel: np.ndarray, point: np.ndarray, normal: np.ndarray, camera) -> np.ndarray | None:
    """World point where the ray through ``pixel`` meets the plane (point, normal)."""
    intrinsics, T_world_camera, _ = camera
    direction = T_world_camera[:3, :3] @ intrinsics.normalized_rays(pixel[None])[0]
    origin = T_world_camera[:3, 3]
    denominator = direction @ normal
    if abs(denominator) < 1e-9:
        return None
    return origin + ((point - origin) @ normal / denominator) * direction


def _image_tops(estimate: PelletEstimate, window: np.ndarray, origin: np.ndarray, mask: np.ndarray,
                radius_px: float, camera, pellet: PelletGeometry, config: ImageRefineConfig) -> list[PelletEstimate]:
    """Circles on a flat top: the one that agrees with the 3-D center, or those of a merged patch."""
    intrinsics, _, T_camera_world = camera
    normal = estimate.axis
    view = apply(T_camera_world, estimate.surface_point)
    # A tilted top images as an ellipse: its short half-axis is the radius times the cosine.
    tilt = abs((T_camera_world[:3, :3] @ normal) @ (view / np.linalg.norm(view)))
    scale = radius_px / pellet.radius
    min_radius = max(int(np.floor(scale * (pellet.radius - pellet.radius_tolerance) * tilt)) - 1, 3)
    max_radius = int(np.ceil(scale * (pellet.radius + pellet.radius_tolerance))) + 1
    blurred = cv2.GaussianBlur(window, (0, 0), max(1.0, radius_px / 12.0))
    circles = cv2.HoughCircles(blurred, cv2.HOUGH_GRADIENT, dp=1, minDist=1.5 * min_radius,
                               param1=config.canny_high,
                               param2=max(8.0, config.circle_votes * 2 * np.pi * min_radius),
                               minRadius=min_radius, maxRadius=max_radius)
    if circles is None:
        return []
    top_center = estimate.center + 0.5 * pellet.height_mid * normal
    tops: list[np.ndarray] = []
    for u, v, _ in circles[0]:  # strongest first
        if not mask[min(int(v), mask.shape[0] - 1), min(int(u), mask.shape[1] - 1)]:
            continue
        center = _ray_plane(np.array([u, v]) + origin, estimate.surface_point, normal, camera)
        if center is not None and all(np.linalg.norm(center - other) > 1.6 * pellet.radius for other in tops):
            tops.append(center)
    if estimate.status == "merged":
        if len(tops) < 2:
            return []
        count = min(len(tops), max(2, int(round(estimate.extent[0] / (2 * pellet.radius)))))
        return [_from_image(estimate, top - 0.5 * pellet.height_mid * normal, top, np.full(2, 2 * pellet.radius),
                            estimate.num_points // count) for top in tops[:count]]
    agreeing = [top for top in tops if np.linalg.norm(top - top_center) < config.agreement * pellet.radius]
    if not agreeing:
        return []
    return [_from_image(estimate, agreeing[0] - 0.5 * pellet.height_mid * normal, estimate.surface_point,
                        estimate.extent, estimate.num_points)]


def _image_sides(estimate: PelletEstimate, patch_points_world: np.ndarray, window: np.ndarray, origin: np.ndarray,
                 camera, pellet: PelletGeometry, config: ImageRefineConfig) -> list[PelletEstimate]:
    """Edges across a side: pairs one pellet length apart that cover the visible part."""
    intrinsics, _, T_camera_world = camera
    axis, approach = estimate.axis, estimate.approach_normal
    chord = np.cross(axis, approach)
    # Along the top line of the side (surface point + t axis), in steps of 0.25 mm.
    visible = (patch_points_world - estimate.surface_point) @ axis
    # Every pellet holding the visible part has its ends inside this range (a merged patch: its own).
    reach = pellet.height_max + 0.002
    t = np.arange(min(visible.max() - reach, visible.min() - 0.002), max(visible.min() + reach, visible.max() + 0.002),
                  0.00025)
    if len(t) < 8:
        return []
    s = np.linspace(-0.4, 0.4, 7) * pellet.radius
    world = estimate.surface_point + t[:, None, None] * axis + s[None, :, None] * chord
    pixels = intrinsics.project(apply(T_camera_world, world.reshape(-1, 3))) - origin
    samples = cv2.remap(window.astype(np.float32), pixels[:, 0].reshape(len(t), len(s)).astype(np.float32),
                        pixels[:, 1].reshape(len(t), len(s)).astype(np.float32), cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan)
    profile = np.nanmean(samples, axis=1)
    if np.isnan(profile).any():
        return []
    strength = np.abs(np.gradient(gaussian_filter1d(profile, 2.0)))
    peaks = np.flatnonzero((strength[1:-1] >= strength[:-2]) & (strength[1:-1] > strength[2:])
                           & (strength[1:-1] > config.edge_share * strength.max())) + 1
    low, high = pellet.height_min - 0.001, pellet.height_max + 0.001
    margin = 0.001
    pairs = [(strength[i] + strength[j], t[i], t[j]) for i in peaks for j in peaks
             if low <= t[j] - t[i] <= high]
    pairs.sort(reverse=True)
    if estimate.status != "merged":
        center_t = (estimate.center - estimate.surface_point) @ axis
        pairs = [p for p in pairs if p[1] <= visible.min() + margin and p[2] >= visible.max() - margin
                 and abs(0.5 * (p[1] + p[2]) - center_t) < config.agreement * pellet.radius]
        if not pairs:
            return []
        pairs = pairs[:1]
    chosen: list[tuple[float, float, float]] = []
    for pair in pairs:  # strongest first, pellets do not overlap
        if all(pair[2] <= other[1] + margin or pair[1] >= other[2] - margin for other in chosen):
            chosen.append(pair)
    if estimate.status == "merged" and len(chosen) < 2:
        return []
    on_axis = estimate.center - ((estimate.center - estimate.surface_point) @ axis) * axis
    # A merged patch's pellets get their own pick points; a single one keeps its visible centroid.
    split = estimate.status == "merged"
    return [_from_image(estimate, on_axis + 0.5 * (t0 + t1) * axis,
                        estimate.surface_point + (0.5 * (t0 + t1) * axis if split else 0.0),
                        np.array([t1 - t0, estimate.extent[1]]), estimate.num_points // len(chosen))
            for _, t0, t1 in chosen]


def _from_image(estimate: PelletEstimate, center: np.ndarray, surface_point: np.ndarray, extent: np.ndarray,
                num_points: int) -> PelletEstimate:
    """The estimate with the image's center: qualified, and halfway to certainty."""
    return dataclasses.replace(estimate, center=center, surface_point=surface_point, extent=extent,
                               num_points=num_points, status="qualified",
                               confidence=1.0 - 0.5 * (1.0 - estimate.confidence))
