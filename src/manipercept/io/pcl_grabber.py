"""Recordings in the layout of PCL's ImageGrabber (TIFF mode).

::

    DIR/tiff/<stem>_rgb.tiff     RGB8
    DIR/tiff/<stem>_depth.tiff   uint16 depth, registered to the colour image
    DIR/intrinsics/<stem>.xml    PCL intrinsics XML (<rgb>, <depth>, z_multiplication_factor)
    DIR/pcd/<stem>.pcd           optional organised cloud PCL made from the frame

``<stem>`` is ``frame_YYYYmmddTHHMMSS.ffffff``; the stamp is read from it (PCL writes the
recorder's local time; it is read here as UTC, which keeps differences right).
"""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from manipercept.errors import InputError
from manipercept.io.depth import DepthEncoding, depth_encoding
from manipercept.io.images import read_color
from manipercept.io.intrinsics import read_pcl_grabber_xml
from manipercept.io.sequence import FileFrameSequence, FrameFiles


def stamp_from_stem(stem: str) -> float:
    """Seconds since the epoch from ``frame_20121214T142255.814212``; 0 when there is no time."""
    try:
        moment = datetime.strptime(stem.removeprefix("frame_"), "%Y%m%dT%H%M%S.%f")
    except ValueError:
        return 0.0
    return moment.replace(tzinfo=UTC).timestamp()


def read_pcl_grabber_folder(
    folder: str | Path, depth_scale: float | None = None, depth_encoding_name: str | None = None
) -> FileFrameSequence:
    """Opens a PCL ImageGrabber recording; frames are decoded when iterated.

    Every ``intrinsics/*.xml`` must give the same model, since a sequence has one camera.
    The first colour image is decoded here, because the XML has no image size.

    Args:
        folder: the recording.
        depth_scale: units per metre of the depth TIFFs, over the XML's z_multiplication_factor.
        depth_encoding_name: ``mm``, ``tum`` or ``sun_bitshift``, over the XML.

    Raises:
        InputError: no frames, a colour image without depth (or the other way round), no
            intrinsics XML, or XML files that disagree.
    """
    folder = Path(folder)
    tiff = folder / "tiff"
    colors = {p.name.removesuffix("_rgb.tiff"): p for p in sorted(tiff.glob("*_rgb.tiff"))}
    depths = {p.name.removesuffix("_depth.tiff"): p for p in sorted(tiff.glob("*_depth.tiff"))}
    for stem in sorted(colors.keys() ^ depths.keys()):
        missing, present = ("depth", colors) if stem in colors else ("rgb", depths)
        raise InputError(present[stem], f"frame {stem!r} has no {stem}_{missing}.tiff")
    if not colors:
        raise InputError(tiff, "no frames (expected <stem>_rgb.tiff and <stem>_depth.tiff)")

    xml_files = sorted((folder / "intrinsics").glob("*.xml"))
    if not xml_files:
        raise InputError(folder / "intrinsics", "no intrinsics XML (expected intrinsics/<stem>.xml)")
    height, width = read_color(next(iter(colors.values()))).shape[:2]
    intrinsics, xml_scale = read_pcl_grabber_xml(xml_files[0], width, height)
    for path in xml_files[1:]:
        other, other_scale = read_pcl_grabber_xml(path, width, height)
        if not np.array_equal(other.K, intrinsics.K) or other_scale != xml_scale:
            raise InputError(path, f"intrinsics differ from {xml_files[0].name}; one camera model per sequence")

    files = [FrameFiles(stem, colors[stem], depths[stem], stamp_from_stem(stem)) for stem in sorted(colors)]
    streams = [
        {"name": "tiff/*_rgb.tiff", "type": "RGB8", "count": len(colors)},
        {"name": "tiff/*_depth.tiff", "type": "uint16 depth", "count": len(depths)},
        {"name": "intrinsics/*.xml", "type": "PCL intrinsics", "count": len(xml_files)},
        {"name": "pcd/*.pcd", "type": "organised cloud", "count": len(list((folder / "pcd").glob("*.pcd")))},
    ]
    encoding = depth_encoding("--depth-encoding/--depth-scale", DepthEncoding(xml_scale), depth_encoding_name,
                              depth_scale)
    return FileFrameSequence("pcl-grabber", folder, intrinsics, encoding, files, streams, has_stamps=True)
