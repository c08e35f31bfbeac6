"""rosbag2 recordings (sqlite3 or MCAP storage) and bare ``.mcap`` / ``.db3`` files, via rosbags.

Decodes ``sensor_msgs/msg/Image`` (rgb8, bgr8, rgba8, bgra8, mono8 colour; 16UC1 / mono16
millimetre and 32FC1 metre depth), ``sensor_msgs/msg/CameraInfo`` and
``sensor_msgs/msg/PointCloud2``. RGB-D frames pair a colour and a depth topic by nearest
header stamp (TUM's association rule); intrinsics come from the first CameraInfo message.
Messages are deserialized with the ROS 2 Humble type store; these message types have the
same layout in every ROS 2 release.
"""

from __future__ import annotations

import functools
import os
import sqlite3
import struct
import tempfile
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
from rosbags.rosbag2 import Reader, ReaderError, StoragePlugin, Writer
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

from manipercept.core import CameraIntrinsics, RGBDFrame
from manipercept.errors import InputError
from manipercept.io.associate import associate
from manipercept.io.depth import DepthEncoding
from manipercept.io.images import depth_to_units
from manipercept.io.intrinsics import intrinsics_problem
from manipercept.io.sequence import check_sizes, intrinsics_summary

IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
POINT_CLOUD2 = "sensor_msgs/msg/PointCloud2"
BAG_SUFFIXES = (".mcap", ".db3")

COLOR_TOPIC = "/camera/color/image_raw"
DEPTH_TOPIC = "/camera/depth/image_raw"
CAMERA_INFO_TOPIC = "/camera/color/camera_info"
CAMERA_FRAME_ID = "camera_color_optical_frame"

# encoding -> (channels, conversion to RGB or None)
_COLOR_ENCODINGS = {
    "rgb8": (3, None),
    "bgr8": (3, cv2.COLOR_BGR2RGB),
    "rgba8": (4, cv2.COLOR_RGBA2RGB),
    "bgra8": (4, cv2.COLOR_BGRA2RGB),
    "mono8": (1, cv2.COLOR_GRAY2RGB),
}
# encoding -> (pixel type, units per metre)
_DEPTH_ENCODINGS = {"16UC1": ("u2", 1000.0), "mono16": ("u2", 1000.0), "32FC1": ("f4", 1.0)}
# sensor_msgs/msg/PointField datatype -> numpy type
_POINT_FIELD_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
_STORAGE = {".mcap": "mcap", ".db3": "sqlite3"}


@functools.cache
def _typestore() -> Typestore:
    return get_typestore(Stores.ROS2_HUMBLE)


# --- message decoding (raise ValueError; the bag readers add the topic and index) ---


def _stamp(msg: Any) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def _pixels(msg: Any, pixel_type: str, channels: int) -> np.ndarray:
    """(H, W, C) copy of an Image's pixels, with row padding and byte order handled."""
    dtype = np.dtype(pixel_type).newbyteorder(">" if msg.is_bigendian else "<")
    row_bytes = msg.width * channels * dtype.itemsize
    data = np.asarray(msg.data, dtype=np.uint8)
    if msg.step < row_bytes or len(data) < msg.step * msg.height:
        raise ValueError(
            f"{msg.encoding} image data is {len(data)} bytes with step {msg.step}, "
            f"expected {msg.height} rows of {row_bytes} bytes"
        )
    rows = data[: msg.step * msg.height].reshape(msg.height, msg.step)[:, :row_bytes]
    return np.array(rows).view(dtype).reshape(msg.height, msg.width, channels)


def decode_color(msg: Any) -> np.ndarray:
    """``sensor_msgs/msg/Image`` in a colour or grey encoding to (H, W, 3) uint8 RGB."""
    if msg.encoding not in _COLOR_ENCODINGS:
        raise ValueError(f"colour encoding {msg.encoding!r} not supported (expected {', '.join(_COLOR_ENCODINGS)})")
    channels, conversion = _COLOR_ENCODINGS[msg.encoding]
    pixels = _pixels(msg, "u1", channels)
    return pixels if conversion is None else cv2.cvtColor(pixels, conversion)


def decode_depth(msg: Any) -> np.ndarray:
    """``sensor_msgs/msg/Image`` in 16UC1 / mono16 (mm) or 32FC1 (m) to (H, W) float32 metres."""
    if msg.encoding not in _DEPTH_ENCODINGS:
        raise ValueError(f"depth encoding {msg.encoding!r} not supported (expected {', '.join(_DEPTH_ENCODINGS)})")
    pixel_type, units_per_metre = _DEPTH_ENCODINGS[msg.encoding]
    return _pixels(msg, pixel_type, 1)[..., 0].astype(np.float32) / np.float32(units_per_metre)


def decode_camera_info(msg: Any) -> CameraIntrinsics:
    """``sensor_msgs/msg/CameraInfo`` to intrinsics (K row-major; D as OpenCV coefficients)."""
    K = np.asarray(msg.k, dtype=np.float64).reshape(3, 3)
    if not K.any():
        raise ValueError("CameraInfo K is all zeros (camera not calibrated)")
    distortion = np.asarray(msg.d, dtype=np.float64)
    if distortion.any() and msg.distortion_model not in ("plumb_bob", "rational_polynomial"):
        raise ValueError(f"distortion model {msg.distortion_model!r} not supported (plumb_bob, rational_polynomial)")
    problem = intrinsics_problem(K, msg.width, msg.height, "row-major, as ROS stores K")
    if problem is not None:
        raise ValueError(f"CameraInfo K: {problem}")
    return CameraIntrinsics(K, msg.width, msg.height, distortion if len(distortion) else np.zeros(5))


def decode_point_cloud2(msg: Any, remove_nan: bool = True) -> np.ndarray:
    """``sensor_msgs/msg/PointCloud2`` x, y, z fields to (N, 3) float64 points in its frame.

    Any ``point_step``, ``row_step`` padding, byte order and numeric field type is read; other
    fields are skipped. Organised clouds come row by row (N = height * width).

    Args:
        msg: the message.
        remove_nan: drop points with a NaN or infinite coordinate (otherwise kept in place).
    """
    fields = {f.name: f for f in msg.fields}
    missing = [name for name in "xyz" if name not in fields]
    if missing:
        raise ValueError(f"PointCloud2 has no {', '.join(missing)} field (fields: {', '.join(fields) or 'none'})")
    if any(fields[name].datatype not in _POINT_FIELD_TYPES for name in "xyz"):
        raise ValueError("PointCloud2 x, y, z fields have an unknown datatype")
    order = ">" if msg.is_bigendian else "<"
    point_type = np.dtype(
        {
            "names": list("xyz"),
            "formats": [order + _POINT_FIELD_TYPES[fields[name].datatype] for name in "xyz"],
            "offsets": [fields[name].offset for name in "xyz"],
            "itemsize": msg.point_step,
        }
    )
    row_bytes = msg.width * msg.point_step
    data = np.asarray(msg.data, dtype=np.uint8)
    if msg.row_step < row_bytes or len(data) < msg.row_step * msg.height:
        raise ValueError(f"PointCloud2 data is {len(data)} bytes, expected {msg.height} rows of {row_bytes} bytes")
    rows = data[: msg.row_step * msg.height].reshape(msg.height, msg.row_step)[:, :row_bytes]
    records = np.array(rows).view(point_type).reshape(-1)
    points = np.column_stack([records[name] for name in "xyz"]).astype(np.float64)
    return points[np.isfinite(points).all(axis=1)] if remove_nan else points


# --- reading bags ---


def _source(path: Path, topic: str, index: int) -> str:
    return f"{path} topic {topic} message {index}"


@contextmanager
def _reading(path: Path) -> Iterator[Reader]:
    """Opens a bag; rosbags' errors, also those raised while reading messages, become InputError."""
    if not path.exists():
        raise InputError(path, "file is missing")
    try:
        with Reader(path) as reader:
            yield reader
    except (ReaderError, SerdeError, sqlite3.DatabaseError, OSError, EOFError, struct.error,
            UnicodeDecodeError) as error:  # rosbags reads metadata.yaml as UTF-8 text
        # Some messages (YAML parse errors) span lines; the CLI prints one.
        raise InputError(path, f"cannot read bag ({' '.join(str(error).split())})") from None


def _messages(reader: Reader, topics: Iterable[str] = (), msgtype: str | None = None) -> Iterator[tuple]:
    """Messages on ``topics`` (or of ``msgtype``) in record order; none if no connection matches.

    rosbags reads every connection when given an empty list, hence the explicit check.
    """
    topics = set(topics)
    connections = [c for c in reader.connections if c.topic in topics or c.msgtype == msgtype]
    return reader.messages(connections) if connections else iter(())


def _decoded(raw: bytes, msgtype: str, decode: Callable[[Any], Any], source: str) -> Any:
    try:
        return decode(_typestore().deserialize_cdr(raw, msgtype))
    except (SerdeError, ValueError, IndexError, struct.error) as error:
        raise InputError(source, f"cannot decode {msgtype} ({error})") from None


def _storage(path: Path) -> str:
    files = [path] if path.is_file() else sorted(path.iterdir())
    return next((_STORAGE[f.suffix] for f in files if f.suffix in _STORAGE), "unknown")


def _summary(reader: Reader, path: Path) -> dict:
    if reader.message_count == 0:
        raise InputError(path, "bag holds no messages")
    return {
        "kind": "rosbag2",
        "storage": _storage(path),
        "path": str(path),
        "messages": reader.message_count,
        "time_span": [reader.start_time * 1e-9, (reader.end_time - 1) * 1e-9],
        "streams": [
            {"name": topic, "type": info.msgtype, "count": info.msgcount}
            for topic, info in sorted(reader.topics.items())
        ],
    }


def describe_bag(path: str | Path) -> dict:
    """Kind, storage, topics with types and counts, and recorded time span of a bag.

    Raises:
        InputError: the bag is missing, unreadable (truncated, corrupt) or empty.
    """
    path = Path(path)
    with _reading(path) as reader:
        return _summary(reader, path)


def _choose(
    path: Path, what: str, option: str, requested: str | None, candidates: list[str], streams: list[dict]
) -> str:
    """The topic for one role (``what``): the requested one, or the only candidate."""
    listing = ", ".join(f"{s['name']} ({s['type']}, {s['count']})" for s in streams)
    if requested is not None:
        if requested not in {s["name"] for s in streams}:
            raise InputError(path, f"no topic {requested!r}; available: {listing}")
        if requested not in candidates:
            others = ", ".join(candidates) or "none"
            raise InputError(path, f"topic {requested!r} is not a {what} topic; {what} topics: {others}")
        return requested
    if len(candidates) == 1:
        return candidates[0]
    if not candidates:
        raise InputError(path, f"no {what} topic; available: {listing}")
    flag = "--" + option.replace("_", "-")
    raise InputError(path, f"several {what} topics ({', '.join(candidates)}); choose one with {flag} "
                           f"(open_frames: {option}=)")


@dataclass
class _ImageTopic:
    encoding: str
    stamps: list[float] = field(default_factory=list)


def _index_images(reader: Reader, path: Path) -> dict[str, _ImageTopic]:
    """Encoding and header stamps of every Image topic (one pass, no pixel decoding)."""
    topics: dict[str, _ImageTopic] = {}
    seen: Counter[str] = Counter()
    for connection, _, raw in _messages(reader, msgtype=IMAGE):
        source = _source(path, connection.topic, seen[connection.topic])
        encoding, stamp = _decoded(raw, IMAGE, lambda m: (m.encoding, _stamp(m)), source)
        topics.setdefault(connection.topic, _ImageTopic(encoding)).stamps.append(stamp)
        seen[connection.topic] += 1
    return topics


class BagFrames:
    """RGB-D frames of a bag: a colour and a depth Image topic paired by stamp.

    Iterating reads the two topics once, in recorded order, and decodes each frame when
    both of its messages have been read.

    Attributes:
        kind: "rosbag2".
        path: the bag folder or file.
        intrinsics: from the first message of the CameraInfo topic.
        color_topic, depth_topic, camera_info_topic: the topics used.
    """

    kind = "rosbag2"

    def __init__(
        self,
        path: str | Path,
        color_topic: str | None = None,
        depth_topic: str | None = None,
        camera_info_topic: str | None = None,
        max_difference: float = 0.02,
    ) -> None:
        """Opens the bag and pairs the frames.

        Args:
            path: rosbag2 folder, or a bare ``.mcap`` / ``.db3`` file.
            color_topic: Image topic in a colour encoding; needed when there are several.
            depth_topic: Image topic in a depth encoding; needed when there are several.
            camera_info_topic: CameraInfo topic; by default the only one, or the one beside
                the colour topic (``/camera/color/camera_info`` for ``/camera/color/image_raw``).
            max_difference: largest colour-depth stamp difference of a pair, in seconds.

        Raises:
            InputError: unreadable or empty bag, an unknown or ambiguous topic, or no pairs.
        """
        self.path = Path(path)
        with _reading(self.path) as reader:
            self._summary = _summary(reader, self.path)
            streams = self._summary["streams"]
            images = _index_images(reader, self.path)
            colors = [t for t, s in images.items() if s.encoding in _COLOR_ENCODINGS]
            depths = [t for t, s in images.items() if s.encoding in _DEPTH_ENCODINGS]
            self.color_topic = _choose(self.path, "colour image", "color_topic", color_topic, colors, streams)
            self.depth_topic = _choose(self.path, "depth image", "depth_topic", depth_topic, depths, streams)
            infos = [s["name"] for s in streams if s["type"] == CAMERA_INFO and s["count"] > 0]
            siblings = [t for t in infos if t.rsplit("/", 1)[0] == self.color_topic.rsplit("/", 1)[0]]
            if camera_info_topic is None and len(siblings) == 1:
                camera_info_topic = siblings[0]  # ROS publishes camera_info beside its image topic
            self.camera_info_topic = _choose(
                self.path, "camera info", "camera_info_topic", camera_info_topic, infos, streams
            )
            _, _, raw = next(_messages(reader, [self.camera_info_topic]))
            source = _source(self.path, self.camera_info_topic, 0)
            self.intrinsics = _decoded(raw, CAMERA_INFO, decode_camera_info, source)
        self._depth_encoding = images[self.depth_topic].encoding
        color_stamps = np.array(images[self.color_topic].stamps)
        pairs = associate(color_stamps, np.array(images[self.depth_topic].stamps), max_difference)
        # Messages are indexed in record order; frames come in header-stamp order.
        self._pairs = sorted(pairs, key=lambda pair: color_stamps[pair[0]])
        if not self._pairs:
            raise InputError(
                self.path, f"no {self.color_topic} message has a {self.depth_topic} message within {max_difference} s"
            )
        self._stamps = [float(color_stamps[c]) for c, _ in self._pairs]

    @property
    def depth_units(self) -> DepthEncoding | None:
        """How the depth messages store metres: millimetres (16UC1, mono16), None for float metres."""
        return None if _DEPTH_ENCODINGS[self._depth_encoding][0] == "f4" else DepthEncoding(1000.0)

    def depth_source(self, index: int) -> str:
        """The depth message of frame ``index``, as errors name it."""
        return _source(self.path, self.depth_topic, self._pairs[index][1])

    def __len__(self) -> int:
        return len(self._pairs)

    def __iter__(self) -> Iterator[RGBDFrame]:
        frame_of = {
            self.color_topic: {c: k for k, (c, _) in enumerate(self._pairs)},
            self.depth_topic: {d: k for k, (_, d) in enumerate(self._pairs)},
        }
        seen: Counter[str] = Counter()
        halves: dict[int, dict[str, tuple[int, bytes]]] = {}
        next_frame = 0
        with _reading(self.path) as reader:
            for connection, _, raw in _messages(reader, frame_of):
                index = seen[connection.topic]
                seen[connection.topic] += 1
                k = frame_of[connection.topic].get(index)
                if k is not None:
                    halves.setdefault(k, {})[connection.topic] = (index, raw)
                # A message recorded late completes its frame after later frames: keep order.
                while len(halves.get(next_frame, ())) == 2:
                    yield self._frame(next_frame, halves.pop(next_frame))
                    next_frame += 1

    def _frame(self, k: int, halves: dict[str, tuple[int, bytes]]) -> RGBDFrame:
        color_index, color_raw = halves[self.color_topic]
        depth_index, depth_raw = halves[self.depth_topic]
        color_source = _source(self.path, self.color_topic, color_index)
        depth_source = _source(self.path, self.depth_topic, depth_index)
        color = _decoded(color_raw, IMAGE, decode_color, color_source)
        depth = _decoded(depth_raw, IMAGE, decode_depth, depth_source)
        check_sizes(color, depth, self.intrinsics, color_source, depth_source)
        return RGBDFrame(color, depth, self.intrinsics, self._stamps[k], f"{k:06d}")

    def describe(self) -> dict:
        return {
            **self._summary,
            "frames": len(self._pairs),
            "resolution": [self.intrinsics.width, self.intrinsics.height],
            "intrinsics": intrinsics_summary(self.intrinsics),
            "depth_encoding": self._depth_encoding,
            "time_span": [self._stamps[0], self._stamps[-1]],
            "color_topic": self.color_topic,
            "depth_topic": self.depth_topic,
            "camera_info_topic": self.camera_info_topic,
        }


def read_point_clouds(
    path: str | Path, topic: str | None = None, remove_nan: bool = True
) -> Iterator[tuple[float, np.ndarray]]:
    """Yields (header stamp in seconds, (N, 3) float64 points) of a PointCloud2 topic.

    Args:
        path: rosbag2 folder or bare ``.mcap`` / ``.db3`` file.
        topic: needed when the bag has several PointCloud2 topics.
        remove_nan: drop points with a non-finite coordinate.

    Raises:
        InputError: unreadable or empty bag, unknown or ambiguous topic, undecodable message.
    """
    path = Path(path)
    with _reading(path) as reader:
        streams = _summary(reader, path)["streams"]
        clouds = [s["name"] for s in streams if s["type"] == POINT_CLOUD2]
        topic = _choose(path, "point cloud", "topic", topic, clouds, streams)
        for index, (_, _, raw) in enumerate(_messages(reader, [topic])):
            source = _source(path, topic, index)
            yield _decoded(raw, POINT_CLOUD2, lambda m: (_stamp(m), decode_point_cloud2(m, remove_nan)), source)


# --- writing bags ---


def _header(stamp_ns: int) -> Any:
    types = _typestore().types
    sec, nanosec = divmod(stamp_ns, 10**9)
    return types["std_msgs/msg/Header"](
        stamp=types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=CAMERA_FRAME_ID
    )


def _image_message(header: Any, pixels: np.ndarray, encoding: str) -> Any:
    height, width = pixels.shape[:2]
    data = np.ascontiguousarray(pixels).view(np.uint8).reshape(-1)
    return _typestore().types[IMAGE](
        header=header,
        height=height,
        width=width,
        encoding=encoding,
        is_bigendian=0,
        step=len(data) // height,
        data=data,
    )


def _camera_info_message(header: Any, intrinsics: CameraIntrinsics) -> Any:
    types = _typestore().types
    roi = types["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return types[CAMERA_INFO](
        header=header,
        height=intrinsics.height,
        width=intrinsics.width,
        distortion_model="plumb_bob",
        d=intrinsics.distortion.copy(),
        k=intrinsics.K.ravel(),
        r=np.eye(3).ravel(),
        p=np.hstack([intrinsics.K, np.zeros((3, 1))]).ravel(),
        binning_x=0,
        binning_y=0,
        roi=roi,
    )


def _frame_messages(frame: RGBDFrame, intrinsics: CameraIntrinsics, depth_encoding: str) -> dict[str, Any]:
    """The colour, depth and camera info messages of one frame, by topic."""
    size = (intrinsics.height, intrinsics.width)
    frame_depth = frame.depth_image()
    if frame.color.shape[:2] != size or frame_depth.shape != size:
        raise ValueError(
            f"frame {frame.name!r}: images do not match the {intrinsics.width}x{intrinsics.height} intrinsics"
        )
    header = _header(round(frame.stamp * 1e9))
    if depth_encoding == "16UC1":
        depth = depth_to_units(frame_depth, 1000.0).astype("<u2")
    else:
        depth = frame_depth.astype("<f4")
    return {
        COLOR_TOPIC: _image_message(header, frame.color, "rgb8"),
        DEPTH_TOPIC: _image_message(header, depth, depth_encoding),
        CAMERA_INFO_TOPIC: _camera_info_message(header, intrinsics),
    }


def write_bag(
    path: str | Path,
    frames: Iterable[RGBDFrame],
    intrinsics: CameraIntrinsics,
    storage: Literal["mcap", "sqlite3"] = "mcap",
    depth_encoding: Literal["16UC1", "32FC1"] = "16UC1",
) -> None:
    """Writes frames as a rosbag2 recording, like a camera driver would.

    Per frame: an rgb8 Image on ``COLOR_TOPIC``, a 16UC1 (millimetres) or 32FC1 (metres)
    Image on ``DEPTH_TOPIC`` and a CameraInfo on ``CAMERA_INFO_TOPIC``, all with the frame's
    stamp as header stamp and record time. The bag is written in a temporary folder beside
    ``path`` and renamed, so no half-written bag is left.

    Args:
        path: a new rosbag2 folder, or a ``.mcap`` / ``.db3`` path for a bare storage file.
        frames: frames whose images match ``intrinsics``.
        intrinsics: camera model written to CameraInfo.
        storage: "mcap" or "sqlite3".
        depth_encoding: "16UC1" (rounded to mm; NaN and out-of-range depths become 0) or "32FC1".

    Raises:
        FileExistsError: ``path`` exists.
        ValueError: no frames, a frame of another size than ``intrinsics``, or a file
            suffix that does not match ``storage``.
    """
    path = Path(path)
    plugin, suffix = {"mcap": (StoragePlugin.MCAP, ".mcap"), "sqlite3": (StoragePlugin.SQLITE3, ".db3")}[storage]
    bare = path.suffix in BAG_SUFFIXES
    if bare and path.suffix != suffix:
        raise ValueError(f"{path}: a {storage} bag file ends with {suffix}")
    if path.exists():
        raise FileExistsError(f"{path} exists already")
    store = _typestore()
    with tempfile.TemporaryDirectory(dir=path.parent, prefix=f".{path.name}.") as tmp:
        bag = Path(tmp) / path.stem
        with Writer(bag, version=Writer.VERSION_LATEST, storage_plugin=plugin) as writer:
            connections = {
                topic: writer.add_connection(topic, msgtype, typestore=store)
                for topic, msgtype in ((COLOR_TOPIC, IMAGE), (DEPTH_TOPIC, IMAGE), (CAMERA_INFO_TOPIC, CAMERA_INFO))
            }
            written = 0
            for frame in frames:
                stamp_ns = round(frame.stamp * 1e9)
                for topic, message in _frame_messages(frame, intrinsics, depth_encoding).items():
                    writer.write(connections[topic], stamp_ns, store.serialize_cdr(message, message.__msgtype__))
                written += 1
            if not written:
                raise ValueError(f"{path}: no frames to write")
        os.replace(bag / f"{bag.name}{suffix}" if bare else bag, path)
