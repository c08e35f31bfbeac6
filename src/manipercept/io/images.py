"""Single colour and depth image files: decode with checks, encode atomically.

Colour in memory is (H, W, 3) uint8 RGB; depth is (H, W) float32 metres, 0 or NaN = no
reading. On disk depth is a 16-bit PNG or TIFF that a ``DepthEncoding`` turns into metres
(``depth_scale`` units per metre, possibly bit-rotated), or a float32 ``.npy`` in metres.
"""

from __future__ import annotations

import os
import sys
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import cv2
import numpy as np

from manipercept.core.files import atomic_path
from manipercept.errors import InputError
from manipercept.io.depth import DepthEncoding

DEPTH_SUFFIXES = (".png", ".tif", ".tiff", ".npy")

_JPEG_END = b"\xff\xd9"
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# Larger than any camera image (10000 x 10000): a header that claims more is corrupt, and
# decoding it would allocate gigabytes before OpenCV notices the data is missing.
MAX_IMAGE_PIXELS = 100_000_000
# JPEG start-of-frame markers (SOF0-SOF15 but DHT C4, JPG C8 and DAC CC) hold the image size.
_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
# How libjpeg's warnings about a corrupt file begin (it decodes such a file anyway).
_JPEG_CORRUPT = ("Corrupt JPEG data", "Premature end of JPEG file")
_TO_RGB = {3: cv2.COLOR_BGR2RGB, 4: cv2.COLOR_BGRA2RGB}
_TO_GRAY = {3: cv2.COLOR_BGR2GRAY, 4: cv2.COLOR_BGRA2GRAY}


def _header_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) a PNG or JPEG header claims, None for other formats or no header."""
    if data.startswith(_PNG_SIGNATURE) and data[12:16] == b"IHDR":
        return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    if not data.startswith(b"\xff\xd8"):
        return None
    offset = 2
    # The segments before the image data: a handful, each with a 2-byte length.
    while offset + 9 <= len(data) and data[offset] == 0xFF:
        marker = data[offset + 1]
        if marker in _JPEG_SOF:
            return (int.from_bytes(data[offset + 7:offset + 9], "big"),
                    int.from_bytes(data[offset + 5:offset + 7], "big"))
        offset += 2 + int.from_bytes(data[offset + 2:offset + 4], "big")
    return None


def read_image(path: str | Path) -> np.ndarray:
    """Decodes an image file as stored: (H, W) or (H, W, C), OpenCV's channel order and dtype.

    The one decoder of every image file read: the other readers check what it returns.

    Raises:
        InputError: the file is missing, empty, truncated or corrupt, or its header claims
            more than ``MAX_IMAGE_PIXELS`` pixels.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "file is missing")
    data = path.read_bytes()
    if not data:
        raise InputError(path, "file is empty (0 bytes)")
    size = _header_size(data)
    if size is not None and size[0] * size[1] > MAX_IMAGE_PIXELS:
        raise InputError(path, f"header claims {size[0]}x{size[1]} pixels, more than the "
                               f"{MAX_IMAGE_PIXELS // 1_000_000} megapixels of any camera (corrupt header)")
    # OpenCV rejects truncated PNG and TIFF but decodes a truncated JPEG with only a
    # warning on stderr, so a JPEG must end with its end-of-image marker.
    if path.suffix.lower() in (".jpg", ".jpeg") and not data.endswith(_JPEG_END):
        raise InputError(path, "JPEG is truncated (no end-of-image marker)")
    with _native_stderr() as messages:
        try:
            image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        except cv2.error as error:  # OpenCV's own limits (pixel count, dimensions) raise
            raise InputError(path, f"cannot decode image (OpenCV: {error.err})") from None
    # libjpeg decodes corrupt data with a warning and grey blocks where the data was bad.
    corrupt = [line for line in messages if line.startswith(_JPEG_CORRUPT)]
    if image is None or image.size == 0 or corrupt:
        said = f": {(corrupt or messages)[0]}" if messages else ""
        raise InputError(path, f"cannot decode image (truncated or corrupt{said})")
    for line in messages:  # harmless warnings (libpng's about colour profiles) are passed on
        print(line, file=sys.stderr)
    return image


@contextmanager
def _native_stderr() -> Iterator[list[str]]:
    """Collects what C libraries (libpng, libjpeg) write to file descriptor 2 inside the block.

    They print their warnings and errors there, past Python; collected, they become the
    reason of one InputError instead of stray lines before it.
    """
    messages: list[str] = []
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no stderr to redirect (closed): nothing to collect
        yield messages
        return
    with tempfile.TemporaryFile() as sink:
        os.dup2(sink.fileno(), 2)
        try:
            yield messages
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            sink.seek(0)
            messages += [line.strip() for line in sink.read().decode(errors="replace").splitlines() if line.strip()]


def read_color(path: str | Path) -> np.ndarray:
    """Reads an 8-bit colour or grey image as (H, W, 3) uint8 RGB.

    Raises:
        InputError: the file cannot be decoded (``read_image``) or is not 8-bit.
    """
    path = Path(path)
    image = _eight_bit(path, read_image(path), "colour image")
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
    return cv2.cvtColor(image, _TO_RGB[image.shape[2]])


def read_gray(path: str | Path) -> np.ndarray:
    """Reads an 8-bit grey or colour image as (H, W) uint8 grey.

    Raises:
        InputError: the file cannot be decoded (``read_image``) or is not 8-bit.
    """
    path = Path(path)
    image = _eight_bit(path, read_image(path), "grey image")
    return image if image.ndim == 2 else cv2.cvtColor(image, _TO_GRAY[image.shape[2]])


def _eight_bit(path: Path, image: np.ndarray, what: str) -> np.ndarray:
    """``image`` if it is 8-bit with 1, 3 or 4 channels; InputError naming ``path`` otherwise."""
    if image.dtype != np.uint8:
        raise InputError(path, f"{what} must be 8-bit, got {image.dtype}")
    if image.ndim == 3 and image.shape[2] not in _TO_RGB:
        raise InputError(path, f"{what} has {image.shape[2]} channels, expected 1, 3 or 4")
    return image


def read_mask(path: str | Path) -> np.ndarray:
    """Reads an instance mask: (H, W) bool, True where the image is not 0.

    Args:
        path: an 8-bit grey or colour image, or a 16-bit grey one (a label image).

    Raises:
        InputError: the file cannot be decoded (``read_image``) or is of another type.
    """
    path = Path(path)
    image = read_image(path)
    if image.dtype == np.uint16 and image.ndim == 2:
        return image > 0
    image = _eight_bit(path, image, "mask (8-bit, or 16-bit grey)")
    return (image if image.ndim == 2 else cv2.cvtColor(image, _TO_GRAY[image.shape[2]])) > 0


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
        InputError: the file is missing, truncated, corrupt, or of the wrong type or shape,
            or a ``.npy`` holds negative or infinite depths.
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
        if np.any(np.isinf(depth) | (depth < 0)):
            raise InputError(path, "depth .npy has negative or infinite values (metres; 0 or NaN = no reading)")
    elif suffix in DEPTH_SUFFIXES:
        raw = read_image(path)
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
