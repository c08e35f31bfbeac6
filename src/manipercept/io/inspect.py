"""What ``manipercept info PATH [--check]`` prints about a recording or a point cloud."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from manipercept.errors import InputError
from manipercept.io import BagFrames, FileFrameSequence, FrameSequence, describe_bag, is_bag, open_frames
from manipercept.io.clouds import CLOUD_SUFFIXES, read_cloud, read_cloud_header
from manipercept.io.depth import DepthEncoding, check_depth

_FORMATS = {
    "resolution": lambda v: f"{v[0]}x{v[1]}",
    "intrinsics": lambda v: " ".join(f"{k}={x:g}" for k, x in v.items()),
    "depth_scale": lambda v: f"{v:g} units per metre",
    "time_span": lambda v: f"{v[0]:.6f} .. {v[1]:.6f} s ({v[1] - v[0]:.3f} s)",
}


def description_lines(description: dict) -> list[str]:
    """Formats a ``describe()`` dict: one ``key: value`` line per entry, then the streams."""
    entries = dict(description)
    kind = entries.pop("kind")
    if "storage" in entries:
        kind = f"{kind} ({entries.pop('storage')})"
    streams = entries.pop("streams", [])
    lines = [f"kind: {kind}"]
    lines += [
        f"{key.replace('_', ' ')}: {_FORMATS.get(key, str)(value)}"
        for key, value in entries.items()
        if value is not None
    ]
    name_width = max((len(s["name"]) for s in streams), default=0)
    type_width = max((len(s["type"]) for s in streams), default=0)
    lines.append("streams:")
    lines += [f"  {s['name']:<{name_width}}  {s['type']:<{type_width}}  {s['count']}" for s in streams]
    return lines


def _cloud_lines(path: Path) -> list[str]:
    header = read_cloud_header(path)
    points, colors = read_cloud(path)
    lines = [
        f"kind: point cloud ({header.format}, {header.encoding})",
        f"path: {path}",
        f"points: {header.num_points} ({len(points)} finite)",
        f"fields: {' '.join(header.fields)}",
        f"colours: {'yes' if colors is not None else 'no'}",
    ]
    if header.height > 1:
        lines.append(f"organised: {header.width}x{header.height}")
    if len(points):
        low, high = points.min(axis=0), points.max(axis=0)
        lines.append(f"bounds: min {np.array2string(low, precision=4)} max {np.array2string(high, precision=4)}")
    return lines


@dataclass(frozen=True)
class Inspection:
    """What ``info`` prints: ``lines`` on stdout, ``warnings`` (one line each) on stderr."""

    lines: list[str]
    warnings: list[str]


def _decoded_depths(sequence: FrameSequence) -> Iterator[tuple[str, np.ndarray, DepthEncoding | None]]:
    """(the depth's file or message, (H, W) metres, how its 16-bit values were decoded) per frame."""
    if isinstance(sequence, FileFrameSequence):
        for files in sequence.files:
            encoding = None if files.depth.suffix.lower() == ".npy" else sequence.depth_encoding
            yield str(files.depth), sequence.load(files).depth_image(), encoding
    elif isinstance(sequence, BagFrames):
        for index, frame in enumerate(sequence):
            yield sequence.depth_source(index), frame.depth_image(), sequence.depth_units
    else:
        for frame in sequence:
            yield frame.name, frame.depth_image(), None


def check_frames(sequence: FrameSequence) -> tuple[str, list[str]]:
    """Decodes every frame and judges its depth (``io/depth.py: check_depth``).

    Returns:
        The summary line and at most one warning line (the first frame that warned, and how
        many more did).

    Raises:
        InputError: the first frame that cannot be decoded, does not match the intrinsics,
            or whose depth cannot be metric as decoded.
    """
    count, warned = 0, []
    for source, depth, encoding in _decoded_depths(sequence):
        count += 1
        finding = check_depth(depth, encoding)
        if finding is not None and finding.severity == "error":
            raise InputError(source, finding.problem)
        if finding is not None:
            warned.append(f"{source}: {finding.problem}")
    warnings = [warned[0] + (f" (and {len(warned) - 1} more frames)" if len(warned) > 1 else "")] if warned else []
    return f"check: all {count} frames decode and match the intrinsics", warnings


def inspect_path(path: str | Path, check: bool = False, **options) -> Inspection:
    """What a frame folder, TUM / PCL folder, bag or PLY / PCD file holds.

    Args:
        path: anything ``open_frames`` opens, or a ``.ply`` / ``.pcd`` file.
        check: decode every frame and judge its depth; a cloud is always read in full.
        **options: passed to ``open_frames`` (``depth_scale``, ``depth_encoding``, ...).

    Raises:
        InputError: the path cannot be read; with ``check``, the first frame file (or bag
            topic and message index) that cannot be decoded, does not match the others, or
            whose depth is implausible.
    """
    path = Path(path)
    if path.suffix.lower() in CLOUD_SUFFIXES:
        return Inspection(_cloud_lines(path), [])
    try:
        sequence = open_frames(path, **options)
    except InputError as error:
        # A bag without usable RGB-D frames (a laser recording, say) still has topics to show.
        if check or not is_bag(path):
            raise
        return Inspection(description_lines(describe_bag(path)) + [f"frames: none ({error.problem})"], [])
    lines = description_lines(sequence.describe())
    if not check:
        return Inspection(lines, [])
    summary, warnings = check_frames(sequence)
    return Inspection([*lines, summary], warnings)


def info_lines(path: str | Path, check: bool = False, **options) -> list[str]:
    """The stdout lines of ``inspect_path`` (warnings left out)."""
    return inspect_path(path, check, **options).lines
