"""How integer depth images store metres, and whether decoded depth is plausible.

One decode path: every reader of 16-bit depth files (frame folders, TUM, PCL grabber) turns
stored units into metres with a ``DepthEncoding``. ``check_depth`` judges decoded depth the
way a person would, from the median of the valid pixels and from bit patterns that give a
mis-read away, and says which ``depth_scale`` or ``depth_encoding`` would fit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal, get_args

import numpy as np

from manipercept.core.files import is_finite_number
from manipercept.errors import InputError

DepthEncodingName = Literal["mm", "tum", "sun_bitshift"]
DEPTH_ENCODING_NAMES: tuple[str, ...] = get_args(DepthEncodingName)

# Median of the valid depth, metres. Outside PLAUSIBLE no RGB-D sensor's frame lies (they
# read 0.1-10 m, and a median needs half the image there): the check fails. Outside TYPICAL
# a frame is possible (a wall far away, a camera at the wrist) but unusual: the check warns
# when another encoding of the same values lands inside.
PLAUSIBLE_MEDIAN_M = (0.2, 8.0)
TYPICAL_MEDIAN_M = (0.3, 4.0)
# Fewer valid pixels than this say nothing about the scale.
MIN_VALID_PIXELS = 100
# Raw Kinect (v1) disparity: 11 bits, 2047 where the sensor has no reading.
KINECT_DISPARITY_INVALID = 2047
KINECT_DISPARITY_MIN_INVALID_SHARE = 0.01
_UINT16_MAX = np.iinfo(np.uint16).max
# Units per metre a 16-bit depth image can sensibly store: metres to micrometres (a smaller
# scale divides by float32 zero, a larger one leaves 6.5 cm of range).
DEPTH_SCALE_RANGE = (1.0, 1e6)


def _rotate_right_3(units: np.ndarray) -> np.ndarray:
    units = units.astype(np.uint16)  # uint16 arithmetic drops the bits shifted out
    return (units >> np.uint16(3)) | (units << np.uint16(13))


def _rotate_left_3(units: np.ndarray) -> np.ndarray:
    units = units.astype(np.uint16)
    return (units << np.uint16(3)) | (units >> np.uint16(13))


@dataclass(frozen=True)
class DepthEncoding:
    """How a 16-bit depth image stores metres.

    Attributes:
        depth_scale: stored units per metre once the bits are in place (1000 = millimetres,
            5000 = TUM RGB-D).
        layout: "plain" (the value is the depth in units) or "sun_bitshift" (SUN RGB-D:
            millimetres rotated left by 3 bits, so the low 3 bits of the file hold the top 3
            of the depth; undone before scaling).
    """

    depth_scale: float = 1000.0
    layout: Literal["plain", "sun_bitshift"] = "plain"

    def decode(self, units: np.ndarray) -> np.ndarray:
        """(H, W) uint16 stored values to (H, W) float32 metres (0 = no reading)."""
        if self.layout == "sun_bitshift":
            units = _rotate_right_3(units)
        return units.astype(np.float32) / np.float32(self.depth_scale)

    def encode(self, depth: np.ndarray) -> np.ndarray:
        """(H, W) metres to (H, W) uint16 stored values; NaN and depths beyond 16 bits become 0."""
        units = np.round(np.nan_to_num(depth.astype(np.float64) * self.depth_scale, nan=0.0))
        units[(units < 0) | (units > _UINT16_MAX)] = 0
        stored = units.astype(np.uint16)
        return _rotate_left_3(stored) if self.layout == "sun_bitshift" else stored

    def describe(self) -> str:
        """E.g. "depth_scale 5000 (TUM)" or "depth_encoding sun_bitshift"."""
        if self.layout == "sun_bitshift":
            scale = "" if self.depth_scale == 1000.0 else f", depth_scale {self.depth_scale:g}"
            return f"depth_encoding sun_bitshift{scale}"
        known = {1000.0: " (mm)", 5000.0: " (TUM)"}.get(self.depth_scale, "")
        return f"depth_scale {self.depth_scale:g}{known}"


DEPTH_ENCODINGS: dict[str, DepthEncoding] = {
    "mm": DepthEncoding(1000.0),
    "tum": DepthEncoding(5000.0),
    "sun_bitshift": DepthEncoding(1000.0, "sun_bitshift"),
}


def depth_encoding(
    source: str | Path,
    default: DepthEncoding,
    name: object = None,
    depth_scale: object = None,
) -> DepthEncoding:
    """The encoding that one level of settings (a file, the command line) makes of ``default``.

    ``name`` picks a preset (``mm``, ``tum``, ``sun_bitshift``); ``depth_scale`` then sets the
    units per metre. Neither: ``default``. A preset whose scale is its meaning (``mm``,
    ``tum``) with another ``depth_scale`` is a contradiction.

    Args:
        source: the file or option named in errors.
        default: the encoding the level overrides.
        name: a preset name or None.
        depth_scale: units per metre (within ``DEPTH_SCALE_RANGE``) or None.

    Raises:
        InputError: an unknown name, a scale outside ``DEPTH_SCALE_RANGE``, or a contradiction.
    """
    encoding = default
    if name is not None:
        if name not in DEPTH_ENCODINGS:
            raise InputError(source, f"depth_encoding must be one of {', '.join(DEPTH_ENCODING_NAMES)}, got {name!r}")
        encoding = DEPTH_ENCODINGS[str(name)]
    if depth_scale is not None:
        low, high = DEPTH_SCALE_RANGE
        if not (is_finite_number(depth_scale) and low <= depth_scale <= high):
            raise InputError(source, f"depth_scale must be a positive number of units per metre, {low:g} (metres) "
                                     f"to {high:g} (micrometres), got {depth_scale!r}")
        if name in ("mm", "tum") and depth_scale != encoding.depth_scale:
            raise InputError(source, f"depth_encoding {name} means depth_scale {encoding.depth_scale:g}, "
                                     f"got depth_scale {depth_scale:g}")
        encoding = replace(encoding, depth_scale=float(depth_scale))
    return encoding


@dataclass(frozen=True)
class DepthFinding:
    """What ``check_depth`` found wrong with one frame's depth.

    Attributes:
        severity: "error" (the depth cannot be metric as decoded) or "warning" (it is
            unusual, and another encoding of the same values would be typical).
        problem: one sentence without the file name.
    """

    severity: Literal["error", "warning"]
    problem: str


def _median(depth: np.ndarray) -> float:
    return float(np.median(depth)) if depth.size else math.nan


def _inside(value: float, bounds: tuple[float, float]) -> bool:
    return bounds[0] <= value <= bounds[1]


def check_depth(depth: np.ndarray, encoding: DepthEncoding | None) -> DepthFinding | None:
    """Judges whether decoded depth is metric, as a person looking at its numbers would.

    Failures: the median of the valid depth lies outside ``PLAUSIBLE_MEDIAN_M``; the stored
    values look like raw Kinect disparity (11 bits, at least 1 % of all pixels at 2047, the
    no-reading value); or every value is a multiple of 8 (SUN RGB-D's rotated millimetres,
    or the Kinect SDK's depth << 3) and the median is outside ``TYPICAL_MEDIAN_M``.
    Warnings: the median is plausible but not typical, and another encoding of the same
    values gives a typical one; or the multiple-of-8 pattern with a typical median.

    Args:
        depth: (H, W) float32 metres as decoded, 0 or NaN = no reading.
        encoding: how the stored 16-bit values were decoded, or None when the file held
            float metres (``.npy``, a 32FC1 message).

    Returns:
        The finding (a warning when no pixel has a reading), or None when the depth looks
        metric (or has fewer than ``MIN_VALID_PIXELS`` valid pixels to judge by).
    """
    valid = np.isfinite(depth) & (depth > 0)
    if not valid.any():
        return DepthFinding("warning", "no depth reading at all (every pixel 0 or NaN): nothing can be estimated "
                                       "in this frame")
    if valid.sum() < MIN_VALID_PIXELS:
        return None
    median = _median(depth[valid])
    alternatives: list[tuple[str, float]] = []  # (what to set, median it gives)
    rotated = False
    if encoding is None:
        # Millimetres written as float "metres" are the usual slip.
        alternatives.append(("the values look like millimetres: divided by 1000 they", median / 1000.0))
    else:
        units = encoding.encode(depth)
        stored = units[valid]
        share_invalid = float(np.mean(units == KINECT_DISPARITY_INVALID))
        if int(stored.max()) <= KINECT_DISPARITY_INVALID and share_invalid >= KINECT_DISPARITY_MIN_INVALID_SHARE:
            return DepthFinding("error", (
                f"values 0-{int(stored.max())} with {100 * share_invalid:.0f} % of the pixels at 2047: this looks "
                "like raw Kinect 11-bit disparity (2047 = no reading), not depth; convert it to depth in mm first"))
        distinct = np.count_nonzero(np.bincount(stored))  # a histogram: sorting for np.unique is 10x slower
        rotated = bool(encoding.layout == "plain" and distinct >= 16 and not np.any(stored & 7))
        for name, other in DEPTH_ENCODINGS.items():
            if other == encoding or (other.layout == "sun_bitshift" and not rotated):
                continue  # un-rotating values without the pattern gives noise
            if other.layout == encoding.layout == "plain":
                description = f"{other.describe()} instead of {encoding.depth_scale:g}"
            elif other.layout == "sun_bitshift":
                description = "depth_encoding sun_bitshift"
            else:
                description = f"depth_encoding {name}"
            alternatives.append((description, _median(other.decode(stored))))
    typical = [(text, value) for text, value in alternatives if _inside(value, TYPICAL_MEDIAN_M)]
    # The alternative nearest 1 m (in ratio) when several are typical.
    typical.sort(key=lambda item: abs(math.log(item[1])))
    suggestion = f"; {typical[0][0]} would give {typical[0][1]:.2g} m" if typical else ""
    if not _inside(median, PLAUSIBLE_MEDIAN_M):
        return DepthFinding("error", f"median depth {median:.3g} m is implausible{suggestion}")
    if rotated and typical:
        severity: Literal["error", "warning"] = "warning" if _inside(median, TYPICAL_MEDIAN_M) else "error"
        unusual = ", but" if severity == "warning" else " is unusual and"
        return DepthFinding(severity, f"median depth {median:.3g} m{unusual} every value is a multiple of 8, as in "
                                      f"SUN RGB-D's bit-rotated depth{suggestion}")
    if not _inside(median, TYPICAL_MEDIAN_M) and typical:
        return DepthFinding("warning", f"median depth {median:.3g} m is unusual for an RGB-D sensor{suggestion}")
    return None
