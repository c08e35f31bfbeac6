"""``manipercept centroids``: rail-block perception (seed 000) on recorded frames."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from manipercept.commands.detector_options import add_detector_options, chosen_detector
from manipercept.commands.frame_options import add_frame_options, frame_options
from manipercept.commands.worker_options import add_worker_options, workers_of


def add_parser(commands: argparse._SubParsersAction) -> None:
    """Adds ``centroids`` to the CLI's subcommands."""
    centroids = commands.add_parser(
        "centroids", help="rail-block perception (seed 000) on recorded frames -> OUT.json",
        description="Rail-block perception (seed 000) on recorded RGB-D frames: each detected part's centroid, "
                    "oriented box and track, and the block's permissible motion, in the camera frame (metres) "
                    "-> OUT.json (docs/inputs.md).",
        epilog="example (the worked example of docs/inputs.md):\n"
               "  manipercept centroids --frames tests/data/example_frames \\\n"
               "      --detections tests/data/example_frames/detections.json --out OUT.json")
    centroids.add_argument("--frames", type=Path, required=True, metavar="PATH",
                           help="frame folder, TUM folder, PCL grabber folder, rosbag2 folder or .mcap / .db3 file")
    centroids.add_argument("--detections", type=Path, metavar="DETS.json",
                           help="DETS.json: frame stem -> [{label, box: [x0, y0, x1, y1] px, score, mask: PNG}]; "
                                "without it --detector finds the objects (geometric: on the support, labelled "
                                "'object' and estimated as blocks; map it to another role with --labels, e.g. "
                                "rod=object)")
    add_detector_options(centroids, "detector to run when --detections is not given: geometric (the default), learned "
                                    "(the built-in model), learned:MODEL.onnx or onnx:MODEL.onnx, your YOLO "
                                    "v5/v8/v11 export (docs/detectors.md)")
    centroids.add_argument("--out", type=Path, required=True, metavar="OUT.json",
                           help="OUT.json to write: each frame's objects in its camera frame, metres")
    centroids.add_argument("--labels", default="block=block,bearing=bearing,rod=rod", metavar="ROLE=LABEL,...",
                           help="comma-separated ROLE=LABEL pairs: your detector's label for each role "
                                "(block, bearing, rod)")
    centroids.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                           help="override a pipeline config field, e.g. --set centroid_method=obb (repeatable)")
    add_frame_options(centroids)
    add_worker_options(centroids, "frames")
    centroids.set_defaults(command=cmd_centroids)


def cmd_centroids(args: argparse.Namespace) -> int:
    from manipercept.core.config import apply_overrides
    from manipercept.core.files import atomic_write_json, check_output_file
    from manipercept.core.parallel import open_pool, ordered
    from manipercept.core.progress import Progress
    from manipercept.detect.base import check_masks, detections_from_json
    from manipercept.errors import InputError
    from manipercept.io import open_frames
    from manipercept.pipelines.rail_block import ROLES, RailBlockPipeline, RailBlockPipelineConfig, frame_record

    role_of = {}
    for pair in filter(None, args.labels.split(",")):
        role, _, label = pair.partition("=")
        if role not in ROLES or not label:
            raise InputError("--labels", f"expected ROLE=LABEL with ROLE one of {', '.join(ROLES)}, got {pair!r}")
        role_of[label] = role
    detector = chosen_detector(args, default="geometric")
    check_output_file(args.out, "--out")
    pipeline = RailBlockPipeline(apply_overrides(RailBlockPipelineConfig(), args.set))
    if args.detections is None and args.detector in (None, "geometric") and "object" not in role_of:
        role_of["object"] = "block"  # what stands on the support, estimated as a box
    frames = open_frames(args.frames, **frame_options(args))
    detections = detections_from_json(args.detections) if args.detections else None
    workers = workers_of(args)
    setup = (pipeline.config, None if detector is None else (args.detector or "geometric", args.classes), role_of)
    _BUILT.clear()
    _BUILT[repr(setup)] = (RailBlockPipeline(pipeline.config), detector)  # measure_frame in this process
    seen: set[str] = set()

    def calls() -> Iterator[tuple]:
        """The frames read here, in order (a worker needs no access to the recording)."""
        for frame in frames:
            items = None
            if detections is not None:
                items = detections.get(frame.name, [])
                seen.add(frame.name)
                check_masks(items, (frame.intrinsics.width, frame.intrinsics.height), args.detections, frame.name)
            yield setup, frame, items

    records = []
    progress = Progress(len(frames), "centroids")
    with open_pool(workers) as pool:
        # Segmenting and estimating hold no state: the frames are measured in parallel and
        # tracked here, in order.
        for name, stamp, items, parts in ordered(pool.imap_unordered(measure_frame, calls())):
            records.append(frame_record(name, items, pipeline.track(parts, stamp)))
            progress.step("frames")
    absent = sorted((detections or {}).keys() - seen)
    if detections and len(absent) == len(detections):
        raise InputError(args.detections, f"names none of the {len(frames)} frames in {args.frames}")
    if absent:
        print(f"manipercept: warning: {args.detections}: {len(absent)} frame(s) named here are not in "
              f"{args.frames} (first: {absent[0]!r}); their detections are ignored", file=sys.stderr)
    atomic_write_json(args.out, {"frames": records})
    print(f"{len(records)} frames, {sum(len(r['objects']) for r in records)} objects, "
          f"{sum(len(r['skipped']) for r in records)} skipped -> {args.out}")
    return 0


_BUILT: dict[str, Any] = {}


def measure_frame(setup: tuple, frame, items: list | None) -> tuple:
    """Steps 1-3 of one frame (a task of ``centroids``' pool): its detections (given, or found
    by the detector of ``setup``), labels mapped to roles, and the pipeline's stateless part.

    Args:
        setup: (pipeline config, (detector name, classes file) or None, label -> role); the
            pipeline and the detector are built once per worker process.
        items: the frame's given detections, or None: run the detector.

    Returns:
        (frame name, stamp, detections, ``FrameParts``).
    """
    import dataclasses

    from manipercept.detect.choice import make_detector
    from manipercept.pipelines.rail_block import RailBlockPipeline

    config, detector_spec, role_of = setup
    key = repr(setup)
    if key not in _BUILT:  # a worker process's first frame
        _BUILT.clear()
        _BUILT[key] = (RailBlockPipeline(config), None if detector_spec is None else make_detector(*detector_spec))
    pipeline, detector = _BUILT[key]
    if items is None:
        items = detector.detect(frame)
    # Unknown labels pass through unchanged: the pipeline reports them as skipped.
    items = [dataclasses.replace(d, label=role_of.get(d.label, d.label)) for d in items]
    return frame.name, frame.stamp, items, pipeline.measure(frame, items)
