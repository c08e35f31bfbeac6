"""``--detections`` or ``--detector``: where the boxes of ``centroids``, ``stereo locate`` and
``articulation`` come from (docs/detectors.md)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from manipercept.detect.base import Detector


def add_detector_options(parser: argparse.ArgumentParser, detector_help: str) -> None:
    """Adds ``--detector NAME`` (``detector_help`` says which names the command runs) and
    ``--classes FILE``; the command adds its own ``--detections``."""
    parser.add_argument("--detector", metavar="NAME", help=detector_help)
    parser.add_argument("--classes", type=Path, metavar="FILE",
                        help="class names of an onnx:MODEL.onnx detector, one per line (default: the model's)")


def chosen_detector(args: argparse.Namespace, default: str | None = None) -> Detector | None:
    """The detector to run (``args.detector``, else ``default``), or None when ``--detections``
    gives the boxes; built here, so that its name and model are checked before any frame is read.

    Raises:
        InputError: both ``--detections`` and a detector, neither (without a ``default``), an
            unknown name, ``--classes`` without an ONNX model, or a model that cannot be read.
    """
    from manipercept.detect.choice import make_detector
    from manipercept.errors import InputError

    if args.detections is not None:
        if args.detector or args.classes:
            raise InputError("--detector", "give either --detections or a detector to run, not both")
        return None
    name = args.detector or default
    if name is None:
        raise InputError("--detections", "give either --detections or --detector onnx:MODEL.onnx")
    return make_detector(name, args.classes)
