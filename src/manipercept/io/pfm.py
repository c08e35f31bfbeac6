"""Portable float map (PFM), the Middlebury disparity format: grey ``Pf`` images.

Layout: ``Pf\\n<width> <height>\\n<scale>\\n`` then float32 rows from the BOTTOM of the image to
the top; a negative scale means little-endian. Invalid disparities are stored as inf
(Middlebury's convention).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from manipercept.core.files import atomic_path
from manipercept.errors import InputError

_HEADER = re.compile(rb"(P[fF])\s+(\d+)\s+(\d+)\s+([-+0-9.eE]+)\s")


def write_pfm(path: str | Path, image: np.ndarray) -> Path:
    """Writes an (H, W) float image as little-endian grey PFM, atomically."""
    image = np.asarray(image)
    if image.ndim != 2:
        raise ValueError(f"PFM writes (H, W) grey images, got shape {image.shape}")
    rows = np.ascontiguousarray(image[::-1], dtype="<f4")
    header = f"Pf\n{image.shape[1]} {image.shape[0]}\n-1\n".encode("ascii")
    with atomic_path(path) as tmp:
        tmp.write_bytes(header + rows.tobytes())
    return Path(path)


def read_pfm(path: str | Path) -> np.ndarray:
    """Reads a grey PFM as (H, W) float32, top row first.

    Raises:
        InputError: the file is missing, not a grey PFM, or shorter than its header says.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "file is missing")
    data = path.read_bytes()
    header = _HEADER.match(data)
    if header is None:
        raise InputError(path, "not a PFM file (expected 'Pf', width, height and scale)")
    kind, width, height, scale = header.groups()
    if kind != b"Pf":
        raise InputError(path, "colour PFM (PF); expected a grey disparity map (Pf)")
    try:
        little_endian = float(scale) < 0
    except ValueError:
        raise InputError(path, f"PFM scale {scale.decode(errors='replace')!r} is not a number") from None
    width, height = int(width), int(height)
    payload = data[header.end():]
    if len(payload) != 4 * width * height:
        raise InputError(path, f"PFM holds {len(payload)} bytes of pixels, {width}x{height} needs {4 * width * height}")
    rows = np.frombuffer(payload, dtype="<f4" if little_endian else ">f4").reshape(height, width)
    return rows[::-1].astype(np.float32)
