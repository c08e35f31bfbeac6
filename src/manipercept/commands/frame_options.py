"""Options of the commands that read RGB-D frames (``info``, ``centroids``): how depth files store metres."""

from __future__ import annotations

import argparse
import math
from typing import Any

# The names of io/depth.py: DEPTH_ENCODINGS, spelled here so that --help imports no numpy.
DEPTH_ENCODING_CHOICES = ("mm", "tum", "sun_bitshift")


def add_depth_options(parser: argparse.ArgumentParser) -> None:
    """Adds ``--depth-scale`` and ``--depth-encoding``."""
    parser.add_argument("--depth-scale", type=float, metavar="UNITS",
                        help="units per metre of 16-bit depth files (1000 = mm, 5000 = TUM); "
                             "overrides intrinsics.json and the layout's default")
    parser.add_argument("--depth-encoding", choices=DEPTH_ENCODING_CHOICES,
                        help="mm (depth_scale 1000), tum (5000) or sun_bitshift (SUN RGB-D: mm rotated left by "
                             "3 bits); overrides intrinsics.json")


def depth_options(args: argparse.Namespace) -> dict[str, Any]:
    """``open_frames`` keyword arguments from the parsed options.

    Raises:
        InputError: ``--depth-scale`` is not a positive number.
    """
    from manipercept.errors import InputError

    if args.depth_scale is not None and not (math.isfinite(args.depth_scale) and args.depth_scale > 0):
        raise InputError("--depth-scale", f"must be a positive number of units per metre, got {args.depth_scale}")
    return {"depth_scale": args.depth_scale, "depth_encoding": args.depth_encoding}
