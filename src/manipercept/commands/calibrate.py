"""``manipercept calibrate stereo``: a stereo pair's calibration from checkerboard images."""

from __future__ import annotations

import argparse
import glob
import re
from pathlib import Path


def add_parser(commands: argparse._SubParsersAction) -> None:
    """Adds ``calibrate`` (with subcommand ``stereo``) to the CLI's subcommands."""
    example = ("example:\n  manipercept calibrate stereo --left 'left*.jpg' --right 'right*.jpg' \\\n"
               "      --board 9x7 --square 0.025 --out CALIB.json")
    calibrate = commands.add_parser("calibrate", help="calibrate cameras from checkerboard images",
                                    description="Calibrates cameras from checkerboard images.", epilog=example)
    targets = calibrate.add_subparsers(metavar="TARGET", required=True)
    stereo = targets.add_parser(
        "stereo", help="stereo pair: intrinsics, extrinsics, rectification -> CALIB.json",
        description="Calibrates a stereo pair from checkerboard image pairs: each camera's matrix and "
                    "distortion, the pose between them and the rectification -> CALIB.json (docs/inputs.md), "
                    "with the rectification maps beside it; prints the reprojection errors (px) and the "
                    "baseline (mm).", epilog=example)
    stereo.add_argument("--left", required=True, metavar="GLOB",
                        help="left images, a quoted glob, e.g. 'L*.png'; sorted, then paired in order with --right")
    stereo.add_argument("--right", required=True, metavar="GLOB", help="right images, as many as --left")
    stereo.add_argument("--board", required=True, metavar="COLSxROWS",
                        help="the board's squares (not inner corners), e.g. 9x7")
    stereo.add_argument("--square", required=True, type=float, metavar="METRES",
                        help="side of one square, metres, e.g. 0.025")
    stereo.add_argument("--out", required=True, type=Path, metavar="CALIB.json",
                        help="CALIB.json to write; the rectification maps go beside it (CALIB.maps.npz)")
    stereo.set_defaults(command=cmd_calibrate_stereo)


def cmd_calibrate_stereo(args: argparse.Namespace) -> int:
    import math

    from manipercept.calibrate.chessboard import BoardSizeError, BoardSpec, calibrate_stereo
    from manipercept.core.files import check_output_file
    from manipercept.errors import InputError
    from manipercept.io.images import read_gray

    match = re.fullmatch(r"(\d+)x(\d+)", args.board)
    # 1000 squares a side: more than any image resolves (a corner needs a few pixels).
    if not match or min(int(match[1]), int(match[2])) < 3 or max(int(match[1]), int(match[2])) > 1000:
        raise InputError("--board", f"expected COLSxROWS squares, 3 to 1000 a side, e.g. 9x7; got '{args.board}'")
    if not (math.isfinite(args.square) and args.square > 0):
        raise InputError("--square", f"must be a positive length in metres, got {args.square}")
    board = BoardSpec(int(match[1]), int(match[2]), args.square)
    check_output_file(args.out, "--out")

    left_paths, right_paths = image_pairs(args.left, args.right)
    pairs = []
    for left_path, right_path in zip(left_paths, right_paths):
        left, right = read_gray(left_path), read_gray(right_path)
        if left.shape != right.shape:
            raise InputError(right_path, f"image is {right.shape[1]}x{right.shape[0]}, "
                             f"its left image {left_path} is {left.shape[1]}x{left.shape[0]}")
        pairs.append((Path(left_path).name, left, right))
    # After every file is read, so that an unreadable one is named first.
    for (_, left, right), left_path, right_path in zip(pairs, left_paths, right_paths):
        if (left == right).all():
            raise InputError(right_path, f"holds the same pixels as its left image {left_path}: a stereo pair "
                                         "needs the images of two cameras")

    try:
        calibration = calibrate_stereo(pairs, board)
    except BoardSizeError as error:
        found = error.found
        raise InputError("--board", f"found a {found.columns}x{found.rows}-square board ({error.image}): --board "
                         f"counts squares, not inner corners (you gave {args.board})") from None
    path = calibration.to_json(args.out)
    rows = [
        ("views used", f"{len(calibration.used_views)} of {len(pairs)}"),
        *((f"  rejected {name}", reason) for name, reason in calibration.rejected_views),
        ("corners found by", _detector_summary(calibration.used_views, calibration.view_detectors)),
        ("RMS (stereoCalibrate)", f"{calibration.rms_px:.4f} px"),
        ("mean reprojection", f"{calibration.mean_reprojection_px:.4f} px (over every corner of both cameras)"),
        ("baseline", f"{calibration.baseline * 1e3:.2f} mm"),
        ("focal length", f"left {calibration.K_left[0, 0]:.2f} px, right {calibration.K_right[0, 0]:.2f} px, "
                         f"rectified {calibration.focal_px:.2f} px"),
        ("wrote", f"{path} (+ {path.stem}.maps.npz)"),
    ]
    for label, value in rows:
        print(f"{label + ':':<23} {value}")
    return 0


def _detector_summary(names: list[str], detectors: list[tuple[str, str]]) -> str:
    """Images per detector, and the views whose images the first detector did not read, e.g.
    'classic 25 images, sb 1 (left05.jpg left)'."""
    counts: dict[str, list[str]] = {}
    for name, pair in zip(names, detectors):
        for side, detector in zip(("left", "right"), pair):
            counts.setdefault(detector, []).append(f"{name} {side}")
    parts = []
    for index, (detector, images) in enumerate(sorted(counts.items(), key=lambda item: -len(item[1]))):
        listed = "" if index == 0 else f" ({', '.join(images)})"
        parts.append(f"{detector} {len(images)} image{'s' if len(images) > 1 else ''}{listed}")
    return ", ".join(parts)


def image_pairs(left_pattern: str, right_pattern: str) -> tuple[list[str], list[str]]:
    """The files of ``--left`` and ``--right``, each sorted: paired in that order.

    Raises:
        InputError: a pattern matches no file, or the counts differ.
    """
    from manipercept.errors import InputError

    left_paths, right_paths = sorted(glob.glob(left_pattern)), sorted(glob.glob(right_pattern))
    for option, pattern, paths in (("--left", left_pattern, left_paths), ("--right", right_pattern, right_paths)):
        if not paths:
            raise InputError(option, f"'{pattern}' matches no file")
    if len(left_paths) != len(right_paths):
        raise InputError("--left/--right", f"{len(left_paths)} left and {len(right_paths)} right images; "
                         "they are paired in sorted order, so the counts must match")
    return left_paths, right_paths
