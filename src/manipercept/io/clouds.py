"""PLY and PCD point clouds through Open3D, with the header checks Open3D leaves out.

Open3D returns the full point count from a truncated binary PLY or ASCII PCD (the missing
points are garbage) and only prints a warning, so every read first parses the header and
checks the data is long enough. Open3D is imported inside the functions: it takes about a
second to load, and most users of ``manipercept.io`` read only frames.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from manipercept.core.files import atomic_path
from manipercept.errors import InputError

CLOUD_SUFFIXES = (".ply", ".pcd")

_PLY_TYPE_BYTES = {"char": 1, "uchar": 1, "short": 2, "ushort": 2, "int": 4, "uint": 4, "float": 4, "double": 8}
_PLY_TYPE_BYTES |= {"int8": 1, "uint8": 1, "int16": 2, "uint16": 2, "int32": 4, "uint32": 4, "float32": 4, "float64": 8}


@dataclass(frozen=True)
class CloudHeader:
    """What a PLY or PCD header says about the points that follow.

    Attributes:
        format: "ply" or "pcd".
        encoding: "ascii", "binary", "binary_compressed" (PCD), "binary_little_endian" or
            "binary_big_endian" (PLY).
        num_points: points in the file.
        width: organised width (PCD), else ``num_points``.
        height: organised height (PCD), else 1.
        fields: per-point field names, e.g. ("x", "y", "z", "rgb").
        point_bytes: bytes per point of binary data; None where not fixed (PLY lists).
        values_per_point: numbers per point of ASCII data; None where not fixed.
        data_offset: byte offset of the data after the header.
    """

    format: str
    encoding: str
    num_points: int
    width: int
    height: int
    fields: tuple[str, ...]
    point_bytes: int | None
    values_per_point: int | None
    data_offset: int


def _header_lines(path: Path, last_keyword: str) -> tuple[list[list[str]], int]:
    """Splits header lines up to and including the one starting with ``last_keyword``."""
    lines = []
    with path.open("rb") as file:
        for raw in iter(lambda: file.readline(4096), b""):
            words = raw.decode("ascii", errors="replace").split()
            if words and not words[0].startswith("#"):
                lines.append(words)
                if words[0] == last_keyword:
                    return lines, file.tell()
            if len(lines) > 1000:
                break
    raise InputError(
        path, f"no {last_keyword!r} line: header is truncated or the file is not a {path.suffix[1:].upper()}"
    )


def _pcd_header(path: Path) -> CloudHeader:
    lines, offset = _header_lines(path, "DATA")
    header = {words[0].upper(): words[1:] for words in lines}
    missing = [key for key in ("FIELDS", "SIZE", "WIDTH", "HEIGHT", "DATA") if not header.get(key)]
    if missing:
        raise InputError(path, f"PCD header has no {', '.join(missing)}")
    fields = tuple(header["FIELDS"])
    encoding = header["DATA"][0].lower()
    try:
        sizes = [int(v) for v in header["SIZE"]]
        counts = [int(v) for v in header.get("COUNT", ["1"] * len(fields))]
        width, height = int(header["WIDTH"][0]), int(header["HEIGHT"][0])
        num_points = int(header.get("POINTS", [width * height])[0])
    except ValueError:
        raise InputError(path, "PCD header has a SIZE, COUNT, WIDTH, HEIGHT or POINTS that is not an integer") from None
    if not (len(fields) == len(sizes) == len(counts)) or num_points != width * height:
        raise InputError(path, "PCD header is inconsistent (FIELDS/SIZE/COUNT lengths or WIDTH*HEIGHT != POINTS)")
    if encoding not in ("ascii", "binary", "binary_compressed"):
        raise InputError(path, f"unknown PCD DATA encoding {encoding!r}")
    point_bytes = sum(s * c for s, c in zip(sizes, counts))
    return CloudHeader("pcd", encoding, num_points, width, height, fields, point_bytes, sum(counts), offset)


def _ply_header(path: Path) -> CloudHeader:
    with path.open("rb") as file:
        if file.read(4) != b"ply\n":
            raise InputError(path, "not a PLY file (it must start with 'ply')")
    lines, offset = _header_lines(path, "end_header")
    elements: list[tuple[str, int, list[list[str]]]] = []
    encoding = ""
    try:
        for words in lines:
            if words[0] == "format":
                encoding = words[1]
            elif words[0] == "element":
                elements.append((words[1], int(words[2]), []))
            elif words[0] == "property":
                elements[-1][2].append(words[1:])
    except (IndexError, ValueError):
        raise InputError(path, f"bad PLY header line {' '.join(words)!r}") from None
    if encoding not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise InputError(path, f"unknown PLY format {encoding!r}")
    names = [name for name, _, _ in elements]
    if "vertex" not in names:
        raise InputError(path, "PLY has no vertex element")
    _, num_points, properties = elements[names.index("vertex")]
    unknown = [p[0] for p in properties if p[0] != "list" and p[0] not in _PLY_TYPE_BYTES]
    if unknown:
        raise InputError(path, f"unknown PLY property type {unknown[0]!r}")
    # Sizes are checked only where the vertices come first and have no list properties.
    sized = names[0] == "vertex" and all(p[0] != "list" for p in properties)
    point_bytes = sum(_PLY_TYPE_BYTES[p[0]] for p in properties) if sized else None
    values = len(properties) if sized else None
    fields = tuple(p[-1] for p in properties)
    return CloudHeader("ply", encoding, num_points, num_points, 1, fields, point_bytes, values, offset)


def read_cloud_header(path: str | Path) -> CloudHeader:
    """Parses the header of a PLY or PCD file without reading the points.

    Raises:
        InputError: the file is missing, of another type, or its header is malformed.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "file is missing")
    if path.suffix.lower() not in CLOUD_SUFFIXES:
        raise InputError(path, f"unsupported point cloud type {path.suffix!r} (expected .ply or .pcd)")
    return _pcd_header(path) if path.suffix.lower() == ".pcd" else _ply_header(path)


def _check_complete(path: Path, header: CloudHeader) -> None:
    data_bytes = path.stat().st_size - header.data_offset
    if header.encoding == "ascii":
        if header.values_per_point is None:
            return
        with path.open("rb") as file:
            file.seek(header.data_offset)
            complete = len(file.read().split()) >= header.num_points * header.values_per_point
    elif header.encoding == "binary_compressed":
        with path.open("rb") as file:
            file.seek(header.data_offset)
            sizes = file.read(8)
        complete = len(sizes) == 8 and data_bytes >= 8 + struct.unpack("<I", sizes[:4])[0]
    else:
        complete = header.point_bytes is None or data_bytes >= header.num_points * header.point_bytes
    if not complete:
        raise InputError(path, f"data is truncated: the header says {header.num_points} points")


def _read_all_points(path: Path) -> tuple[np.ndarray, np.ndarray | None, CloudHeader]:
    import open3d as o3d

    header = read_cloud_header(path)
    if header.num_points == 0:
        raise InputError(path, "cloud holds no points")
    _check_complete(path, header)
    # Open3D's own warnings would repeat what the InputError below says. Its stubs type file
    # names as os.PathLike, but it takes a str (and 0.18 takes only a str).
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        cloud = o3d.io.read_point_cloud(
            str(path), remove_nan_points=False, remove_infinite_points=False  # type: ignore[arg-type]
        )
    points = np.asarray(cloud.points)
    if len(points) != header.num_points:
        raise InputError(path, f"corrupt data: read {len(points)} of the {header.num_points} points in the header")
    colors = np.round(np.asarray(cloud.colors) * 255.0).astype(np.uint8) if cloud.has_colors() else None
    return points, colors, header


def read_cloud(path: str | Path) -> tuple[np.ndarray, np.ndarray | None]:
    """Reads the finite points of a PLY or PCD file.

    Returns:
        (N, 3) float64 points in the file's frame and (N, 3) uint8 RGB colours, or None
        when the file has no colours. Points with a NaN or infinite coordinate are dropped.

    Raises:
        InputError: the file is missing, unparsable, truncated or holds no points.
    """
    points, colors, _ = _read_all_points(Path(path))
    finite = np.isfinite(points).all(axis=1)
    return points[finite], None if colors is None else colors[finite]


def read_organized_pcd(path: str | Path) -> tuple[np.ndarray, np.ndarray | None]:
    """Reads an organised PCD as an image-shaped point map, NaNs kept.

    Returns:
        (H, W, 3) float32 points (H, W = the header's HEIGHT, WIDTH), NaN where the sensor
        had no reading, and (H, W, 3) uint8 RGB colours or None.

    Raises:
        InputError: not a PCD file, unparsable, truncated or empty.
    """
    path = Path(path)
    if path.suffix.lower() != ".pcd":
        raise InputError(path, "an organised cloud must be a .pcd file")
    points, colors, header = _read_all_points(path)
    shape = (header.height, header.width, 3)
    return points.astype(np.float32).reshape(shape), None if colors is None else colors.reshape(shape)


def write_cloud(path: str | Path, points: np.ndarray, colors: np.ndarray | None = None) -> None:
    """Writes a binary PLY (float64 coordinates) or PCD (float32 coordinates), atomically.

    Args:
        path: ``.ply`` or ``.pcd``.
        points: (N, 3) points, N > 0 (Open3D writes no empty clouds).
        colors: optional (N, 3) uint8 RGB.

    Raises:
        ValueError: another extension, no points, or colours of another length.
    """
    import open3d as o3d

    path = Path(path)
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if path.suffix.lower() not in CLOUD_SUFFIXES:
        raise ValueError(f"{path}: point clouds are written as .ply or .pcd")
    if len(points) == 0:
        raise ValueError(f"{path}: cannot write a cloud without points")
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    if colors is not None:
        if len(colors) != len(points):
            raise ValueError(f"{path}: {len(colors)} colours for {len(points)} points")
        cloud.colors = o3d.utility.Vector3dVector(np.asarray(colors, dtype=np.float64).reshape(-1, 3) / 255.0)
    with atomic_path(path) as tmp:
        if not o3d.io.write_point_cloud(str(tmp), cloud):  # type: ignore[arg-type]  # str is right: see above
            raise OSError(f"{path}: Open3D could not write the cloud")
