"""Reading and writing sensor data: frame folders, TUM RGB-D, PCL recordings, rosbag2 / MCAP,
PLY / PCD clouds and intrinsics files.

Every reader rejects bad input with ``manipercept.errors.InputError(path, problem)``; every
writer writes to a temporary file beside the target and renames it.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from manipercept.errors import InputError
from manipercept.io.associate import associate
from manipercept.io.bag import (
    BAG_SUFFIXES,
    BagFrames,
    decode_camera_info,
    decode_color,
    decode_depth,
    decode_point_cloud2,
    describe_bag,
    read_point_clouds,
    write_bag,
)
from manipercept.io.clouds import (
    CloudHeader,
    read_cloud,
    read_cloud_header,
    read_organized_pcd,
    write_cloud,
)
from manipercept.io.depth import DEPTH_ENCODINGS, DepthEncoding, DepthFinding, check_depth
from manipercept.io.frames import read_frame_folder, write_frame_folder
from manipercept.io.images import read_color, read_depth, write_color, write_depth
from manipercept.io.intrinsics import read_intrinsics_json, read_pcl_grabber_xml, write_intrinsics_json
from manipercept.io.pcl_grabber import read_pcl_grabber_folder
from manipercept.io.sequence import FileFrameSequence, FrameSequence
from manipercept.io.tum import read_tum_folder


def is_bag(path: Path) -> bool:
    """A rosbag2 folder (metadata.yaml) or a bare .mcap / .db3 file."""
    return (path.is_dir() and (path / "metadata.yaml").is_file()) or (path.is_file() and path.suffix in BAG_SUFFIXES)


# (what the layout looks like, how to recognise it, how to open it), tried in order; a TUM
# folder may also hold an intrinsics.json, so it is recognised by rgb.txt first.
_LAYOUTS: tuple[tuple[str, Callable[[Path], bool], Callable[..., FrameSequence]], ...] = (
    ("a TUM RGB-D folder (rgb.txt, depth.txt)", lambda p: (p / "rgb.txt").is_file(), read_tum_folder),
    (
        "a frame folder (intrinsics.json, color/, depth/)",
        lambda p: (p / "color").is_dir() or (p / "intrinsics.json").is_file(),
        read_frame_folder,
    ),
    ("a PCL grabber folder (tiff/, intrinsics/)", lambda p: (p / "tiff").is_dir(), read_pcl_grabber_folder),
    ("a rosbag2 folder (metadata.yaml) or a .mcap / .db3 file", is_bag, BagFrames),
)


def open_frames(
    path: str | Path, depth_scale: float | None = None, depth_encoding: str | None = None, **options
) -> FrameSequence:
    """Opens RGB-D frames in whichever layout ``path`` has; frames decode lazily.

    Args:
        path: frame folder, TUM folder, PCL grabber folder, rosbag2 folder or .mcap/.db3 file.
        depth_scale: units per metre of 16-bit depth files, over what the layout says
            (not for bags, whose 16UC1 / 32FC1 encodings fix the unit).
        depth_encoding: ``mm``, ``tum`` or ``sun_bitshift`` (see ``io/depth.py``), likewise.
        **options: passed to the layout's reader, e.g. ``max_difference`` (TUM, bags) or
            ``color_topic``, ``depth_topic``, ``camera_info_topic`` (bags).

    Raises:
        InputError: the path is missing, its layout is unknown, or its reader rejects it.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(path, "no such file or folder")
    depth_options = {} if depth_scale is None and depth_encoding is None else {
        "depth_scale": depth_scale, "depth_encoding_name": depth_encoding}
    for _, recognise, open_layout in _LAYOUTS:
        if recognise(path):
            if depth_options and open_layout is BagFrames:
                raise InputError("--depth-scale/--depth-encoding", f"{path} is a bag: its 16UC1 (mm) and 32FC1 "
                                 "(m) depth messages carry their unit")
            topics = sorted(key for key in options if key.endswith("_topic"))
            if topics and open_layout is not BagFrames:
                raise InputError(path, f"is not a bag: {', '.join(topics)} only apply to bags")
            return open_layout(path, **depth_options, **options)
    expected = "; ".join(description for description, _, _ in _LAYOUTS)
    raise InputError(path, f"unknown layout, expected {expected}")


__all__ = [
    "BagFrames",
    "DEPTH_ENCODINGS",
    "CloudHeader",
    "DepthEncoding",
    "DepthFinding",
    "FileFrameSequence",
    "FrameSequence",
    "associate",
    "check_depth",
    "decode_camera_info",
    "decode_color",
    "decode_depth",
    "decode_point_cloud2",
    "describe_bag",
    "is_bag",
    "open_frames",
    "read_cloud",
    "read_cloud_header",
    "read_color",
    "read_depth",
    "read_frame_folder",
    "read_intrinsics_json",
    "read_organized_pcd",
    "read_pcl_grabber_folder",
    "read_pcl_grabber_xml",
    "read_point_clouds",
    "read_tum_folder",
    "write_bag",
    "write_cloud",
    "write_color",
    "write_depth",
    "write_frame_folder",
    "write_intrinsics_json",
]
