"""Camera intrinsics files: Open3D ``PinholeCameraIntrinsic`` JSON and PCL ImageGrabber XML."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from manipercept.core import CameraIntrinsics
from manipercept.core.files import atomic_write_text, is_finite_number, read_json_object, read_text
from manipercept.errors import InputError
from manipercept.io.depth import DepthEncoding, depth_encoding

# How far outside the image the principal point may lie, as a fraction of the image's side: a
# cropped or off-axis sensor moves it, never by a quarter of the image.
PRINCIPAL_POINT_MARGIN = 0.25
# The lengths of OpenCV's distortion vectors (k1 k2 p1 p2 [k3 [k4 k5 k6 [s1-s4 [tx ty]]]]).
OPENCV_DISTORTION_COUNTS = (4, 5, 8, 12, 14)


def intrinsics_problem(K: np.ndarray, width: int, height: int, layout: str = "") -> str | None:
    """What makes a camera matrix unusable for an image of ``width`` x ``height``, or None.

    The one check of every camera matrix read from a file or message: finite entries, focal
    lengths fx, fy > 0, bottom row 0 0 1 (a transposed matrix, which keeps 0 0 1 in its last
    column instead, is named as such), principal point inside the image or within
    ``PRINCIPAL_POINT_MARGIN`` of it.

    Args:
        K: (3, 3) camera matrix.
        width: image width in pixels.
        height: image height in pixels.
        layout: how the file stores K, told after a transposed matrix, e.g. "column-major".

    Returns:
        One phrase naming the problem, or None.
    """
    K = np.asarray(K, dtype=np.float64)
    if not np.isfinite(K).all():
        return f"camera matrix has non-finite entries {K.tolist()}"
    if not np.array_equal(K[2], [0.0, 0.0, 1.0]):
        bottom = " ".join(f"{v:g}" for v in K[2])
        if np.array_equal(K[:, 2], [0.0, 0.0, 1.0]):
            stored = f" (expected {layout})" if layout else ""
            return f"camera matrix looks transposed: bottom row {bottom}, last column 0 0 1{stored}"
        return f"camera matrix bottom row is {bottom}, expected 0 0 1"
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    if not (fx > 0 and fy > 0):
        return f"focal lengths must be positive, got fx={fx:g}, fy={fy:g}"
    margin = PRINCIPAL_POINT_MARGIN
    if not (-margin * width <= cx <= (1 + margin) * width and -margin * height <= cy <= (1 + margin) * height):
        return (f"principal point ({cx:g}, {cy:g}) lies far outside the {width}x{height} image "
                f"(more than {margin:.0%} of its size)")
    return None


def check_intrinsics(intrinsics: CameraIntrinsics, source: str | Path, layout: str = "") -> CameraIntrinsics:
    """``intrinsics`` if ``intrinsics_problem`` finds nothing; InputError naming ``source`` otherwise."""
    problem = intrinsics_problem(intrinsics.K, intrinsics.width, intrinsics.height, layout)
    if problem is not None:
        raise InputError(source, problem)
    return intrinsics


def _number(value: object, path: Path, key: str) -> float:
    if not is_finite_number(value):
        raise InputError(path, f"{key} must be a finite number, got {value!r}")
    return float(value)


def _numbers(value: object, path: Path, key: str, count: int | None = None) -> np.ndarray:
    if not isinstance(value, list) or (count is not None and len(value) != count):
        expected = f"a list of {count} numbers" if count is not None else "a list of numbers"
        raise InputError(path, f"{key} must be {expected}, got {value!r}")
    return np.array([_number(v, path, key) for v in value])


def _size(value: object, path: Path, key: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
        raise InputError(path, f"{key} must be a positive integer, got {value!r}")
    return value


def read_intrinsics_json(path: str | Path, default_depth_scale: float = 1000.0) -> tuple[CameraIntrinsics, float]:
    """Reads Open3D's ``PinholeCameraIntrinsic`` JSON with an optional ``depth_scale`` key.

    The depth scale only; ``read_camera_json`` also gives the ``depth_encoding``.

    Returns:
        The intrinsics and the depth scale in units per metre.
    """
    intrinsics, encoding = read_camera_json(path, DepthEncoding(default_depth_scale))
    return intrinsics, encoding.depth_scale


def read_camera_json(path: str | Path, default_encoding: DepthEncoding = DepthEncoding()
                     ) -> tuple[CameraIntrinsics, DepthEncoding]:
    """Reads Open3D's ``PinholeCameraIntrinsic`` JSON with optional depth keys.

    The file holds ``width``, ``height`` and ``intrinsic_matrix``: the 9 entries of K in
    column-major order (``[fx, 0, 0, 0, fy, 0, cx, cy, 1]``), as Open3D writes them. Optional
    keys: ``depth_scale`` (depth image units per metre), ``depth_encoding`` (``mm``, ``tum``
    or ``sun_bitshift``; see ``io/depth.py``) and ``distortion`` (OpenCV k1, k2, p1, p2, k3).

    Args:
        path: the JSON file.
        default_encoding: the depth encoding when the file has neither depth key.

    Returns:
        The intrinsics and the depth encoding.

    Raises:
        InputError: the file is missing, not JSON, a key is missing or not numeric, the
            camera matrix is unusable (``intrinsics_problem``), or the depth keys contradict
            each other.
    """
    path = Path(path)
    data = read_json_object(path, "a JSON object with width, height and intrinsic_matrix")
    missing = [key for key in ("width", "height", "intrinsic_matrix") if key not in data]
    if missing:
        raise InputError(path, f"missing key(s) {', '.join(missing)}")
    K = _numbers(data["intrinsic_matrix"], path, "intrinsic_matrix", 9).reshape(3, 3, order="F")
    distortion = _numbers(data.get("distortion", [0.0] * 5), path, "distortion")
    if len(distortion) not in OPENCV_DISTORTION_COUNTS:
        *counts, last = OPENCV_DISTORTION_COUNTS
        raise InputError(path, f"distortion must hold {', '.join(map(str, counts))} or {last} OpenCV coefficients, "
                               f"got {len(distortion)}")
    encoding = depth_encoding(path, default_encoding, data.get("depth_encoding"), data.get("depth_scale"))
    width, height = _size(data["width"], path, "width"), _size(data["height"], path, "height")
    intrinsics = CameraIntrinsics(K, width, height, distortion)
    check_intrinsics(intrinsics, path, "column-major: [fx, 0, 0, 0, fy, 0, cx, cy, 1]")
    return intrinsics, encoding


def write_intrinsics_json(
    path: str | Path, intrinsics: CameraIntrinsics, depth_scale: DepthEncoding | float = 1000.0
) -> None:
    """Writes intrinsics as Open3D JSON (K column-major) plus ``depth_scale``, atomically.

    ``distortion`` is written only when the model has distortion (Open3D ignores the key),
    ``depth_encoding`` only for a bit-rotated encoding.
    """
    encoding = depth_scale if isinstance(depth_scale, DepthEncoding) else DepthEncoding(float(depth_scale))
    data: dict[str, object] = {
        "width": intrinsics.width,
        "height": intrinsics.height,
        "intrinsic_matrix": intrinsics.K.ravel(order="F").tolist(),
        "depth_scale": encoding.depth_scale,
    }
    if encoding.layout == "sun_bitshift":
        data["depth_encoding"] = "sun_bitshift"
    if intrinsics.has_distortion:
        data["distortion"] = intrinsics.distortion.tolist()
    atomic_write_text(path, json.dumps(data, indent=2) + "\n")


def read_pcl_grabber_xml(path: str | Path, width: int, height: int) -> tuple[CameraIntrinsics, float]:
    """Reads the intrinsics XML that PCL's ImageGrabber keeps beside each frame.

    The file has two top-level elements, ``<rgb>`` and ``<depth>``, each with
    ``focal_length_x/y`` and ``principal_point_x/y``; ``<depth>`` also has
    ``z_multiplication_factor`` (metres per depth unit, 0.001 by default). The ``<depth>``
    block gives the model, as PCL builds its clouds from it; the file has no image size.

    Args:
        path: the XML file.
        width: image width in pixels.
        height: image height in pixels.

    Returns:
        The intrinsics and the depth scale in units per metre (1 / z_multiplication_factor).

    Raises:
        InputError: the file is missing, not XML, lacks a depth value, or its camera is
            unusable (``intrinsics_problem``).
    """
    path = Path(path)
    text = read_text(path, "XML")
    # Two root elements are not well-formed XML: wrap them in one (after the declaration).
    if text.startswith("<?xml"):
        text = text.split("?>", 1)[1]
    try:
        depth = ET.fromstring(f"<grabber>{text}</grabber>").find("depth")
    except ET.ParseError as error:
        raise InputError(path, f"not valid XML ({error})") from None
    if depth is None:
        raise InputError(path, "no <depth> element")

    def value(tag: str, default: float | None = None) -> float:
        text = depth.findtext(tag)
        if text is None:
            if default is None:
                raise InputError(path, f"<depth><{tag}> is missing")
            return default
        try:
            return float(text)
        except ValueError:
            raise InputError(path, f"<depth><{tag}> is not a number: {text.strip()!r}") from None

    fx, fy = value("focal_length_x"), value("focal_length_y")
    cx, cy = value("principal_point_x"), value("principal_point_y")
    z_factor = value("z_multiplication_factor", 0.001)
    if z_factor <= 0:
        raise InputError(path, f"z_multiplication_factor must be positive, got {z_factor}")
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    return check_intrinsics(CameraIntrinsics(K, width, height), path), 1.0 / z_factor
