"""``bench calibration``: stereo calibration from OpenCV's 13 real chessboard pairs, ours against
the code of OpenCV's tutorials.

Inputs: ``../shared/realdata/opencv_stereo_chessboard`` (640 x 480 grey JPEG, a 10 x 7-square
board, square size not recorded: lengths come out in squares), read once before timing; the
benchmark is skipped when the folder is absent. Ours: :func:`calibrate_stereo` as
``manipercept calibrate stereo`` runs it (detector cascade, mono then stereo calibration,
rectification and its maps). Reference: ``findChessboardCorners`` + ``cornerSubPix`` (11 x 11
half window, as OpenCV's calibration tutorial and ``stereo_calib`` sample) on each image, then
``stereoCalibrate`` with the same lens model (k1, k2) and OpenCV's default criteria. Reported:
the views each uses, each one's stereo RMS, their times (one thread, interleaved) and the ratio.
"""

from __future__ import annotations

from pathlib import Path

from manipercept.bench.timing import time_interleaved

DATA = Path(__file__).resolve().parents[3] / ".." / "shared" / "realdata" / "opencv_stereo_chessboard"
COLUMNS, ROWS = 10, 7
# The targets: every view the classic detector finds, an RMS no worse, at most 3x the time.
MAX_TIME_RATIO = 3.0


def bench_calibration(repeats: int) -> dict:
    """Times our stereo calibration against OpenCV's tutorial code; see the module docstring."""
    import cv2

    from manipercept.calibrate.chessboard import DISTORTION_MODELS, BoardSpec, calibrate_stereo
    from manipercept.io.images import read_gray

    if not DATA.is_dir():
        print(f"calibration      skipped: {DATA} not present")
        return {"skipped": f"{DATA} not present"}
    cv2.setNumThreads(1)
    pairs = [(left.name, read_gray(left), read_gray(right))
             for left, right in zip(sorted(DATA.glob("left*.jpg")), sorted(DATA.glob("right*.jpg")))]
    board = BoardSpec(COLUMNS, ROWS, square=1.0)
    height, width = pairs[0][1].shape
    subpix_criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.001)

    def ours():
        return calibrate_stereo(pairs, board)

    def reference():
        names, left_points, right_points = [], [], []
        for name, left, right in pairs:
            corners = []
            for image in (left, right):
                found, points = cv2.findChessboardCorners(image, board.inner_corners)
                corners.append(cv2.cornerSubPix(image, points, (11, 11), (-1, -1), subpix_criteria) if found else None)
            if corners[0] is not None and corners[1] is not None:
                names.append(name)
                left_points.append(corners[0])
                right_points.append(corners[1])
        rms = cv2.stereoCalibrate([board.object_points()] * len(names), left_points, right_points, None, None,
                                  None, None, (width, height), flags=DISTORTION_MODELS["k1k2"])[0]
        return names, float(rms)

    result = time_interleaved(ours, reference, repeats)
    calibration = ours()
    reference_views, reference_rms = reference()
    missed = sorted(set(reference_views) - set(calibration.used_views))
    detectors = [detector for pair in calibration.view_detectors for detector in pair]
    time_ratio = result["ours_ms"]["median"] / result["baseline_ms"]["median"]
    result |= {
        "what": f"calibrate_stereo vs findChessboardCorners + cornerSubPix + stereoCalibrate, {len(pairs)} real pairs",
        "views": {"pairs": len(pairs), "ours": len(calibration.used_views), "reference": len(reference_views),
                  "missed_by_ours": missed},
        "detectors": {name: detectors.count(name) for name in sorted(set(detectors))},
        "rms_px": {"ours": calibration.rms_px, "reference": reference_rms},
        "time_ratio": time_ratio,
        "targets_met": {"every_reference_view": not missed, "rms": calibration.rms_px <= reference_rms,
                        "time": time_ratio <= MAX_TIME_RATIO},
    }
    print(f"calibration      views ours {len(calibration.used_views)}, reference {len(reference_views)} of "
          f"{len(pairs)}; RMS ours {calibration.rms_px:.4f} px, reference {reference_rms:.4f} px; "
          f"time ratio {time_ratio:.2f} (target <= {MAX_TIME_RATIO:g})")
    return result
