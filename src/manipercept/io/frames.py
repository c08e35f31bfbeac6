"""Frame folders laid out like Open3D's reconstruction system.

::

    DIR/intrinsics.json          Open3D PinholeCameraIntrinsic + depth_scale (units per metre,
                                 1000 when absent) and optional depth_encoding (mm, tum,
                                 sun_bitshift; see io/depth.py)
    DIR/color/<stem>.png|jpg     8-bit RGB
    DIR/depth/<stem>.png         16-bit, depth_scale units per metre (0 = no reading)
    DIR/depth/<stem>.npy         or float32 metres

Colour and depth pair by stem; frames come in sorted stem order. The layout has no time
stamps, so every frame's stamp is 0.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Literal

import numpy as np

from manipercept.core import RGBDFrame
from manipercept.errors import InputError
from manipercept.io.depth import DepthEncoding, depth_encoding
from manipercept.io.images import write_color, write_depth
from manipercept.io.intrinsics import read_camera_json, write_intrinsics_json
from manipercept.io.sequence import FileFrameSequence, FrameFiles

COLOR_SUFFIXES = (".png", ".jpg", ".jpeg")
DEPTH_SUFFIXES = (".png", ".npy")


def _files_by_stem(folder: Path, suffixes: tuple[str, ...]) -> dict[str, Path]:
    if not folder.is_dir():
        raise InputError(folder, "folder is missing")
    files: dict[str, Path] = {}
    for path in sorted(folder.iterdir()):
        # Hidden names include temporary files a killed writer may have left.
        if path.suffix.lower() not in suffixes or path.name.startswith("."):
            continue
        if path.stem in files:
            raise InputError(path, f"two files for frame {path.stem!r} ({files[path.stem].name}, {path.name})")
        files[path.stem] = path
    return files


def read_frame_folder(
    folder: str | Path, depth_scale: float | None = None, depth_encoding_name: str | None = None
) -> FileFrameSequence:
    """Opens a frame folder; frames are decoded when iterated.

    Args:
        folder: the frame folder.
        depth_scale: units per metre of the depth PNGs, over what intrinsics.json says.
        depth_encoding_name: ``mm``, ``tum`` or ``sun_bitshift``, over intrinsics.json.

    Raises:
        InputError: intrinsics.json missing or invalid, a colour image without depth (or
            the other way round), or no frames. Decoding errors are raised while iterating.
    """
    folder = Path(folder)
    intrinsics, encoding = read_camera_json(folder / "intrinsics.json")
    encoding = depth_encoding("--depth-encoding/--depth-scale", encoding, depth_encoding_name, depth_scale)
    colors = _files_by_stem(folder / "color", COLOR_SUFFIXES)
    depths = _files_by_stem(folder / "depth", DEPTH_SUFFIXES)
    for stem in sorted(colors.keys() ^ depths.keys()):
        missing, present = ("depth", colors) if stem in colors else ("color", depths)
        raise InputError(present[stem], f"frame {stem!r} has no {missing} image in {folder / missing}")
    if not colors:
        raise InputError(folder / "color", "no frames (expected color/<stem>.png and depth/<stem>.png)")
    files = [FrameFiles(stem, colors[stem], depths[stem]) for stem in sorted(colors)]
    suffixes = sorted({f.depth.suffix.lower() for f in files})
    streams = [
        {"name": "color/", "type": ",".join(sorted({f.color.suffix.lower() for f in files})), "count": len(files)},
        {"name": "depth/", "type": ",".join(suffixes), "count": len(files)},
    ]
    return FileFrameSequence("frame-folder", folder, intrinsics, encoding, files, streams, has_stamps=False)


def write_frame_folder(
    folder: str | Path,
    frames: Iterable[RGBDFrame],
    depth_scale: DepthEncoding | float = 1000.0,
    depth_format: Literal["png", "npy"] = "png",
) -> None:
    """Writes frames as a frame folder, each file atomically; intrinsics.json comes last.

    Colour is written as PNG. A frame's stem is its ``name``, or its index (``000000``)
    when the name is empty.

    Args:
        folder: created if needed.
        frames: frames sharing one camera model.
        depth_scale: units per metre of 16-bit depth PNGs (1000 = millimetres), or a whole
            ``DepthEncoding``; depths beyond the 16-bit range are written as 0 (no reading).
        depth_format: "png" (16-bit) or "npy" (float32 metres, exact).

    Raises:
        ValueError: frames with different intrinsics, a name with a path separator, or no frames.
    """
    folder = Path(folder)
    (folder / "color").mkdir(parents=True, exist_ok=True)
    (folder / "depth").mkdir(parents=True, exist_ok=True)
    intrinsics = None
    for index, frame in enumerate(frames):
        stem = frame.name or f"{index:06d}"
        if Path(stem).name != stem:
            raise ValueError(f"frame name {stem!r} is not a plain file stem")
        if intrinsics is None:
            intrinsics = frame.intrinsics
        elif not (
            np.array_equal(frame.intrinsics.K, intrinsics.K)
            and (frame.intrinsics.width, frame.intrinsics.height) == (intrinsics.width, intrinsics.height)
        ):
            raise ValueError(f"frame {stem!r} has other intrinsics than the first frame")
        write_color(folder / "color" / f"{stem}.png", frame.color)
        write_depth(folder / "depth" / f"{stem}.{depth_format}", frame.depth_image(), depth_scale)
    if intrinsics is None:
        raise ValueError("no frames to write")
    # Written last: a folder without intrinsics.json is recognisably incomplete.
    write_intrinsics_json(folder / "intrinsics.json", intrinsics, depth_scale)
