"""``bench stereo``: the conveyor cube's position at 2048 x 2048, ours against the paper's way.

(a) Position: our default ``dense`` locate (region SGBM + cube top face) against seed 003's
    Algorithm 1 run as a whole-image pipeline (KAZE/BRISK + FREAK/KAZE on the full frames,
    matches kept in the box), with each one's centroid error beside its time.
(b) Dense matching: ``dense.region_disparity`` (box rows, shifted search range, left-right
    pass included) against OpenCV's full-frame StereoSGBM with the same parameters and the
    same disparity range (minDisparity = the prior's smallest), which has no second pass.

One thread, inputs rendered once before timing (``World(seed=0)``, the cube and the sensor
noise from ``default_rng(0)``), the two sides interleaved (``bench.timing``).
"""

from __future__ import annotations

import numpy as np

from manipercept.bench.timing import time_interleaved

RESOLUTION = 2048
FOCAL_2048 = 2472.0
BASELINE = 0.0635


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
    return {"position": position, "dense": dense, "resolution": RESOLUTION,
            "box_px": [int(v) for v in detection.box]}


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
