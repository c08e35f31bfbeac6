"""Single colour and depth image files: decode with checks, encode atomically.

Colour in memory is (H, W, 3) uint8 RGB; depth is (H, W) float32 metres, 0 or NaN = no
reading. On disk depth is a 16-bit PNG or TIFF that a ``DepthEncoding`` turns into metres
(``depth_scale`` units per metre, possibly bit-rotated), or a float32 ``.npy`` in metres.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from manipercept.core.files import atomic_path
from manipercept.errors import InputError
from manipercept.io.depth import DepthEncoding

DEPTH_SUFFIXES = (".png", ".tif", ".tiff", ".npy")

_JPEG_END = b"\xff\xd9"


def _decode(path: Path) -> np.ndarray:
    if not path.is_file():
        raise InputError(path, "file is missing")
    data = path.read_bytes()
    # OpenCV rejects truncated PNG and TIFF but decodes a truncated JPEG with only a
    # warning on stderr, so a JPEG must end with its end-of-image marker.
    if path.suffix.lower() in (".jpg", ".jpeg") and not data.endswith(_JPEG_END):
        raise InputError(path, "JPEG is truncated (no end-of-image marker)")
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise InputError(path, "cannot decode image (truncated or corrupt)")
    return image


def read_color(path: str | Path) -> np.ndarray:
    """Reads an 8-bit colour or grey image as (H, W, 3) uint8 RGB.

    Raises:
        InputError: the file is missing, truncated, corrupt or not 8-bit.
    """
    path = Path(path)
    image = _decode(path)
    if image.dtype != np.uint8:
        raise InputError(path, f"colour image must be 8-bit, got {image.dtype}")
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
    conversions = {3: cv2.COLOR_BGR2RGB, 4: cv2.COLOR_BGRA2RGB}
    if image.shape[2] not in conversions:
        raise InputError(path, f"colour image has {image.shape[2]} channels, expected 1, 3 or 4")
    return cv2.cvtColor(image, conversions[image.shape[2]])


def _encoding(encoding: DepthEncoding | float) -> DepthEncoding:
    return encoding if isinstance(encoding, DepthEncoding) else DepthEncoding(float(encoding))


def read_depth(path: str | Path, encoding: DepthEncoding | float = DepthEncoding()) -> np.ndarray:
    """Reads a depth image as (H, W) float32 metres.

    Args:
        path: 16-bit single-channel PNG/TIFF (decoded by ``encoding``) or float32 ``.npy``
            (metres).
        encoding: how the 16-bit formats store metres; a number is a plain ``depth_scale``
            (units per metre, 1000 = millimetres).

    Raises:
        InputError: the file is missing, truncated, corrupt, or of the wrong type or shape.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".npy":
        if not path.is_file():
            raise InputError(path, "file is missing")
        try:
            depth = np.load(path, allow_pickle=False)
        except (ValueError, OSError, EOFError) as error:
            raise InputError(path, f"cannot read .npy ({error})") from None
        if depth.dtype != np.float32:
            raise InputError(path, f"depth .npy must be float32 metres, got {depth.dtype}")
    elif suffix in DEPTH_SUFFIXES:
        raw = _decode(path)
        if raw.dtype != np.uint16:
            raise InputError(path, f"depth image must be 16-bit, got {raw.dtype}")
        depth = _encoding(encoding).decode(raw)
    else:
        raise InputError(path, f"unsupported depth file type {suffix!r} (expected {', '.join(DEPTH_SUFFIXES)})")
    if depth.ndim != 2:
        raise InputError(path, f"depth must be a single-channel image, got shape {depth.shape}")
    return depth


def write_color(path: str | Path, color: np.ndarray) -> None:
    """Writes (H, W, 3) uint8 RGB; the extension picks the format (PNG is lossless)."""
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), cv2.cvtColor(color, cv2.COLOR_RGB2BGR)):
            raise OSError(f"{path}: OpenCV could not write the image")


def depth_to_units(depth: np.ndarray, depth_scale: float) -> np.ndarray:
    """(H, W) float32 metres to uint16 units; NaN and depths beyond the uint16 range become 0."""
    return DepthEncoding(depth_scale).encode(depth)


def write_depth(path: str | Path, depth: np.ndarray, depth_scale: DepthEncoding | float = 1000.0) -> None:
    """Writes (H, W) metres as a 16-bit PNG/TIFF (``depth_scale``: units per metre, or a whole
    ``DepthEncoding``), or a float32 ``.npy``."""
    path = Path(path)
    with atomic_path(path) as tmp:
        if path.suffix.lower() == ".npy":
            np.save(tmp, depth.astype(np.float32))
        elif not cv2.imwrite(str(tmp), _encoding(depth_scale).encode(depth)):
            raise OSError(f"{path}: OpenCV could not write the image")
