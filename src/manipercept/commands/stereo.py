"""``manipercept stereo``: disparity maps and object positions from a stereo pair."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from manipercept.commands.detector_options import add_detector_options, chosen_detector

DISPARITY_SUFFIXES = (".pfm", ".npy")


def add_parser(commands: argparse._SubParsersAction) -> None:
    """Adds ``stereo`` (subcommands ``disparity`` and ``locate``) to the CLI's subcommands."""
    stereo = commands.add_parser(
        "stereo", help="disparity maps and object positions from a stereo pair",
        description="Disparity maps and object positions from a stereo pair.",
        epilog="examples:\n  manipercept stereo disparity --left L.png --right R.png --out DISP.pfm\n"
               "  manipercept stereo locate --left L.png --right R.png --calib CALIB.json \\\n"
               "      --detections DETS.json --out POS.json")
    tasks = stereo.add_subparsers(metavar="TASK", required=True)

    disparity = tasks.add_parser(
        "disparity", help="dense disparity of the left image (SGBM, filled) -> PFM or NPY",
        description="Dense disparity of the left image (SGBM with a left-right check, holes filled), rectified "
                    "first with --calib -> DISP.pfm or DISP.npy, float32 pixels (docs/inputs.md).",
        epilog="example:\n  manipercept stereo disparity --left L.png --right R.png --max-disparity 128 --out DISP.pfm")
    _add_pair_arguments(disparity, calib_required=False)
    disparity.add_argument("--max-disparity", type=int, default=64, metavar="N",
                           help="largest disparity searched, pixels: 0..N exactly, at every pixel, the left edge "
                                "included; a match beyond N is dropped, never reported")
    disparity.add_argument("--no-fill", action="store_true",
                           help="SGBM's disparities only (left-right checked), invalid pixels left inf (default: "
                                "filled by confidence-weighted smoothing guided by the left image)")
    disparity.add_argument("--out", required=True, type=Path, metavar="DISP.pfm|DISP.npy",
                           help="DISP.pfm or DISP.npy: float32 pixels of the (rectified) left image, inf = invalid")
    disparity.set_defaults(command=cmd_stereo_disparity)

    locate = tasks.add_parser(
        "locate", help="3-D position of each detected object -> POS.json",
        description="3-D position of each detected object from a calibrated stereo pair (seed 003) -> POS.json, "
                    "in the original left camera frame, metres (docs/inputs.md).",
        epilog="examples:\n  manipercept stereo locate --left L.png --right R.png --calib CALIB.json \\\n"
               "      --detections DETS.json --method feature --out POS.json\n"
               "  manipercept stereo locate --left L.png --right R.png --calib CALIB.json \\\n"
               "      --detector onnx:cubes.onnx --out POS.json")
    _add_pair_arguments(locate, calib_required=True)
    locate.add_argument("--detections", type=Path, metavar="DETS.json",
                        help="DETS.json: left image stem -> [{label, box: [x0, y0, x1, y1] px, score, mask: PNG}] "
                             "in the original left image (or --detector)")
    add_detector_options(locate, "instead of --detections: onnx:MODEL.onnx, your YOLO v5/v8/v11 ONNX export, run "
                                 "on the left image (docs/detectors.md)")
    locate.add_argument("--method", choices=("dense", "feature", "block_matching"), default="dense",
                        help="dense: SGBM + the cube's top face (its centroid); feature / block_matching: "
                             "seed 003's Algorithms 1 / 2 (the visible surface)")
    locate.add_argument("--out", required=True, type=Path, metavar="POS.json",
                        help="POS.json to write: positions in the original left camera frame, metres")
    locate.set_defaults(command=cmd_stereo_locate)


def _add_pair_arguments(parser: argparse.ArgumentParser, calib_required: bool) -> None:
    parser.add_argument("--left", required=True, type=Path, metavar="IMAGE", help="left image (PNG, JPEG, ...)")
    parser.add_argument("--right", required=True, type=Path, metavar="IMAGE",
                        help="right image, the size of the left one")
    parser.add_argument("--calib", required=calib_required, type=Path, metavar="CALIB.json",
                        help="CALIB.json of `manipercept calibrate stereo`: rectify first"
                             + ("" if calib_required else " (default: the pair is taken as rectified)"))


def cmd_stereo_disparity(args: argparse.Namespace) -> int:
    import numpy as np

    from manipercept.core.files import check_output_file
    from manipercept.errors import InputError
    from manipercept.io.pfm import write_pfm
    from manipercept.stereo.dense import DenseConfig, dense_disparity

    suffix = args.out.suffix.lower()
    if suffix not in DISPARITY_SUFFIXES:
        raise InputError("--out", f"expected a .pfm or .npy file, got '{args.out.name}'")
    if args.max_disparity < 1:
        raise InputError("--max-disparity", f"must be a positive number of pixels, got {args.max_disparity}")
    check_output_file(args.out, "--out")
    left, right = _read_pair(args.left, args.right)
    if args.max_disparity >= left.shape[1]:
        raise InputError("--max-disparity", f"{args.max_disparity} px is not less than the image width "
                                            f"{left.shape[1]} px ({args.left}): no match lies that far")
    if args.calib is not None:
        left, right = _rectifier(args.calib, left).rectify(left, right)
    disparity = dense_disparity(left, right, args.max_disparity, DenseConfig(fill="none" if args.no_fill else "wls"))
    if suffix == ".pfm":
        write_pfm(args.out, disparity)
    else:
        from manipercept.core.files import atomic_path

        with atomic_path(args.out) as tmp:
            np.save(tmp, disparity)
    valid = np.isfinite(disparity)
    if not valid.any():
        print(f"manipercept: warning: {args.left}: no pixel could be matched (no texture in the images?)",
              file=sys.stderr)
    print(f"{disparity.shape[1]}x{disparity.shape[0]} disparity, {100.0 * valid.mean():.1f} % valid"
          + (f", {disparity[valid].min():.1f}..{disparity[valid].max():.1f} px" if valid.any() else "")
          + f" -> {args.out}")
    return 0


def cmd_stereo_locate(args: argparse.Namespace) -> int:
    import dataclasses

    import numpy as np

    from manipercept.core.files import atomic_write_json, check_output_file
    from manipercept.core.se3 import apply
    from manipercept.detect.base import check_masks, detections_from_json
    from manipercept.errors import InputError
    from manipercept.stereo.locate import locate

    detector = chosen_detector(args)
    check_output_file(args.out, "--out")
    left, right = _read_pair(args.left, args.right)
    rectifier = _rectifier(args.calib, left)
    if detector is not None:
        from manipercept.detect.onnx_model import OnnxDetector  # onnxruntime only when a model runs

        if not isinstance(detector, OnnxDetector):
            raise InputError("--detector", f"stereo locate runs an onnx:MODEL.onnx detector on the left image, "
                                           f"got {args.detector!r} (geometric needs a depth image)")
        items = detector.detect_image(left, args.left)
    else:
        detections = detections_from_json(args.detections)
        if args.left.stem not in detections:
            raise InputError(args.detections, f"has no entry for the left image '{args.left.stem}'")
        items = detections[args.left.stem]
        check_masks(items, (left.shape[1], left.shape[0]), args.detections, args.left.stem)
    left_rect, right_rect = rectifier.rectify(left, right)
    objects = []
    image_box = np.array([left.shape[1], left.shape[0]] * 2, dtype=np.float64)
    for detection in items:
        # Detections are in the original left image, positions in the original left camera frame.
        # The part of a box outside the image has no pixels, and through the lens model it would
        # fold back inside it (the distortion polynomial turns over far from the center).
        inside = dataclasses.replace(detection, box=np.clip(detection.box, 0.0, image_box))
        rectified = rectifier.rectify_detection(inside)
        result = locate(left_rect, right_rect, rectifier.intrinsics, rectifier.baseline, rectified, args.method)
        position = None if result.position is None else apply(rectifier.T_left_rectleft, result.position)
        objects.append({"label": detection.label, "box": detection.box, "position": position,
                        "method": args.method, "reason": result.reason})
    atomic_write_json(args.out, {"objects": objects})
    located = sum(item["position"] is not None for item in objects)
    print(f"{located} of {len(objects)} objects located ({args.method}) -> {args.out}")
    return 0


def _read_pair(left_path: Path, right_path: Path):
    """Both images as (H, W, 3) uint8 RGB; InputError naming a file that cannot be used."""
    from manipercept.errors import InputError
    from manipercept.io.images import read_color

    left, right = read_color(left_path), read_color(right_path)
    if left.shape != right.shape:
        raise InputError(right_path, f"image is {right.shape[1]}x{right.shape[0]}, "
                                     f"the left image is {left.shape[1]}x{left.shape[0]}")
    return left, right


def _rectifier(calib_path: Path, left):
    """The calibration's Rectifier; InputError when the images do not have its size."""
    from manipercept.calibrate import StereoCalibration
    from manipercept.stereo.rectify import Rectifier

    rectifier = Rectifier(StereoCalibration.from_json(calib_path))
    rectifier.check_size((left.shape[1], left.shape[0]), calib_path)
    return rectifier
