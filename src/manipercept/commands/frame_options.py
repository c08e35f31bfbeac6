"""Options of the commands that read RGB-D frames (``info``, ``centroids``): how depth files store metres,
and which topics of a bag to read."""

from __future__ import annotations

import argparse
import math
from typing import Any

# The names of io/depth.py: DEPTH_ENCODINGS, spelled here so that --help imports no numpy.
DEPTH_ENCODING_CHOICES = ("mm", "tum", "sun_bitshift")


# Bag topic options: (flag, open_frames keyword, help).
TOPIC_OPTIONS = (
    ("--color-topic", "color_topic", "a bag's colour Image topic (needed when it has several)"),
    ("--depth-topic", "depth_topic", "a bag's depth Image topic (needed when it has several)"),
    ("--camera-info-topic", "camera_info_topic", "a bag's CameraInfo topic (default: the one beside the colour topic)"),
)


def add_frame_options(parser: argparse.ArgumentParser) -> None:
    """Adds ``--depth-scale``, ``--depth-encoding`` and the bag topic options."""
    parser.add_argument("--depth-scale", type=float, metavar="UNITS",
                        help="units per metre of 16-bit depth files (1000 = mm, 5000 = TUM); "
                             "overrides intrinsics.json and the layout's default")
    parser.add_argument("--depth-encoding", choices=DEPTH_ENCODING_CHOICES,
                        help="mm (depth_scale 1000), tum (5000) or sun_bitshift (SUN RGB-D: mm rotated left by "
                             "3 bits); overrides intrinsics.json")
    for flag, _, text in TOPIC_OPTIONS:
        parser.add_argument(flag, metavar="TOPIC", help=text)


def frame_options(args: argparse.Namespace) -> dict[str, Any]:
    """``open_frames`` keyword arguments from the parsed options (topics only where given).

    Raises:
        InputError: ``--depth-scale`` is not a positive number.
    """
    from manipercept.errors import InputError

    if args.depth_scale is not None and not (math.isfinite(args.depth_scale) and args.depth_scale > 0):
        raise InputError("--depth-scale", f"must be a positive number of units per metre, got {args.depth_scale}")
    topics = {keyword: getattr(args, keyword) for _, keyword, _ in TOPIC_OPTIONS if getattr(args, keyword)}
    return {"depth_scale": args.depth_scale, "depth_encoding": args.depth_encoding, **topics}
