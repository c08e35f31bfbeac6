"""A detector named on the command line: ``geometric``, ``learned[:PATH]`` or ``onnx:PATH``."""

from __future__ import annotations

from pathlib import Path

from manipercept.detect.base import Detector
from manipercept.errors import InputError

DETECTOR_NAMES = ("geometric", "learned", "learned:PATH", "onnx:PATH")
# The built-in model of the conveyor-stereo cubes (class ``cube``; docs/detectors.md, "The
# conveyor model"); the tabletop one is ``detect/learned.py: BUILTIN_MODEL``.
CONVEYOR_MODEL = Path(__file__).parent / "models" / "conveyor.onnx"


def make_detector(name: str, classes: str | Path | None = None) -> Detector:
    """The detector ``name`` names; onnxruntime is loaded only for the learned and ONNX ones.

    Args:
        name: ``geometric`` (objects on the support, from depth) or ``onnx:PATH`` (a YOLO
            model exported to ONNX, ``docs/detectors.md``).
        classes: a class-names file (one per line) for an ONNX model without names.

    Raises:
        InputError: an unknown name, ``classes`` without an ONNX model, or a model that cannot
            be read.
    """
    if name == "geometric":
        if classes is not None:
            raise InputError("--classes", "only an onnx:PATH detector takes a class-names file")
        from manipercept.detect.geometric import GeometricDetector

        return GeometricDetector()
    if name == "learned" or name.startswith("learned:"):
        if classes is not None:
            raise InputError("--classes", "only an onnx:PATH detector takes a class-names file")
        from manipercept.detect.learned import BUILTIN_MODEL, LearnedDetector

        return LearnedDetector(name.removeprefix("learned:") if ":" in name else BUILTIN_MODEL)
    if name.startswith("onnx:") and len(name) > len("onnx:"):
        from manipercept.detect.onnx_model import OnnxDetector

        return OnnxDetector(name.removeprefix("onnx:"), classes_path=classes)
    raise InputError("--detector", f"unknown detector {name!r}; choose from {', '.join(DETECTOR_NAMES)}")
