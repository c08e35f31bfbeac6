"""``manipercept info``: what a frame folder, TUM folder, bag or cloud file holds."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from manipercept.commands.frame_options import add_frame_options, frame_options


def add_parser(commands: argparse._SubParsersAction) -> None:
    """Adds ``info`` to the CLI's subcommands."""
    info = commands.add_parser(
        "info", help="what a frame folder, TUM folder, bag or cloud file holds",
        description="Describes a recording or a point cloud: its layout, frames, resolution, intrinsics (px), "
                    "depth scale, time span (s) and streams; --check decodes every frame.",
        epilog="examples:\n"
               "  manipercept info tests/data/example_frames --check\n"
               "  manipercept info take.mcap\n"
               "  manipercept info scan.pcd")
    info.add_argument("path", type=Path, metavar="PATH",
                      help="frame folder, TUM folder, PCL grabber folder, rosbag2 folder, .mcap / .db3 bag, "
                           "or .ply / .pcd cloud")
    info.add_argument("--check", action="store_true",
                      help="decode every frame and judge its depth; exit 2 at the first bad one, warn on stderr "
                           "when the depth looks mis-scaled")
    add_frame_options(info)
    info.set_defaults(command=cmd_info)


def cmd_info(args: argparse.Namespace) -> int:
    from manipercept.io.inspect import inspect_path

    inspection = inspect_path(args.path, check=args.check, **frame_options(args))
    for line in inspection.lines:
        print(line)
    for warning in inspection.warnings:
        print(f"manipercept: warning: {warning}", file=sys.stderr)
    return 0
