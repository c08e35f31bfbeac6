"""What ``manipercept info PATH [--check]`` prints about a recording or a point cloud."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from manipercept.errors import InputError
from manipercept.io import describe_bag, is_bag, open_frames
from manipercept.io.clouds import CLOUD_SUFFIXES, read_cloud, read_cloud_header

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


def info_lines(path: str | Path, check: bool = False) -> list[str]:
    """Lines describing what a frame folder, TUM / PCL folder, bag or PLY / PCD file holds.

    Args:
        path: anything ``open_frames`` opens, or a ``.ply`` / ``.pcd`` file.
        check: decode every frame; a cloud is always read in full.

    Raises:
        InputError: the path cannot be read; with ``check``, the first frame file (or bag
            topic and message index) that cannot be decoded or does not match the others.
    """
    path = Path(path)
    if path.suffix.lower() in CLOUD_SUFFIXES:
        return _cloud_lines(path)
    try:
        sequence = open_frames(path)
    except InputError as error:
        # A bag without usable RGB-D frames (a laser recording, say) still has topics to show.
        if check or not is_bag(path):
            raise
        return description_lines(describe_bag(path)) + [f"frames: none ({error.problem})"]
    lines = description_lines(sequence.describe())
    if check:
        count = sum(1 for _ in sequence)
        lines.append(f"check: all {count} frames decode and match the intrinsics")
    return lines
