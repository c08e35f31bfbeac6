"""``manipercept articulation``: kitchen fronts (seed 002) on recorded frames -> the environment model."""

from __future__ import annotations

import argparse
from pathlib import Path

from manipercept.commands.detector_options import add_detector_options, chosen_detector
from manipercept.commands.frame_options import add_frame_options, frame_options


def add_parser(commands: argparse._SubParsersAction) -> None:
    """Adds ``articulation`` to the CLI's subcommands."""
    parser = commands.add_parser(
        "articulation", help="drawers, doors and handles (seed 002) on recorded frames -> MODEL.json [+ MODEL.ply]",
        description="Articulated cabinet fronts (seed 002) on recorded RGB-D frames with given front and handle "
                    "detections: each front's plane, joint (a drawer's translation axis, a door's hinge side and "
                    "rotation axis), limits guess, handle position and grasp pose, in the camera frame (metres) "
                    "-> MODEL.json; --ply adds the environment model's cloud (docs/kitchen-fronts.md).",
        epilog="examples:\n  manipercept articulation --frames FRAMES --detections FRAMES/detections.json "
               "--out MODEL.json --ply MODEL.ply\n"
               "  manipercept articulation --frames FRAMES --detector onnx:fronts.onnx --out MODEL.json")
    parser.add_argument("--frames", type=Path, required=True, metavar="PATH",
                        help="frame folder, TUM folder, PCL grabber folder, rosbag2 folder or .mcap / .db3 file")
    parser.add_argument("--detections", type=Path, metavar="DETS.json",
                        help="DETS.json: frame stem -> [{label, box: [x0, y0, x1, y1] px, score, mask: PNG}] with "
                             "labels front_translational (drawers), front_rotational (doors, flaps) and handle")
    add_detector_options(parser, "instead of --detections: onnx:MODEL.onnx, your YOLO segmentation export whose "
                                 "classes are those labels (others are ignored), run on every frame "
                                 "(docs/detectors.md)")
    parser.add_argument("--frame", metavar="STEM",
                        help="only this frame (default: every frame DETS.json names, or every frame with --detector)")
    parser.add_argument("--out", type=Path, required=True, metavar="MODEL.json",
                        help="MODEL.json to write: each frame's fronts in its camera frame, metres")
    parser.add_argument("--ply", type=Path, metavar="MODEL.ply",
                        help="also write the environment model's cloud (fronts coloured by class, handles, axes as "
                             "edges); needs a single frame")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a pipeline config field, e.g. --set hinge.allow_flaps=false (repeatable)")
    add_frame_options(parser)
    parser.set_defaults(command=cmd_articulation)


def cmd_articulation(args: argparse.Namespace) -> int:
    from manipercept.core.config import apply_overrides
    from manipercept.core.files import atomic_write_json, check_output_file
    from manipercept.detect.base import check_masks
    from manipercept.errors import InputError
    from manipercept.io import open_frames
    from manipercept.io.articulation_model import model_record, write_model_ply
    from manipercept.pipelines.kitchen_fronts import KitchenFrontsConfig, KitchenFrontsPipeline
    from manipercept.segment.fronts import LABELS

    check_output_file(args.out, "--out")
    if args.ply is not None:
        check_output_file(args.ply, "--ply")
        if args.ply.resolve() == args.out.resolve():
            raise InputError("--ply", "must differ from --out")
    detector = chosen_detector(args)
    if detector is not None and not set(getattr(detector, "names", ())) & set(LABELS):
        raise InputError("--detector", f"{args.detector}: the model detects none of {', '.join(LABELS)}")
    pipeline = KitchenFrontsPipeline(apply_overrides(KitchenFrontsConfig(), args.set))
    frames = open_frames(args.frames, **frame_options(args))
    if detector is None:
        detections = _given_detections(args.detections, args.frame)
        selected = [frame for frame in frames if frame.name in detections]
        if not selected:
            raise InputError(args.detections, f"names none of the {len(frames)} frames in {args.frames}")
    else:
        selected = [frame for frame in frames if args.frame in (None, frame.name)]
        if not selected:
            raise InputError("--frame", f"no frame {args.frame!r} in {args.frames}")
    if args.ply is not None and len(selected) > 1:
        raise InputError("--ply", f"{len(selected)} frames; choose one with --frame")
    models = []
    for frame in selected:
        items = (detections[frame.name] if detector is None
                 else [d for d in detector.detect(frame) if d.label in LABELS])
        check_masks(items, (frame.intrinsics.width, frame.intrinsics.height), args.detections or args.detector,
                    frame.name)
        models.append(pipeline.run(frame, items))
    atomic_write_json(args.out, {"frames": [model_record(m) for m in models]})
    if args.ply is not None:
        write_model_ply(args.ply, models[0])
    fronts = [f for m in models for f in m.fronts]
    joints = sum(f.axis_point is not None for f in fronts)
    handles = sum(f.handle_position is not None for f in fronts)
    print(f"{len(models)} frame(s), {len(fronts)} fronts, {joints} joints, {handles} handles -> {args.out}"
          + ("" if args.ply is None else f" and {args.ply}"))
    return 0


def _given_detections(path: Path, frame: str | None) -> dict:
    """DETS.json's detections of the frames to estimate (``frame``, or every one it names).

    Raises:
        InputError: the frame is not in it, a label is not one of the pipeline's, or no front
            is given.
    """
    from manipercept.detect.base import detections_from_json
    from manipercept.errors import InputError
    from manipercept.segment.fronts import FRONT_KINDS, LABELS

    detections = detections_from_json(path)
    if frame is not None and frame not in detections:
        raise InputError(path, f"names no frame {frame!r}")
    wanted = {stem: items for stem, items in detections.items() if frame in (None, stem)}
    for stem, items in sorted(wanted.items()):
        for index, detection in enumerate(items):
            if detection.label not in LABELS:
                raise InputError(path, f"frame {stem!r} detection {index}: unknown label "
                                       f"{detection.label!r}; expected one of {', '.join(LABELS)}")
    if not any(d.label in FRONT_KINDS for items in wanted.values() for d in items):
        raise InputError(path, f"no front detections ({' or '.join(FRONT_KINDS)})"
                               + ("" if frame is None else f" in frame {frame!r}"))
    return wanted
