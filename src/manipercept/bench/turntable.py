"""``bench turntable``: seed 001's motion segmentation against sequential RANSAC PnP, same matches.

Inputs: synthetic 2D-3D correspondences of the paper's sizes (Sec. 3.3: 2000 points on the
workpiece, 500 on the tool; the background removed, as in the paper), drawn before any timing by
:func:`synthetic_correspondences` (seeds 0-7): the workpiece turns about a tilted axis through
its centre, the tool slides between it and the camera, pixels carry noise and a share of the
matches is wrong. No rendering: the segmentation alone is measured (the scene and the stereo
front end are ``sim/scenarios`` and ``stereo/``).

Baseline: what a user would write with OpenCV: ``cv2.solvePnPRansac`` on all matches, its
inliers are a body, removed, repeat while a pose holds ``min_body_points`` inliers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from manipercept.bench.timing import time_interleaved
from manipercept.core.se3 import make_T, rotation_from_axis_angle

FRAMES = 8
BASELINE_MAX_BODIES = 6
FOCAL_PX = 1500.0
IMAGE_SIZE = (1920, 1200)


@dataclass(frozen=True)
class SyntheticPair:
    """Correspondences between frames k-1 and k with their truth.

    Attributes:
        points_prev: (N, 3) points of frame k-1, camera frame, with stereo noise.
        pixels_curr: (N, 2) their pixels in frame k (noisy; outliers anywhere in the objects' box).
        K: (3, 3) camera matrix.
        truth: (N,) body of each correspondence (0 workpiece, 1 tool, 2 background), -1 outlier.
        T_curr_prev: (B, 4, 4) true motion of each body.
    """

    points_prev: np.ndarray
    pixels_curr: np.ndarray
    K: np.ndarray
    truth: np.ndarray
    T_curr_prev: np.ndarray


def synthetic_correspondences(rng: np.random.Generator, workpiece_points: int = 2000, tool_points: int = 500,
                              background_points: int = 0, outlier_fraction: float = 0.25,
                              pixel_noise_px: float = 0.3, point_noise_m: float = 1e-4,
                              turn_deg: float = 5.0, tool_step_m: float = 0.01) -> SyntheticPair:
    """A turntable scene's matches: workpiece turning, tool sliding, background still.

    The workpiece is the surface of a 40 x 25 x 38 mm ellipsoid 0.5 m in front of the camera,
    turning ``turn_deg`` about an axis 20 degrees off the image's vertical through its centre;
    the tool a 20 mm x 80 mm cylinder 8 cm in front of it, moving ``tool_step_m`` sideways;
    the static body (``background_points``) a fixture below and beside it. Bodies with no
    points are left out (their labels renumber). ``outlier_fraction`` of all matches get a
    random pixel in the bodies' box.
    """
    K = np.array([[FOCAL_PX, 0, IMAGE_SIZE[0] / 2], [0, FOCAL_PX, IMAGE_SIZE[1] / 2], [0, 0, 1.0]])
    center = np.array([0.0, 0.0, 0.5])
    direction = rng.normal(size=(workpiece_points, 3))
    workpiece = center + direction / np.linalg.norm(direction, axis=1, keepdims=True) * [0.02, 0.0125, 0.019]
    angle = rng.uniform(0, 2 * np.pi, tool_points)
    tool = np.column_stack([0.01 * np.cos(angle), rng.uniform(-0.04, 0.04, tool_points),
                            0.01 * np.sin(angle)]) + [0.01, -0.005, 0.42]
    # The static body: a 60 x 30 x 60 mm fixture below and beside the workpiece, off the axis
    # (a point near the axis, or beside it along the view, hardly moves in the image).
    face = rng.integers(0, 3, background_points)
    block = rng.uniform(-1, 1, (background_points, 3))
    block[np.arange(background_points), face] = np.sign(block[np.arange(background_points), face])
    background = block * [0.03, 0.015, 0.03] + [0.08, 0.07, 0.46]
    R = rotation_from_axis_angle([np.sin(np.radians(20)), 1.0, 0.0], np.radians(turn_deg))
    motions = [make_T(R, center - R @ center), make_T(t=[tool_step_m, 0.3 * tool_step_m, 0.0]), np.eye(4)]
    clouds = [workpiece, tool, background]
    present = [index for index, cloud in enumerate(clouds) if len(cloud)]
    points = np.vstack([clouds[i] for i in present])
    truth = np.concatenate([np.full(len(clouds[i]), label) for label, i in enumerate(present)])
    moved = np.vstack([clouds[i] @ motions[i][:3, :3].T + motions[i][:3, 3] for i in present])
    projected = moved @ K.T
    pixels = projected[:, :2] / projected[:, 2:] + rng.normal(0, pixel_noise_px, (len(moved), 2))
    outliers = rng.random(len(points)) < outlier_fraction
    low, high = pixels.min(axis=0), pixels.max(axis=0)
    pixels[outliers] = rng.uniform(low, high, (int(outliers.sum()), 2))
    truth[outliers] = -1
    return SyntheticPair(points + rng.normal(0, point_noise_m, points.shape), pixels, K, truth,
                         np.stack([motions[i] for i in present]))


def sequential_ransac(points: np.ndarray, pixels: np.ndarray, K: np.ndarray, inlier_px: float,
                      min_body_points: int, seed: int = 0) -> np.ndarray:
    """The baseline: RANSAC PnP, its inliers a body, removed, repeat; (N,) labels, -1 none."""
    import cv2

    cv2.setRNGSeed(seed)
    labels = np.full(len(points), -1)
    left = np.arange(len(points))
    for body in range(BASELINE_MAX_BODIES):
        if len(left) < min_body_points:
            break
        ok, _, _, inliers = cv2.solvePnPRansac(points[left], pixels[left], K, None, iterationsCount=1000,
                                               reprojectionError=inlier_px, confidence=0.999,
                                               flags=cv2.SOLVEPNP_AP3P)
        if not ok or inliers is None or len(inliers) < min_body_points:
            break
        taken = inliers.ravel().astype(np.intp)
        labels[left[taken]] = body
        left = np.delete(left, taken)
    return labels


def bench_turntable(repeats: int) -> dict:
    """Segmentation of ``FRAMES`` correspondence sets, ours against sequential RANSAC PnP.

    Timed per call over all frames; ``frame_ms`` divides by the frame count. Accuracy of
    each side: mean of the per-body F1 (every true body, 0 when missed) and bodies found.
    """
    from manipercept.segment.motion_segmentation import MotionSegmentationConfig, segment_motions

    config = MotionSegmentationConfig()
    pairs = [synthetic_correspondences(np.random.default_rng(seed)) for seed in range(FRAMES)]

    def ours():
        return [segment_motions(p.points_prev, p.pixels_curr, p.K, config, np.random.default_rng(i))
                for i, p in enumerate(pairs)]

    def baseline():
        return [sequential_ransac(p.points_prev, p.pixels_curr, p.K, config.inlier_px, config.min_body_points)
                for p in pairs]

    result = time_interleaved(ours, baseline, repeats)
    result.update(_accuracy(pairs, [segmentation.labels for segmentation in ours()], baseline()))
    # Untimed: a third body, a static fixture of 800 points, on the same seeds.
    triples = [synthetic_correspondences(np.random.default_rng(seed), background_points=800) for seed in range(FRAMES)]
    result["three_bodies"] = _accuracy(
        triples, [segment_motions(p.points_prev, p.pixels_curr, p.K, config, np.random.default_rng(i)).labels
                  for i, p in enumerate(triples)],
        [sequential_ransac(p.points_prev, p.pixels_curr, p.K, config.inlier_px, config.min_body_points)
         for p in triples])
    result["frames"] = FRAMES
    result["ours_frame_ms"] = result["ours_ms"]["median"] / FRAMES
    result["baseline_frame_ms"] = result["baseline_ms"]["median"] / FRAMES
    result["what"] = (f"{FRAMES} frames of 2000+500 matches, 25 % outliers, 2 bodies "
                      f"(ours F1 {result['ours_f1_mean']:.3f}, RANSAC {result['baseline_f1_mean']:.3f})")
    return result


def _accuracy(pairs: list[SyntheticPair], ours: list[np.ndarray], baseline: list[np.ndarray]) -> dict:
    """Per side: mean and worst per-body F1 (a missed body scores 0), bodies found per frame."""
    from manipercept.eval.segmentation import body_f1

    result: dict = {}
    for side, labels in (("ours", ours), ("baseline", baseline)):
        scores = [body_f1(found, pair.truth)[0] for found, pair in zip(labels, pairs)]
        result[f"{side}_f1_mean"] = float(np.mean([f1.mean() for f1 in scores]))
        result[f"{side}_f1_min"] = float(np.min([f1.min() for f1 in scores]))
        result[f"{side}_bodies_found"] = [int(len(np.unique(found[found >= 0]))) for found in labels]
    return result
