"""``manipercept centroids``: rail-block perception (seed 000) on recorded frames."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from manipercept.commands.frame_options import add_depth_options, depth_options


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
                                "without it the geometric detector finds the objects on the support, labelled "
                                "'object' (map it to a role with --labels, e.g. block=object)")
    centroids.add_argument("--out", type=Path, required=True, metavar="OUT.json",
                           help="OUT.json to write: each frame's objects in its camera frame, metres")
    centroids.add_argument("--labels", default="block=block,bearing=bearing,rod=rod", metavar="ROLE=LABEL,...",
                           help="comma-separated ROLE=LABEL pairs: your detector's label for each role "
                                "(block, bearing, rod)")
    centroids.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                           help="override a pipeline config field, e.g. --set centroid_method=obb (repeatable)")
    add_depth_options(centroids)
    centroids.set_defaults(command=cmd_centroids)


def cmd_centroids(args: argparse.Namespace) -> int:
    import dataclasses

    from manipercept.core.config import apply_overrides
    from manipercept.core.files import atomic_write_json, check_output_file
    from manipercept.detect.base import detections_from_json
    from manipercept.detect.geometric import GeometricDetector
    from manipercept.errors import InputError
    from manipercept.io import open_frames
    from manipercept.pipelines.rail_block import ROLES, RailBlockPipeline, RailBlockPipelineConfig, frame_record

    role_of = {}
    for pair in filter(None, args.labels.split(",")):
        role, _, label = pair.partition("=")
        if role not in ROLES or not label:
            raise InputError("--labels", f"expected ROLE=LABEL with ROLE one of {', '.join(ROLES)}, got {pair!r}")
        role_of[label] = role
    check_output_file(args.out, "--out")
    frames = open_frames(args.frames, **depth_options(args))
    detections = detections_from_json(args.detections) if args.detections else None
    geometric = GeometricDetector()
    pipeline = RailBlockPipeline(apply_overrides(RailBlockPipelineConfig(), args.set))
    records, matched = [], 0
    for index, frame in enumerate(frames):
        items = geometric.detect(frame) if detections is None else detections.get(frame.name, [])
        matched += detections is None or frame.name in detections
        # Unknown labels pass through unchanged: the pipeline reports them as skipped.
        items = [dataclasses.replace(d, label=role_of.get(d.label, d.label)) for d in items]
        records.append(frame_record(frame.name, items, pipeline.process(frame, items)))
        if (index + 1) % 50 == 0:
            print(f"[centroids] {index + 1}/{len(frames)} frames", file=sys.stderr, flush=True)
    if detections and not matched:
        raise InputError(args.detections, f"names none of the {len(frames)} frames in {args.frames}")
    atomic_write_json(args.out, {"frames": records})
    print(f"{len(records)} frames, {sum(len(r['objects']) for r in records)} objects, "
          f"{sum(len(r['skipped']) for r in records)} skipped -> {args.out}")
    return 0
