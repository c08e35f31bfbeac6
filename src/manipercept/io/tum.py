"""TUM RGB-D benchmark folders.

::

    DIR/rgb.txt      "timestamp filename" lines, # comments; files relative to DIR
    DIR/depth.txt    the same for 16-bit depth PNGs, 5000 units per metre
    DIR/intrinsics.json  optional; else the default Freiburg model (fx = fy = 525,
                         cx = 319.5, cy = 239.5, 640x480)

Colour and depth pair by nearest time stamp, closer than ``max_difference`` (TUM's
``associate.py``); a frame's stamp is its colour image's.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from manipercept.core import CameraIntrinsics
from manipercept.core.files import read_text
from manipercept.errors import InputError
from manipercept.io.associate import associate
from manipercept.io.depth import DEPTH_ENCODINGS, depth_encoding
from manipercept.io.intrinsics import read_camera_json
from manipercept.io.sequence import FileFrameSequence, FrameFiles

TUM_DEPTH_SCALE = 5000.0
TUM_DEFAULT_INTRINSICS = CameraIntrinsics(
    np.array([[525.0, 0.0, 319.5], [0.0, 525.0, 239.5], [0.0, 0.0, 1.0]]), 640, 480
)


def read_tum_list(path: Path) -> tuple[np.ndarray, list[Path]]:
    """Reads a TUM ``timestamp filename`` list.

    Returns:
        (N,) float64 stamps in seconds and the files, resolved against the list's folder.

    Raises:
        InputError: the list is missing, not text, or a line is not ``timestamp filename``
            with a finite stamp.
    """
    stamps, files = [], []
    for number, line in enumerate(read_text(path, "a TUM list").splitlines(), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        fields = line.split()
        try:
            stamp = float(fields[0])
            files.append(path.parent / fields[1])
        except (ValueError, IndexError):
            raise InputError(path, f"line {number}: expected 'timestamp filename', got {line.strip()!r}") from None
        if not math.isfinite(stamp):
            raise InputError(path, f"line {number}: time stamp {fields[0]!r} is not a finite number of seconds")
        stamps.append(stamp)
    return np.array(stamps, dtype=np.float64), files


def read_tum_folder(
    folder: str | Path,
    max_difference: float = 0.02,
    depth_scale: float | None = None,
    depth_encoding_name: str | None = None,
) -> FileFrameSequence:
    """Opens a TUM RGB-D folder; frames are decoded when iterated.

    Args:
        folder: holds rgb.txt and depth.txt.
        max_difference: largest colour-depth stamp difference of a pair, in seconds.
        depth_scale: units per metre of the depth PNGs, over intrinsics.json and TUM's 5000.
        depth_encoding_name: ``mm``, ``tum`` or ``sun_bitshift``, over intrinsics.json.

    Raises:
        InputError: a list is missing or malformed, intrinsics.json is invalid, or no
            colour image has a depth image within ``max_difference``.
    """
    folder = Path(folder)
    rgb_stamps, rgb_files = read_tum_list(folder / "rgb.txt")
    depth_stamps, depth_files = read_tum_list(folder / "depth.txt")
    intrinsics_path = folder / "intrinsics.json"
    if intrinsics_path.exists():
        intrinsics, encoding = read_camera_json(intrinsics_path, DEPTH_ENCODINGS["tum"])
    else:
        intrinsics, encoding = TUM_DEFAULT_INTRINSICS, DEPTH_ENCODINGS["tum"]
    encoding = depth_encoding("--depth-encoding/--depth-scale", encoding, depth_encoding_name, depth_scale)
    pairs = associate(rgb_stamps, depth_stamps, max_difference)
    if not pairs:
        raise InputError(
            folder,
            f"no colour image has a depth image within {max_difference} s "
            f"({len(rgb_files)} in rgb.txt, {len(depth_files)} in depth.txt)",
        )
    files = [FrameFiles(rgb_files[i].stem, rgb_files[i], depth_files[j], float(rgb_stamps[i])) for i, j in pairs]
    streams = [
        {"name": "rgb.txt", "type": "colour images", "count": len(rgb_files)},
        {"name": "depth.txt", "type": "depth images", "count": len(depth_files)},
    ]
    return FileFrameSequence("tum", folder, intrinsics, encoding, files, streams, has_stamps=True)
