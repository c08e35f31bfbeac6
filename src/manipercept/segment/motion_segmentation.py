"""Rigid bodies moving differently, from 2D-3D correspondences of two frames (seed 001, Sec. 2.1).

Input: 3-D points of frame k-1 in the camera frame and their pixels in frame k. Every rigid
body (the static background, the turning workpiece, the tool) maps its points by its own
``T_curr_prev``. Following the paper:

1. pose hypotheses from minimal samples: P3P on 3 correspondences (Grunert's, numba: up to
   four poses), a fourth picks one; the paper's "at least four 2D-3D point pairs";
2. each hypothesis as its se(3) log coordinates xi = (rho, phi), distances Euclidean in xi
   with rotation and translation each divided by its scale (Eq. 5, weighted);
3. density-peak clustering (Rodriguez and Laio 2014, the paper's [31]): density rho_i with a
   Gaussian kernel of cut-off d_c, distance delta_i to the nearest denser hypothesis; centres
   are the hypotheses standing out in both (the decision graph's upper right corner); each
   region Omega_l is its centre's neighbourhood;
4. noise regions removed by their ordered counts (ORK's idea): regions sorted by the number of
   hypotheses eta_l; one with fewer than ``noise_share`` of the largest is noise;
5. Algorithm 1 per region: the correspondences behind its hypotheses are taken out (G), sampled
   again, clustered again; a region with one significant centre is a body, one with more is
   rejected. The body's pose is RANSAC PnP on the region's correspondences, refined
   (``cv2.solvePnPRefineLM``) on the correspondences it explains, and every correspondence
   is labelled by its smallest reprojection residual.

Choices the paper leaves open, and why (numbers: ``bench turntable`` and the tests, synthetic
2000 workpiece + 500 tool points, 25 % of the matches wrong; ``docs/turntable-occlusion.md``):

- First-stage samples are local: a random point and the 3 nearest to it in 3-D of
  ``sample_candidates`` random others (about its 3 N / 16 nearest neighbours). Uniform
  samples of 4 find a body with a share s of the matches with probability s^4: the tool (375
  good of 2500 matches, s = 0.15) once in 2000 samples. Neighbours in 3-D keep a sample on one
  body except at its border (the tool is in front of the workpiece: neighbours in the image
  are not). Narrower neighbourhoods (64 candidates, or a k-d tree's 24 nearest) give
  samples a few mm wide, whose P3P poses scatter by 10-15 degrees. The second stage samples
  uniformly within the region's correspondences, which are mostly one body: wide samples,
  accurate poses.
- se(3) coordinates are taken at the points' centroid (``T_center_prev T T_prev_center``):
  at the camera's origin a P3P rotation error of 1 degree moves the translation by 9 mm
  through the 0.5 m lever arm and the bodies' clusters overlap.
- A hypothesis whose own fourth point reprojects farther than ``sample_check_px`` is dropped
  (a sample holding an outlier match or two bodies), before clustering: with 25 % outliers
  about a quarter of the samples are kept.
- A body's pose is RANSAC PnP (``support_ransac_iterations``) on its region's
  correspondences, not a plain fit: a few points of a neighbouring body among them pull a
  least-squares pose to one between the two bodies that fits both within 2 px.
- A region with two significant centres in Algorithm 1 is rejected by the paper; here each
  centre's region goes through Algorithm 1 once more (``region_splits`` = 1): a tool next to
  a static fixture share a first-stage region, and rejecting it loses both.
- d_c is the ``density_quantile`` of all pairwise distances (Rodriguez and Laio's 1-2 % rule);
  a centre has ``delta >= center_delta * d_c`` and ``rho >= center_density * max(rho)``.
- A correspondence within ``inlier_px`` of two bodies' poses (a point near the workpiece's
  axis moves less than the noise) takes the body of its nearest unambiguous neighbours in
  3-D, not the smaller residual.
- Two accepted regions can be one body (its hypotheses split into two peaks): a body must
  explain ``min_body_points`` correspondences that no larger body explains. (A share of
  inliers claimed by a larger body does not tell: up to half of the static body's inliers
  are workpiece points near its axis.)

Bodies are ordered by inlier count (the paper's O_1 is the body with most correspondences).
Fewer than ``min_body_points`` correspondences give no bodies and a ``reason``, not an error.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated

import cv2
import numba
import numpy as np
from scipy.spatial import cKDTree

from manipercept.core.config import SEED, ConfigRule, Range, require_order
from manipercept.core.se3 import make_T
from manipercept.core.timing import StageTimer
from manipercept.errors import InputError

SAMPLE_SIZE = 4  # P3P: three points and one to choose among its solutions
NOISE = -1  # label of a correspondence no body explains


@dataclass(frozen=True)
class MotionSegmentationConfig:
    """Attributes:
    hypotheses: first-stage minimal samples (pose hypotheses before the check).
    sample_size: correspondences per hypothesis: P3P on three, the fourth picks among its
        solutions, all must fit (``sample_check_px``).
    sample_candidates: a first-stage sample is a random point and ``sample_size - 1`` of the
        ``sample_pool`` nearest to it in 3-D among this many other random points (fewer:
        wider samples).
    sample_pool: see ``sample_candidates``.
    sample_check_px: a hypothesis that reprojects one of its own points farther than this
        (pixels) is dropped.
    rotation_scale_rad: rotation difference (radians) that counts as one unit of distance.
    translation_scale_m: translation difference (metres, of se(3)'s rho) that counts as one.
    density_quantile: d_c is this quantile of all pairwise hypothesis distances.
    center_delta: a centre is at least this many d_c from any denser hypothesis.
    center_density: a centre's density is at least this share of the highest.
    region_radius: a region is its centre's cluster members within this many d_c of it.
    noise_share: a region with fewer hypotheses than this share of the largest is noise.
    min_region_hypotheses: a region needs at least this many hypotheses.
    second_stage_hypotheses: uniform samples per region in Algorithm 1.
    second_center_share: in Algorithm 1, a second centre whose region holds this share of the
        largest region's hypotheses makes the region two bodies (rejected).
    region_splits: a region with several centres in Algorithm 1 is rejected (0, the paper) or
        each centre's region goes through Algorithm 1 again, this many levels deep.
    support_ransac_iterations: RANSAC iterations of a body's pose on its region's correspondences.
    inlier_px: a correspondence belongs to a body whose pose reprojects it within this (px).
    ambiguous_neighbors: a correspondence that several bodies' poses explain goes to the body of
        most of its this many nearest (3-D) correspondences that one body alone explains.
    min_body_points: a body explains at least this many correspondences; fewer in all give
        no bodies (``reason`` says so).
    refine_rounds: inlier selection + ``solvePnPRefineLM`` rounds of a body's final pose.
    resegment_points: a tracked body with fewer points than this asks for a new segmentation
        (:func:`needs_resegmentation`).
    seed: default seed of the sampling when the caller passes no generator.
    """

    hypotheses: Annotated[int, Range(8, 100_000)] = 1000
    sample_size: Annotated[int, Range(4, 64)] = 4
    sample_candidates: Annotated[int, Range(4, 10_000)] = 16
    sample_pool: Annotated[int, Range(3, 10_000)] = 3
    sample_check_px: Annotated[float, Range(0.0, 1e4)] = 3.0
    rotation_scale_rad: Annotated[float, Range(1e-6, 10.0)] = 0.01
    translation_scale_m: Annotated[float, Range(1e-7, 10.0)] = 0.003
    density_quantile: Annotated[float, Range(1e-4, 0.5)] = 0.02
    center_delta: Annotated[float, Range(0.0, 1e4)] = 1.5
    center_density: Annotated[float, Range(0.0, 1.0)] = 0.05
    region_radius: Annotated[float, Range(0.0, 1e4)] = 3.0
    noise_share: Annotated[float, Range(0.0, 1.0)] = 0.05
    min_region_hypotheses: Annotated[int, Range(1, 100_000)] = 6
    second_stage_hypotheses: Annotated[int, Range(8, 100_000)] = 80
    second_center_share: Annotated[float, Range(0.0, 1.0)] = 0.3
    region_splits: Annotated[int, Range(0, 4)] = 1
    support_ransac_iterations: Annotated[int, Range(1, 100_000)] = 100
    inlier_px: Annotated[float, Range(0.0, 1e4)] = 2.0
    ambiguous_neighbors: Annotated[int, Range(1, 1000)] = 8
    min_body_points: Annotated[int, Range(SAMPLE_SIZE, 10**8)] = 20
    refine_rounds: Annotated[int, Range(1, 20)] = 2
    resegment_points: Annotated[int, Range(0, 10**8)] = 100
    seed: Annotated[int, SEED] = 0

    def __post_init__(self) -> None:
        require_order(self, ("sample_pool", "sample_candidates"), ("sample_size", "min_body_points"))
        if self.sample_pool < self.sample_size - 1:
            raise ConfigRule(("sample_pool", "sample_size"), "sample_pool must hold sample_size - 1 points")


@dataclass(frozen=True)
class MovingBody:
    """One rigid motion found between frames k-1 and k.

    Attributes:
        T_curr_prev: (4, 4) maps the body's points of frame k-1 (camera frame) to frame k.
        center_xi: (6,) se(3) log (rho, phi) of the density peak the body came from (Algorithm
            1's centre), of the motion seen from the correspondences' centroid:
            ``T_center_prev @ T_curr_prev @ T_prev_center``.
        num_inliers: correspondences labelled as this body.
        rms_px: reprojection RMS of those correspondences.
    """

    T_curr_prev: np.ndarray
    center_xi: np.ndarray
    num_inliers: int
    rms_px: float


@dataclass(frozen=True)
class MotionSegmentation:
    """The bodies of a pair of frames and the body of every correspondence.

    Attributes:
        labels: (N,) int, index into ``bodies``, or -1 (no body explains it: an outlier match).
        bodies: the bodies, most correspondences first.
        timings_ms: milliseconds per step (hypotheses, clustering, regions, refine, total).
        regions_tested: regions after noise removal that went through Algorithm 1.
        regions_rejected: of those, rejected (more than one centre, or too few inliers).
        reason: why there are no bodies when there are none, else None.
    """

    labels: np.ndarray
    bodies: tuple[MovingBody, ...]
    timings_ms: dict[str, float] = field(default_factory=dict)
    regions_tested: int = 0
    regions_rejected: int = 0
    reason: str | None = None


def segment_motions(points_prev: np.ndarray, pixels_curr: np.ndarray, K: np.ndarray,
                    config: MotionSegmentationConfig = MotionSegmentationConfig(),
                    rng: np.random.Generator | None = None) -> MotionSegmentation:
    """Splits 2D-3D correspondences into rigid bodies (Sec. 2.1, Algorithm 1).

    Args:
        points_prev: (N, 3) points of frame k-1 in its camera frame (metres, z > 0).
        pixels_curr: (N, 2) their pixels (u, v) in frame k (undistorted).
        K: (3, 3) camera matrix of frame k.
        config: sampling, clustering and inlier parameters.
        rng: the sampling's generator; ``default_rng(config.seed)`` when None.

    Returns:
        The bodies and the label of each correspondence.

    Raises:
        InputError: shapes do not match, values are not finite, or a point is not in front
            of the camera.
    """
    points, pixels, K = _checked(points_prev, pixels_curr, K)
    rng = np.random.default_rng(config.seed) if rng is None else rng
    count = len(points)
    if count < config.min_body_points:
        return MotionSegmentation(np.full(count, NOISE), (), {}, reason=f"{count} correspondences, fewer than "
                                                                        f"min_body_points={config.min_body_points}")
    timer = StageTimer()
    with timer.stage("total"):
        with timer.stage("hypotheses"):
            T_prev_center = make_T(t=points.mean(axis=0))
            samples = _local_samples(points, config, rng)
            xi, samples = _hypotheses(points, pixels, K, samples, T_prev_center, config.sample_check_px)
        with timer.stage("clustering"):
            regions = _regions(xi, config) if len(xi) >= config.min_region_hypotheses else []
        with timer.stage("regions"):
            candidates, rejected = [], 0
            for members in regions:  # Algorithm 1 on each region, largest first
                found = _region_bodies(points, pixels, K, np.unique(samples[members]), T_prev_center, config, rng,
                                       config.region_splits)
                candidates += found
                rejected += not found
        with timer.stage("refine"):
            labels, bodies = _label(points, pixels, K, candidates, config)
    timings = {name: values[0] for name, values in timer.samples_ms.items()}
    return MotionSegmentation(labels, bodies, timings, len(regions), rejected,
                              None if bodies else "no region passed Algorithm 1")


def needs_resegmentation(tracked_points: list[int],
                         config: MotionSegmentationConfig = MotionSegmentationConfig()) -> bool:
    """The paper's trigger (Sec. 3.2): segment again when a tracked body keeps too few points.

    Args:
        tracked_points: points still tracked on each body (an empty list: nothing tracked yet).
    """
    return not tracked_points or min(tracked_points) < config.resegment_points


def se3_log(rvecs: np.ndarray, tvecs: np.ndarray) -> np.ndarray:
    """(H, 6) se(3) coordinates (rho, phi) of poses given as Rodrigues vectors and translations.

    phi is the rotation vector; rho = V(phi)^-1 t with V the left Jacobian of SO(3).
    """
    phi = rvecs.reshape(-1, 3)
    t = tvecs.reshape(-1, 3)
    theta = np.linalg.norm(phi, axis=1)
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    # V^-1 = I - Phi/2 + c Phi^2, c = (1 - theta sin / (2 (1 - cos))) / theta^2 (1/12 near 0).
    c = np.where(small, 1.0 / 12.0,
                 (1.0 - safe * np.sin(safe) / (2.0 * (1.0 - np.cos(safe)) + small)) / safe**2)
    cross = np.cross(phi, t)
    rho = t - 0.5 * cross + c[:, None] * np.cross(phi, cross)
    return np.hstack([rho, phi])


def _checked(points_prev, pixels_curr, K) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    points = np.asarray(points_prev, dtype=np.float64)
    pixels = np.asarray(pixels_curr, dtype=np.float64)
    K = np.asarray(K, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise InputError("points_prev", f"expected (N, 3) points, got shape {points.shape}")
    if pixels.shape != (len(points), 2):
        raise InputError("pixels_curr", f"expected ({len(points)}, 2) pixels, got shape {pixels.shape}")
    if K.shape != (3, 3):
        raise InputError("K", f"expected a 3x3 camera matrix, got shape {K.shape}")
    if not (np.isfinite(points).all() and np.isfinite(pixels).all() and np.isfinite(K).all()):
        raise InputError("correspondences", "points, pixels and K must be finite")
    if (points[:, 2] <= 0).any():
        raise InputError("points_prev", f"{int((points[:, 2] <= 0).sum())} points not in front of the camera")
    return points, pixels, K


def _local_samples(points: np.ndarray, config: MotionSegmentationConfig, rng: np.random.Generator) -> np.ndarray:
    """(H, n) indices: a random point and n-1 random ones of the ``sample_pool`` nearest to it
    among ``sample_candidates`` random others.

    The m nearest of C random points are about the point's m N / C nearest neighbours: a
    neighbourhood of a fixed share of the points, with no k-d tree.
    """
    first = rng.integers(0, len(points), config.hypotheses)
    candidates = rng.integers(0, len(points), (config.hypotheses, config.sample_candidates))
    distance = np.linalg.norm(points[candidates] - points[first, None], axis=2)
    distance[candidates == first[:, None]] = np.inf
    pool = np.argpartition(distance, config.sample_pool - 1, axis=1)[:, :config.sample_pool]
    picks = np.take_along_axis(pool, rng.random(pool.shape).argsort(axis=1)[:, :config.sample_size - 1], axis=1)
    samples = np.column_stack([first, np.take_along_axis(candidates, picks, axis=1)])
    ordered = np.sort(samples, axis=1)
    return samples[(ordered[:, 1:] != ordered[:, :-1]).all(axis=1)]  # a candidate drawn twice: left out


def _uniform_samples(indices: np.ndarray, count: int, size: int, rng: np.random.Generator) -> np.ndarray:
    """(count, size) distinct indices drawn from ``indices``."""
    picks = rng.random((count, len(indices))).argsort(axis=1)[:, :size]
    return indices[picks]


def _hypotheses(points: np.ndarray, pixels: np.ndarray, K: np.ndarray, samples: np.ndarray,
                T_prev_center: np.ndarray, check_px: float) -> tuple[np.ndarray, np.ndarray]:
    """P3P pose of each sample as se(3) coordinates (H', 6) about the centre, the samples kept.

    Coordinates are of ``T_center_prev @ T_curr_prev @ T_prev_center``: the log map taken at
    the points' centroid, where an error in rotation does not turn into metres of translation
    through the 0.5 m lever arm to the camera.
    """
    rays = np.column_stack([pixels, np.ones(len(pixels))]) @ np.linalg.inv(K).T
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    rotations, tvecs, fourth_error = p3p_batch(points, rays, np.ascontiguousarray(samples, dtype=np.int64))
    kept = np.isfinite(fourth_error)
    rotations, tvecs, samples = rotations[kept], tvecs[kept], samples[kept]
    # Every sample point must fit its own pose: the fourth only chose among P3P's solutions.
    camera = np.einsum("hij,hnj->hni", rotations, points[samples]) + tvecs[:, None]
    projected = camera @ K.T
    with np.errstate(divide="ignore", invalid="ignore"):
        error = np.linalg.norm(projected[..., :2] / projected[..., 2:] - pixels[samples], axis=2)
    consistent = (error.max(axis=1) <= check_px) & (camera[..., 2] > 0).all(axis=1)
    c = T_prev_center[:3, 3]
    # T_center_prev T T_prev_center = (R, R c + t - c)
    shifted = np.einsum("hij,j->hi", rotations, c) + tvecs - c
    return se3_log(_rotation_vectors(rotations[consistent]), shifted[consistent]), samples[consistent]


def _rotation_vectors(rotations: np.ndarray) -> np.ndarray:
    """(H, 3) axis-angle vectors of rotations (H, 3, 3) below pi (frame-to-frame motions)."""
    cos = np.clip((np.trace(rotations, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    theta = np.arccos(cos)
    skew = np.stack([rotations[:, 2, 1] - rotations[:, 1, 2], rotations[:, 0, 2] - rotations[:, 2, 0],
                     rotations[:, 1, 0] - rotations[:, 0, 1]], axis=1)
    sin = np.sin(theta)
    scale = np.where(sin > 1e-9, theta / (2.0 * np.where(sin > 1e-9, sin, 1.0)), 0.5)
    return skew * scale[:, None]


@numba.njit(cache=True)
def _triangle_frame(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Orthonormal columns of the triangle a, b, c: along ab, in its plane, its normal."""
    along = (b - a) / np.sqrt(np.sum((b - a) ** 2))
    across = (c - a) - np.dot(c - a, along) * along
    across = across / np.sqrt(np.sum(across**2))
    frame = np.empty((3, 3))
    frame[:, 0] = along
    frame[:, 1] = across
    frame[:, 2] = np.cross(along, across)
    return frame


@numba.njit(cache=True)
def _quartic_real_roots(a4: float, a3: float, a2: float, a1: float, a0: float) -> np.ndarray:
    """Real roots of a4 x^4 + a3 x^3 + a2 x^2 + a1 x + a0 (Ferrari), Newton-polished.

    LAPACK's eigenvalues of the companion matrix (``np.roots``) cost more than all the rest.
    """
    b, c, d, e = a3 / a4, a2 / a4, a1 / a4, a0 / a4
    # Depressed quartic y^4 + p y^2 + q y + r, x = y - b/4.
    p = c - 3 * b * b / 8
    q = d - b * c / 2 + b**3 / 8
    r = e - b * d / 4 + b * b * c / 16 - 3 * b**4 / 256
    roots = np.empty(4)
    count = 0
    # Largest root m of the resolvent m^3 + p m^2 + (p^2/4 - r) m - q^2/8: Newton from above
    # Cauchy's bound, where the cubic is increasing and convex, converges to it monotonically.
    k1, k0 = p * p / 4 - r, -q * q / 8
    m = 1.0 + max(abs(p), max(abs(k1), abs(k0)))
    for _ in range(60):
        slope = (3 * m + 2 * p) * m + k1
        if slope == 0:
            break
        step = (((m + p) * m + k1) * m + k0) / slope
        m -= step
        if abs(step) <= 1e-15 * max(1.0, abs(m)):
            break
    if m > 1e-14:  # (y^2 + p/2 + m)^2 = (sqrt(2m) y - q / (2 sqrt(2m)))^2: two quadratics
        root2m = np.sqrt(2 * m)
        for sign in (1.0, -1.0):
            linear = -sign * root2m
            constant = p / 2 + m + sign * q / (2 * root2m)
            discriminant = linear * linear - 4 * constant
            if discriminant >= 0:
                for half in (np.sqrt(discriminant) / 2, -np.sqrt(discriminant) / 2):
                    roots[count] = -linear / 2 + half - b / 4
                    count += 1
    else:  # q = 0: biquadratic in y
        discriminant = p * p - 4 * r
        if discriminant >= 0:
            for z in ((-p + np.sqrt(discriminant)) / 2, (-p - np.sqrt(discriminant)) / 2):
                if z >= 0:
                    for y in (np.sqrt(z), -np.sqrt(z)):
                        roots[count] = y - b / 4
                        count += 1
    for index in range(count):
        x = roots[index]
        for _ in range(2):
            slope = ((4 * a4 * x + 3 * a3) * x + 2 * a2) * x + a1
            if slope != 0:
                x -= ((((a4 * x + a3) * x + a2) * x + a1) * x + a0) / slope
        roots[index] = x
    return roots[:count]


@numba.njit(cache=True)
def p3p_batch(points: np.ndarray, rays: np.ndarray, samples: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Grunert's P3P on each sample's first three correspondences (Haralick et al. 1994).

    Of its up to four solutions, the one that puts the sample's fourth point closest to its
    measured ray is kept. About 5x faster than a loop of ``cv2.solvePnP(SOLVEPNP_AP3P)``,
    whose per-call overhead dominates on 4 points.

    Args:
        points: (N, 3) points of frame k-1.
        rays: (N, 3) unit bearing vectors of their pixels in frame k.
        samples: (H, >= 4) int64 indices.

    Returns:
        R (H, 3, 3) and t (H, 3) of each T_curr_prev, and (H,) 1 - cos of the angle between
        the fourth point and its ray (inf: no solution).
    """
    count = samples.shape[0]
    rotations = np.zeros((count, 3, 3))
    translations = np.zeros((count, 3))
    fourth_error = np.full(count, np.inf)
    for h in range(count):
        P1, P2, P3, P4 = points[samples[h, 0]], points[samples[h, 1]], points[samples[h, 2]], points[samples[h, 3]]
        j1, j2, j3, j4 = rays[samples[h, 0]], rays[samples[h, 1]], rays[samples[h, 2]], rays[samples[h, 3]]
        a2, b2, c2 = np.sum((P2 - P3) ** 2), np.sum((P1 - P3) ** 2), np.sum((P1 - P2) ** 2)
        if b2 < 1e-18:
            continue
        cos_a, cos_b, cos_g = np.dot(j2, j3), np.dot(j1, j3), np.dot(j1, j2)
        amc, apc = (a2 - c2) / b2, (a2 + c2) / b2
        # Grunert's quartic in v = s3 / s1 (distances along the rays: s2 = u s1, s3 = v s1).
        a4 = (amc - 1) ** 2 - 4 * c2 / b2 * cos_a**2
        a3 = 4 * (amc * (1 - amc) * cos_b - (1 - apc) * cos_a * cos_g + 2 * c2 / b2 * cos_a**2 * cos_b)
        a2_ = 2 * (amc**2 - 1 + 2 * amc**2 * cos_b**2 + 2 * (b2 - c2) / b2 * cos_a**2
                   - 4 * apc * cos_a * cos_b * cos_g + 2 * (b2 - a2) / b2 * cos_g**2)
        a1 = 4 * (-amc * (1 + amc) * cos_b + 2 * a2 / b2 * cos_g**2 * cos_b - (1 - apc) * cos_a * cos_g)
        a0 = (1 + amc) ** 2 - 4 * a2 / b2 * cos_g**2
        if abs(a4) < 1e-15:
            continue
        for v in _quartic_real_roots(a4, a3, a2_, a1, a0):
            denominator = 2 * (cos_g - v * cos_a)
            scale = 1 + v * v - 2 * v * cos_b
            if abs(denominator) < 1e-15 or scale <= 0 or v <= 0:
                continue
            u = ((amc - 1) * v * v - 2 * amc * cos_b * v + 1 + amc) / denominator
            if u <= 0:
                continue
            s1 = np.sqrt(b2 / scale)
            Q1, Q2, Q3 = s1 * j1, u * s1 * j2, v * s1 * j3
            # The camera-frame triangle is congruent to the world one: their frames give R.
            R = _triangle_frame(Q1, Q2, Q3) @ _triangle_frame(P1, P2, P3).T
            t = Q1 - R @ P1
            fourth = R @ P4 + t
            if fourth[2] <= 0:
                continue
            error = 1.0 - np.dot(fourth, j4) / np.sqrt(np.sum(fourth**2))
            if error < fourth_error[h]:
                fourth_error[h] = error
                rotations[h] = R
                translations[h] = t
    return rotations, translations, fourth_error


def _scaled(xi: np.ndarray, config: MotionSegmentationConfig) -> np.ndarray:
    return np.hstack([xi[:, :3] / config.translation_scale_m, xi[:, 3:] / config.rotation_scale_rad])


def density_peaks(xi: np.ndarray, config: MotionSegmentationConfig) -> tuple[np.ndarray, list[np.ndarray]]:
    """Rodriguez-Laio clustering of hypotheses (H, 6) in the weighted se(3) metric.

    Returns:
        The centres' indices (densest first) and each centre's region: the indices of its
        cluster's members within ``region_radius * d_c`` of it.
    """
    scaled = _scaled(xi, config)
    distance = np.sqrt(((scaled[:, None, :] - scaled[None, :, :]) ** 2).sum(axis=2))
    count = len(xi)
    d_c = max(float(np.quantile(distance[np.triu_indices(count, 1)], config.density_quantile)), 1e-9)
    rho = np.exp(-((distance / d_c) ** 2)).sum(axis=1) - 1.0
    order = np.argsort(-rho, kind="stable")
    ordered = distance[np.ix_(order, order)]
    denser = np.where(np.tri(count, k=-1, dtype=bool), ordered, np.inf)  # row i: hypotheses denser than i
    nearest = denser.argmin(axis=1)
    delta = denser[np.arange(count), nearest]
    delta[0] = ordered[0].max()
    is_center = (delta >= config.center_delta * d_c) & (rho[order] >= config.center_density * rho[order[0]])
    is_center[0] = True
    # Each hypothesis joins the cluster of its nearest denser one: follow the chain to a
    # centre by pointer jumping (log of its length in vectorised steps).
    root = np.where(is_center, np.arange(count), nearest)
    while not np.array_equal(root, root[root]):
        root = root[root]
    centers = np.flatnonzero(is_center)
    cluster = np.searchsorted(centers, root)
    regions = [np.flatnonzero((cluster == label) & (ordered[center] <= config.region_radius * d_c))
               for label, center in enumerate(centers)]
    return order[centers], [order[members] for members in regions]


def _regions(xi: np.ndarray, config: MotionSegmentationConfig) -> list[np.ndarray]:
    """First-stage regions, largest first, without the noise regions (ordered counts)."""
    _, regions = density_peaks(xi, config)
    regions.sort(key=len, reverse=True)
    largest = len(regions[0])
    return [members for members in regions
            if len(members) >= max(config.noise_share * largest, config.min_region_hypotheses)]


def _region_bodies(points: np.ndarray, pixels: np.ndarray, K: np.ndarray, taken: np.ndarray,
                   T_prev_center: np.ndarray, config: MotionSegmentationConfig, rng: np.random.Generator,
                   splits_left: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Algorithm 1 on one region's correspondences: [(T_curr_prev, centre xi)] of its body.

    A region with more than one significant centre is rejected (the paper), or, while
    ``splits_left``, each of its centres' regions goes through Algorithm 1 in turn.
    """
    if len(taken) < config.min_body_points:
        return []
    samples = _uniform_samples(taken, config.second_stage_hypotheses, config.sample_size, rng)
    xi, samples = _hypotheses(points, pixels, K, samples, T_prev_center, config.sample_check_px)
    if len(xi) < config.min_region_hypotheses:
        return []
    centers, regions = density_peaks(xi, config)
    largest = max(len(members) for members in regions)
    significant = [(center, members) for center, members in zip(centers, regions)
                   if len(members) >= max(config.second_center_share * largest, config.min_region_hypotheses)]
    if not significant:
        return []
    if len(significant) > 1:
        if not splits_left:
            return []
        return [body for _, members in significant
                for body in _region_bodies(points, pixels, K, np.unique(samples[members]), T_prev_center, config,
                                           rng, splits_left - 1)]
    center, members = significant[0]
    support = np.unique(samples[members])
    # g of line 8, made robust: the support can still hold a few points of a neighbouring body.
    ok, rvec, tvec, _ = cv2.solvePnPRansac(points[support], pixels[support], K, None,
                                           iterationsCount=config.support_ransac_iterations,
                                           reprojectionError=config.inlier_px, flags=cv2.SOLVEPNP_AP3P)
    if not ok:
        return []
    T = _refine(points[support], pixels[support], K, make_T(cv2.Rodrigues(rvec)[0], tvec.ravel()), config)
    return [(T, xi[center])]


def _residuals(points: np.ndarray, pixels: np.ndarray, K: np.ndarray, T: np.ndarray) -> np.ndarray:
    camera = points @ T[:3, :3].T + T[:3, 3]
    projected = camera @ K.T
    with np.errstate(divide="ignore", invalid="ignore"):
        error = np.linalg.norm(projected[:, :2] / projected[:, 2:] - pixels, axis=1)
    return np.where(camera[:, 2] > 0, error, np.inf)


def _refine(points: np.ndarray, pixels: np.ndarray, K: np.ndarray, T: np.ndarray,
            config: MotionSegmentationConfig) -> np.ndarray:
    """Inliers of T, then Levenberg-Marquardt on them, ``refine_rounds`` times."""
    for _ in range(config.refine_rounds):
        inliers = _residuals(points, pixels, K, T) <= config.inlier_px
        if inliers.sum() < SAMPLE_SIZE:
            break
        T = _refit(points[inliers], pixels[inliers], K, T)
    return T


def _refit(points: np.ndarray, pixels: np.ndarray, K: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Levenberg-Marquardt on the reprojection error of these correspondences, from T."""
    rvec, tvec = cv2.solvePnPRefineLM(points, pixels, K, None, cv2.Rodrigues(T[:3, :3])[0],
                                      T[:3, 3].reshape(3, 1).copy())
    return make_T(cv2.Rodrigues(rvec)[0], tvec.ravel())


def _label(points: np.ndarray, pixels: np.ndarray, K: np.ndarray, candidates: list[tuple[np.ndarray, np.ndarray]],
           config: MotionSegmentationConfig) -> tuple[np.ndarray, tuple[MovingBody, ...]]:
    """Final poses on all correspondences, duplicates dropped, each point to its best body."""
    refined = [(_refine(points, pixels, K, T, config), center) for T, center in candidates]
    residuals = [_residuals(points, pixels, K, T) for T, _ in refined]
    order = np.argsort([-(r <= config.inlier_px).sum() for r in residuals], kind="stable")
    claimed = np.zeros(len(points), dtype=bool)
    kept = []
    for index in order:
        inliers = residuals[index] <= config.inlier_px
        if (inliers & ~claimed).sum() < config.min_body_points:  # nothing a larger body does not explain
            continue
        claimed |= inliers
        kept.append(index)
    labels = np.full(len(points), NOISE)
    if not kept:
        return labels, ()
    stacked = np.stack([residuals[index] for index in kept])
    fits = stacked <= config.inlier_px
    labels = np.where(fits.any(axis=0), stacked.argmin(axis=0), NOISE)
    # A point that barely moves under two motions (near a turning body's axis) fits both: it
    # takes the body most of its nearest points that fit one body alone belong to.
    ambiguous = fits.sum(axis=0) > 1
    sure = fits.sum(axis=0) == 1
    if ambiguous.any() and sure.sum() >= config.ambiguous_neighbors:
        _, near = cKDTree(points[sure]).query(points[ambiguous], k=config.ambiguous_neighbors)
        votes = labels[sure][near.reshape(len(near), -1)]
        counts = np.stack([(votes == label).sum(axis=1) for label in range(len(kept))])
        labels[ambiguous] = counts.argmax(axis=0)
    bodies = []
    for label, index in enumerate(kept):  # the pose from the body's own points (line 8)
        mine = labels == label
        T = _refit(points[mine], pixels[mine], K, refined[index][0]) if mine.sum() >= SAMPLE_SIZE else refined[index][0]
        rms = float(np.sqrt(np.mean(_residuals(points[mine], pixels[mine], K, T) ** 2))) if mine.any() else 0.0
        bodies.append(MovingBody(T, refined[index][1], int(mine.sum()), rms))
    # most correspondences first: relabel
    by_size = np.argsort([-body.num_inliers for body in bodies], kind="stable")
    remap = np.full(len(bodies) + 1, NOISE)
    remap[by_size] = np.arange(len(bodies))
    labels = np.where(labels >= 0, remap[labels], NOISE)
    return labels, tuple(bodies[i] for i in by_size)
