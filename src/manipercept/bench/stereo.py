"""``bench stereo``: the conveyor cube's position at 2048 x 2048, ours against the paper's way.

(a) Position: our default ``dense`` locate (region SGBM + cube top face) against seed 003's
    Algorithm 1 run as a whole-image pipeline (KAZE/BRISK + FREAK/KAZE on the full frames,
    matches kept in the box), with each one's centroid error beside its time.
(b) Dense matching: ``dense.region_disparity`` (box rows, shifted search range, left-right
    pass included) against OpenCV's full-frame StereoSGBM with the same parameters and the
    same disparity range (minDisparity = the prior's smallest), which has no second pass.
(c) Real pairs (Middlebury 2001 Tsukuba and Venus, when ``../shared/realdata/middlebury_2001``
    lies beside the project; skipped with a note otherwise): ``dense.dense_disparity`` (what
    ``stereo disparity`` runs) against StereoSGBM as a user writes it, bad-2 beside time.
    Both get the RGB pair and return float32 pixels; both search the same range, 0..15
    (Tsukuba) and 0..31 (Venus): Middlebury's published ranges (0-15, 0-19) rounded up to
    the matcher's multiple of 16. The baseline is ``cv2.StereoSGBM_create(0, 16 or 32,
    blockSize=3, P1=8*3*3, P2=32*3*3, mode=STEREO_SGBM_MODE_SGBM_3WAY)`` (our block size and
    penalties, OpenCV's defaults otherwise: no uniqueness test, no speckle filter, no
    left-right check) on ``cvtColor(RGB2GRAY)`` images, fixed point / 16. bad-2: percent of
    ALL pixels with ground truth (Tsukuba: value > 0, which leaves out its 18-px border;
    Venus: every pixel) whose |d - d_true| > 2 px; an invalid pixel counts as wrong.

One thread, inputs rendered once before timing (``World(seed=0)``, the cube and the sensor
noise from ``default_rng(0)``), the two sides interleaved (``bench.timing``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from manipercept.bench.timing import time_interleaved

RESOLUTION = 2048
FOCAL_2048 = 2472.0
BASELINE = 0.0635
MIDDLEBURY = Path(__file__).resolve().parents[3] / ".." / "shared" / "realdata" / "middlebury_2001"


@dataclass(frozen=True)
class MiddleburyScene:
    """One Middlebury 2001 pair as its folder holds it (see the folder's SOURCE.txt)."""

    name: str
    left: str
    right: str
    truth: str
    truth_scale: float  # ground-truth disparity = value / scale; 0 = unknown
    max_disparity: int  # searched: 0 .. this, ours and the baseline


MIDDLEBURY_SCENES = (MiddleburyScene("tsukuba", "im3.png", "im4.png", "disp3.pgm", 16.0, 15),
                     MiddleburyScene("venus", "im2.png", "im6.png", "disp2.pgm", 8.0, 31))


def bench_stereo(repeats: int) -> dict:
    """Times (a) position estimation and (b) dense matching; see the module docstring."""
    import cv2

    from manipercept.stereo.dense import make_sgbm, region_disparity, round_up_16, to_grey
    from manipercept.stereo.features import feature_position_full_image
    from manipercept.stereo.locate import LocateConfig, locate

    cv2.setNumThreads(1)
    left, right, intrinsics, detection, truth = _cube_pair()
    config = LocateConfig()
    left_grey, right_grey = to_grey(left), to_grey(right)

    def ours_position():
        return locate(left, right, intrinsics, BASELINE, detection, "dense", config).position

    def paper_position():
        # The whole-image pipeline converts its own grey images too.
        return feature_position_full_image(to_grey(left), to_grey(right), intrinsics, BASELINE, detection.box,
                                           config.features).position

    position = time_interleaved(ours_position, paper_position, repeats)
    position["error_mm"] = {name: _error_mm(fn(), truth) for name, fn in (("ours", ours_position),
                                                                           ("baseline", paper_position))}
    position["what"] = "cube centroid: dense + top face vs Algorithm 1 on the whole image"

    near, far = config.depth_range_m
    disparity_range = (intrinsics.fx * BASELINE / far, intrinsics.fx * BASELINE / near)
    low = int(np.floor(disparity_range[0]))
    full_frame = make_sgbm(config.sgbm, low, round_up_16(disparity_range[1] + 1 - low))
    dense = time_interleaved(
        lambda: region_disparity(left_grey, right_grey, detection.box, disparity_range, config.sgbm),
        lambda: full_frame.compute(left_grey, right_grey), repeats)
    dense["what"] = (f"SGBM ({config.sgbm.mode}, block {config.sgbm.block_size}) of the cube's box vs the "
                     f"full {RESOLUTION}x{RESOLUTION} frame, disparities {disparity_range[0]:.0f}-"
                     f"{disparity_range[1]:.0f} px")
    results = {"position": position, "dense": dense, "resolution": RESOLUTION,
               "box_px": [int(v) for v in detection.box]}
    if MIDDLEBURY.is_dir():
        for scene in MIDDLEBURY_SCENES:
            results[f"middlebury_{scene.name}"] = bench_middlebury(MIDDLEBURY / scene.name, scene, repeats)
    else:
        results["middlebury"] = f"skipped: {MIDDLEBURY} not found"
        print(f"stereo: Middlebury part skipped, {MIDDLEBURY} not found")
    return results


def bench_middlebury(folder: Path, scene: MiddleburyScene, repeats: int) -> dict:
    """bad-2 and time of ``dense_disparity`` against plain StereoSGBM on one pair (module docstring)."""
    import cv2

    from manipercept.io.images import read_color
    from manipercept.stereo.dense import DenseConfig, dense_disparity

    left, right = read_color(folder / scene.left), read_color(folder / scene.right)
    truth = _read_truth(folder / scene.truth) / np.float32(scene.truth_scale)
    sgbm = DenseConfig().sgbm
    area = sgbm.block_size**2
    # As OpenCV's documentation writes it (StereoSGBM_create is the same constructor).
    matcher = cv2.StereoSGBM.create(minDisparity=0, numDisparities=scene.max_disparity + 1, blockSize=sgbm.block_size,
                                    P1=int(sgbm.p1 * area), P2=int(sgbm.p2 * area),
                                    mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)

    def ours():
        return dense_disparity(left, right, scene.max_disparity)

    def baseline():
        fixed = matcher.compute(cv2.cvtColor(left, cv2.COLOR_RGB2GRAY), cv2.cvtColor(right, cv2.COLOR_RGB2GRAY))
        return np.where(fixed < 0, np.float32(np.inf), fixed.astype(np.float32) / np.float32(16.0))

    result = time_interleaved(ours, baseline, repeats)
    known = truth > 0
    for key, disparity in (("ours", ours()), ("baseline", baseline())):
        finite = np.isfinite(disparity[known])
        wrong = ~finite | (np.abs(np.where(np.isfinite(disparity), disparity, 0.0) - truth)[known] > 2.0)
        result.setdefault("bad2_pct", {})[key] = float(100.0 * wrong.mean())
        result.setdefault("invalid_pct", {})[key] = float(100.0 * (~finite).mean())
    result["bad2_ratio"] = result["bad2_pct"]["ours"] / result["bad2_pct"]["baseline"]
    result["time_ratio"] = 1.0 / result["speedup"]
    result["pixels"] = int(known.sum())
    result["max_disparity"] = scene.max_disparity
    result["what"] = (f"{scene.name} 0..{scene.max_disparity} px, {known.sum()} GT px: bad-2 "
                      f"{result['bad2_pct']['ours']:.2f} % vs SGBM {result['bad2_pct']['baseline']:.2f} % "
                      f"(x{result['bad2_ratio']:.2f}), invalid {result['invalid_pct']['ours']:.2f} vs "
                      f"{result['invalid_pct']['baseline']:.2f} %")
    return result


def _read_truth(path: Path) -> np.ndarray:
    """A Middlebury ground-truth PGM as float32 values; InputError when it cannot be read."""
    from manipercept.errors import InputError
    from manipercept.io.images import read_image

    truth = read_image(path)
    if truth.ndim != 2:
        raise InputError(path, "is not a single-channel ground-truth disparity image")
    return truth.astype(np.float32)


def _cube_pair():
    """A 40 mm textured cube on a textured belt 0.5 m below an ideal rectified 2048 px pair.

    Returns (left, right, intrinsics, detection from the true mask, true centroid in the left
    camera frame).
    """
    from manipercept.core.camera import CameraIntrinsics
    from manipercept.core.records import Detection
    from manipercept.core.se3 import apply, invert, make_T
    from manipercept.sim.stereo import StereoRig
    from manipercept.sim.textures import textured_cube_on_belt
    from manipercept.sim.world import World

    center = (RESOLUTION - 1) / 2.0
    intrinsics = CameraIntrinsics(np.array([[FOCAL_2048, 0, center], [0, FOCAL_2048, center], [0, 0, 1.0]]),
                                  RESOLUTION, RESOLUTION)
    with World(seed=0) as world:
        _, cube = textured_cube_on_belt(world, np.random.default_rng(0), 0.04, (0.02, 0.01), yaw=0.4)
        rig = StereoRig(intrinsics, make_T(np.diag([1.0, -1.0, -1.0]), [-BASELINE / 2, 0.0, 0.5]), BASELINE)
        capture = rig.capture(world, np.random.default_rng(0))
        truth = apply(invert(capture.T_world_left), world.centroid_world(cube))
    mask = capture.instance_mask_left == cube
    rows, cols = np.nonzero(mask)
    detection = Detection(np.array([cols.min(), rows.min(), cols.max() + 1, rows.max() + 1], dtype=np.float64),
                          "cube", 1.0, mask)
    return capture.frame.left, capture.frame.right, intrinsics, detection, truth


def _error_mm(position: np.ndarray | None, truth: np.ndarray) -> float | None:
    return None if position is None else float(np.linalg.norm(position - truth) * 1000.0)
