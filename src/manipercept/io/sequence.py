"""What every frame reader returns: a lazy sequence of RGB-D frames with a description."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from manipercept.core import CameraIntrinsics, RGBDFrame
from manipercept.errors import InputError
from manipercept.io.depth import DepthEncoding
from manipercept.io.images import read_color, read_depth


class FrameSequence(Protocol):
    """RGB-D frames read one at a time, in time (or name) order.

    Iterating decodes each frame when it is reached and raises ``InputError`` naming the
    file (or bag topic and message) of the first frame that cannot be read or does not
    match the intrinsics.
    """

    kind: str
    intrinsics: CameraIntrinsics

    def __len__(self) -> int: ...

    def __iter__(self) -> Iterator[RGBDFrame]: ...

    def describe(self) -> dict:
        """Plain JSON-ready summary: kind, path, frames, resolution, intrinsics, streams, ..."""
        ...


def intrinsics_summary(intrinsics: CameraIntrinsics) -> dict:
    """The numbers a person checks first: focal lengths and principal point in pixels."""
    return {"fx": intrinsics.fx, "fy": intrinsics.fy, "cx": intrinsics.cx, "cy": intrinsics.cy}


def check_sizes(
    color: np.ndarray,
    depth: np.ndarray,
    intrinsics: CameraIntrinsics,
    color_source: str | Path,
    depth_source: str | Path,
) -> None:
    """Raises InputError unless colour matches the intrinsics and depth matches colour."""
    height, width = color.shape[:2]
    if (width, height) != (intrinsics.width, intrinsics.height):
        raise InputError(
            color_source, f"colour is {width}x{height}, intrinsics say {intrinsics.width}x{intrinsics.height}"
        )
    if depth.shape != (height, width):
        raise InputError(depth_source, f"depth is {depth.shape[1]}x{depth.shape[0]}, colour is {width}x{height}")


@dataclass(frozen=True)
class FrameFiles:
    """The files of one frame on disk."""

    name: str
    color: Path
    depth: Path
    stamp: float = 0.0


class FileFrameSequence:
    """Frames stored as one colour and one depth image file each (frame folder, TUM, PCL).

    Attributes:
        kind: layout name, e.g. "frame-folder".
        root: the folder.
        intrinsics: camera model of every frame.
        depth_encoding: how the 16-bit depth images store metres (``.npy`` depth is metres).
        files: the frames' files in order.
        streams: per-stream summaries for ``describe`` (name, type, count).
        has_stamps: whether the layout records time stamps.
    """

    def __init__(
        self,
        kind: str,
        root: Path,
        intrinsics: CameraIntrinsics,
        depth_encoding: DepthEncoding,
        files: list[FrameFiles],
        streams: list[dict],
        has_stamps: bool,
    ) -> None:
        self.kind = kind
        self.root = root
        self.intrinsics = intrinsics
        self.depth_encoding = depth_encoding
        self.files = files
        self.streams = streams
        self.has_stamps = has_stamps

    @property
    def depth_scale(self) -> float:
        """Units per metre of the 16-bit depth images."""
        return self.depth_encoding.depth_scale

    def __len__(self) -> int:
        return len(self.files)

    def __iter__(self) -> Iterator[RGBDFrame]:
        return map(self.load, self.files)

    def load(self, files: FrameFiles) -> RGBDFrame:
        """Decodes one frame; raises InputError naming the file that is wrong."""
        color = read_color(files.color)
        depth = read_depth(files.depth, self.depth_encoding)
        check_sizes(color, depth, self.intrinsics, files.color, files.depth)
        return RGBDFrame(color, depth, self.intrinsics, files.stamp, files.name)

    def describe(self) -> dict:
        stamps = [f.stamp for f in self.files]
        return {
            "kind": self.kind,
            "path": str(self.root),
            "frames": len(self.files),
            "resolution": [self.intrinsics.width, self.intrinsics.height],
            "intrinsics": intrinsics_summary(self.intrinsics),
            "depth_scale": self.depth_scale,
            "depth_encoding": None if self.depth_encoding.layout == "plain" else self.depth_encoding.layout,
            "time_span": [min(stamps), max(stamps)] if self.has_stamps and stamps else None,
            "streams": self.streams,
        }
