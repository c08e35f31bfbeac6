"""Dense disparity by semi-global matching (OpenCV StereoSGBM), full frame or one region.

Images are a rectified pair: a point at left pixel (u, v) is seen at right pixel (u - d, v),
d > 0. Disparities are float32 pixels. The region variant matches only the rows of a detection
box and only the disparity range a prior allows, which is what makes dense matching cheap
enough to run per object on 2048 x 2048 frames.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated, Literal

import cv2
import numba
import numpy as np

from manipercept.core.config import ConfigRule, Range

_SGBM_MODES = {"sgbm": cv2.StereoSGBM_MODE_SGBM, "3way": cv2.StereoSGBM_MODE_SGBM_3WAY,
               "hh": cv2.StereoSGBM_MODE_HH, "hh4": cv2.StereoSGBM_MODE_HH4}
SGBMMode = Literal["sgbm", "3way", "hh", "hh4"]
DenseFill = Literal["wls", "none"]


@dataclass(frozen=True)
class SGBMConfig:
    """Semi-global matching and its filters.

    Attributes:
        block_size: matched block side in pixels (odd). 3 measured best: the cube's centroid
            (mean error 0.34 mm at 1024 px against 0.45 with block 5) and Middlebury bad-2.
        mode: "sgbm" (5 directions), "3way" (3 directions; as accurate here and the fastest),
            "hh" (8 directions, full-size cost volume: 0.03 mm better, 2.7x slower at 2048 px)
            or "hh4".
        p1, p2: smoothness penalties per grey pixel of the block (OpenCV's sample values
            8 and 32); the matcher gets p * block_size**2.
        uniqueness_ratio: percent by which the best cost must beat the second best.
        disp12_max_diff: SGBM's own left-right check, integer pixels (< 0 disables).
        pre_filter_cap: clip of the x-derivative prefilter.
        speckle_window_px: largest connected blob of disparities, in pixels, that is
            dropped as a speckle (0 disables).
        speckle_range_px: disparity variation within one connected blob, pixels.
        left_right_check: also match the right view and drop pixels whose two disparities
            differ by more than ``left_right_tolerance_px`` (occlusions, mismatches). It
            halves the cube's centroid error (no check: 0.59 mm mean at 1024 px) and the
            Middlebury error of the pixels kept, for 4 % fewer pixels; it doubles the time.
        left_right_tolerance_px: that tolerance.
    """

    block_size: Annotated[int, Range(1, 255)] = 3
    mode: SGBMMode = "3way"
    p1: Annotated[float, Range(0.0, 1000.0)] = 8.0
    p2: Annotated[float, Range(0.0, 10000.0)] = 32.0
    uniqueness_ratio: Annotated[int, Range(0, 100)] = 10
    disp12_max_diff: Annotated[int, Range(-1, 1000)] = 1
    pre_filter_cap: Annotated[int, Range(1, 63)] = 63
    speckle_window_px: Annotated[int, Range(0, 100000)] = 100
    speckle_range_px: Annotated[int, Range(0, 1000)] = 2
    left_right_check: bool = True
    left_right_tolerance_px: Annotated[float, Range(0.0, 100.0)] = 1.0

    def __post_init__(self) -> None:
        if self.block_size % 2 == 0:
            raise ConfigRule(("block_size",), f"block_size must be odd, got {self.block_size}")


@dataclass(frozen=True)
class RegionDisparity:
    """Disparity of the left image inside one region.

    Attributes:
        disparity: (h, w) float32 pixels, NaN where no disparity is valid.
        x0, y0: left-image pixel of ``disparity[0, 0]``.
    """

    disparity: np.ndarray
    x0: int
    y0: int


def make_sgbm(config: SGBMConfig, min_disparity: int, num_disparities: int) -> cv2.StereoSGBM:
    """An OpenCV matcher for grey images; ``num_disparities`` must be a multiple of 16."""
    area = config.block_size**2
    return cv2.StereoSGBM.create(
        minDisparity=int(min_disparity), numDisparities=int(num_disparities), blockSize=config.block_size,
        P1=int(config.p1 * area), P2=int(config.p2 * area), disp12MaxDiff=config.disp12_max_diff,
        preFilterCap=config.pre_filter_cap, uniquenessRatio=config.uniqueness_ratio,
        speckleWindowSize=config.speckle_window_px, speckleRange=config.speckle_range_px,
        mode=_SGBM_MODES[config.mode])


def round_up_16(value: float) -> int:
    """The smallest positive multiple of 16 not below ``value`` (StereoBM/SGBM ranges)."""
    return max(16, int(np.ceil(value / 16.0)) * 16)


def sgbm_disparity(left_grey: np.ndarray, right_grey: np.ndarray, num_disparities: int,
                   config: SGBMConfig = SGBMConfig()) -> np.ndarray:
    """(H, W) float32 left disparity in [0, num_disparities), NaN invalid.

    Args:
        left_grey, right_grey: (H, W) uint8 rectified pair.
        num_disparities: search range from 0, a multiple of 16.
        config: matcher and filters.
    """
    matcher = make_sgbm(config, 0, num_disparities)
    disparity = _to_pixels(matcher.compute(left_grey, right_grey))
    if config.left_right_check:
        # The right view's disparity is the left one of the mirrored pair, mirrored back.
        right = _to_pixels(matcher.compute(right_grey[:, ::-1].copy(), left_grey[:, ::-1].copy()))[:, ::-1]
        disparity = left_right_consistent(disparity, right, config.left_right_tolerance_px)
    return disparity


def left_right_consistent(disparity_left: np.ndarray, disparity_right: np.ndarray, tolerance_px: float) -> np.ndarray:
    """``disparity_left`` with NaN where the right view's disparity at u - d disagrees.

    Both are (H, W) float32 pixels, NaN invalid; the right view's disparity at right pixel
    u_R says which left pixel u_R + d it sees.
    """
    H, W = disparity_left.shape
    # A NaN disparity is sent far outside the image, where it cannot agree.
    columns = np.arange(W, dtype=np.float32)[None, :] - np.nan_to_num(disparity_left, nan=-1.0e6)
    u_right = np.rint(columns).astype(np.int64)
    inside = (u_right >= 0) & (u_right < W)
    rows = np.broadcast_to(np.arange(H)[:, None], (H, W))
    seen = disparity_right[rows, np.clip(u_right, 0, W - 1)]
    agree = inside & (np.abs(seen - disparity_left) <= tolerance_px)
    return np.where(agree, disparity_left, np.float32(np.nan)).astype(np.float32)


@dataclass(frozen=True)
class DenseConfig:
    """The full-frame matcher and the filter that fills its invalid pixels.

    Attributes:
        sgbm: the matcher. Its own left-right check (``disp12_max_diff``, read from the same
            cost volume) is the one used; the mirrored second pass (``left_right_check``)
            must be off, since it would double the time, and the speckle filter is off by
            default: the confidence below weighs isolated blobs down instead.
        fill: "wls": SGBM's disparities are spread over the image by confidence-weighted
            fast global smoothing (OpenCV ``ximgproc``, the solver of its
            ``DisparityWLSFilter``) guided by the left image, kept where they are
            confident, and what the smoothing does not reach takes the background
            disparity of its row (the smaller of its nearest valid neighbours); "none": SGBM's disparities as
            they are, invalid left invalid.
        wls_lambda: the smoother's regularization on its grid (OpenCV's sample value 8000 at
            full resolution; a quarter of it on the half-size grid).
        wls_sigma_color: its sensitivity to the guide's colour edges (OpenCV's sample value).
        wls_iterations: its passes (OpenCV's default is 3; 2 as accurate on Middlebury).
        smoothing_scale: the smoothing runs on a grid this many times coarser and is resized
            back: on Middlebury as accurate (fewer bad-2 pixels, not more), and a quarter of
            the smoothing's time, which on small ranges costs as much as the matching.
        confidence_radius_px: half side of the window whose disparity spread is read.
        confidence_spread_px: confidence = exp(-(spread / this)^2), spread = largest minus
            smallest valid disparity in the window (0 where invalid, and beyond 3 times
            this): SGBM's errors sit at depth discontinuities, where blocks straddle two
            surfaces.
        keep_confidence: a pixel at least this confident keeps SGBM's own (sub-pixel)
            disparity instead of the smoothed one.
        min_texture: mean absolute horizontal gradient (grey levels per pixel) over a
            matching block below which a left pixel has nothing to match (a flat or
            saturated patch): SGBM returns the range's first disparity there, a wrong
            reading of "far away", so it is made invalid before the fill.
    """

    sgbm: SGBMConfig = field(default_factory=lambda: SGBMConfig(left_right_check=False, speckle_window_px=0))
    fill: DenseFill = "wls"
    wls_lambda: Annotated[float, Range(0.0, 1000000.0)] = 2000.0
    wls_sigma_color: Annotated[float, Range(0.01, 100.0)] = 1.5
    wls_iterations: Annotated[int, Range(1, 100)] = 2
    smoothing_scale: Annotated[int, Range(1, 16)] = 2
    confidence_radius_px: Annotated[int, Range(0, 50)] = 2
    confidence_spread_px: Annotated[float, Range(0.01, 100.0)] = 1.0
    keep_confidence: Annotated[float, Range(0.0, 1.0)] = 0.9
    min_texture: Annotated[float, Range(0.0, 255.0)] = 0.5

    def __post_init__(self) -> None:
        if self.sgbm.left_right_check:
            raise ConfigRule(("sgbm.left_right_check",), "the full-frame matcher uses SGBM's own left-right check "
                             "(disp12_max_diff); set sgbm.left_right_check=False")


def dense_disparity(left: np.ndarray, right: np.ndarray, max_disparity: int,
                    config: DenseConfig = DenseConfig()) -> np.ndarray:
    """(H, W) float32 left-image disparity of a whole rectified pair, inf where invalid.

    Exactly 0 .. ``max_disparity`` is searched, at every pixel: OpenCV's matcher searches a
    multiple of 16 disparities and leaves that many columns at the left edge invalid, so the
    pair is padded on the left by that many (repeated edge) columns, and a disparity found
    above ``max_disparity`` (by more than SGBM's half-pixel interpolation) is dropped before
    the fill; one within that half pixel is clipped to ``max_disparity``.

    Args:
        left, right: (H, W, 3) uint8 RGB or (H, W) uint8 grey, the same size.
        max_disparity: largest disparity searched, pixels, 1 .. W - 1.
        config: matcher and fill.

    Raises:
        ValueError: ``max_disparity`` out of that range, or images of different sizes.
    """
    if not 1 <= max_disparity < left.shape[1]:
        raise ValueError(f"max_disparity must be 1 .. {left.shape[1] - 1} (the image width less one), "
                         f"got {max_disparity}")
    if left.shape[:2] != right.shape[:2]:
        raise ValueError(f"left image is {left.shape[1]}x{left.shape[0]}, right {right.shape[1]}x{right.shape[0]}")
    num_disparities = round_up_16(max_disparity + 1)
    pad = num_disparities  # SGBM's blind band; half a block more lies inside it

    def padded(image: np.ndarray) -> np.ndarray:
        return cv2.copyMakeBorder(to_grey(image), 0, 0, pad, 0, cv2.BORDER_REPLICATE)

    matcher = make_sgbm(config.sgbm, 0, num_disparities)
    # 1/16 px fixed point, negative = invalid (OpenCV's -16).
    fixed = np.ascontiguousarray(matcher.compute(padded(left), padded(right))[:, pad:])
    fixed[_textureless(to_grey(left), config.sgbm.block_size, config.min_texture)] = -16
    largest_fixed = 16 * max_disparity + 8  # SGBM's interpolation reaches half a pixel past
    if config.fill == "none":
        return _fixed_to_pixels(fixed, largest_fixed)
    confidence, weighted = _confidence(fixed, config, largest_fixed)
    weight, smoothed = smooth_weighted(confidence, weighted, left, config)
    return _filled_disparity(fixed, largest_fixed, confidence, weight, smoothed, np.float32(config.keep_confidence))


def _textureless(grey: np.ndarray, block_size: int, min_texture: float) -> np.ndarray:
    """(H, W) bool: pixels whose matching block's mean absolute horizontal gradient is below
    ``min_texture`` grey levels per pixel."""
    gradient = np.abs(cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=1))
    return cv2.boxFilter(gradient, -1, (block_size, block_size)) < min_texture


def _confidence(fixed: np.ndarray, config: DenseConfig, largest_fixed: int) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) float32 confidence and confidence * disparity (pixels) of SGBM's fixed point output."""
    window = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * config.confidence_radius_px + 1,) * 2)
    # Invalid pixels (-16) can raise no window's largest value, nor, read as unsigned
    # (65520), lower its smallest: no masked copies needed.
    largest = cv2.dilate(fixed, window)
    smallest = cv2.erode(fixed.view(np.uint16), window)
    inverse_spread = np.float32(1.0 / (16.0 * config.confidence_spread_px))  # per 1/16 px
    return _confidence_kernel(fixed, largest, smallest, largest_fixed, inverse_spread)


@numba.njit(cache=True)
def _confidence_kernel(fixed, largest, smallest, largest_fixed, inverse_spread):  # pragma: no cover - numba
    H, W = fixed.shape
    confidence = np.zeros((H, W), np.float32)
    weighted = np.zeros((H, W), np.float32)
    for row in range(H):
        for col in range(W):
            value = fixed[row, col]
            if value < 0 or value > largest_fixed:
                continue
            spread = (np.float32(largest[row, col]) - np.float32(smallest[row, col])) * inverse_spread
            if spread < 3.0:  # beyond, 0: no denormals to slow the steps after
                confidence[row, col] = np.exp(-spread * spread)
                weighted[row, col] = confidence[row, col] * min(value, largest_fixed - 8) * np.float32(1.0 / 16.0)
    return confidence, weighted


def smooth_weighted(confidence: np.ndarray, weighted: np.ndarray, guide: np.ndarray,
                    config: DenseConfig) -> tuple[np.ndarray, np.ndarray]:
    """Fast global smoothing of a confidence map and of confidence * disparity, guided by an image.

    smooth(c d) / smooth(c) is the disparity OpenCV's ``DisparityWLSFilter`` returns; here
    both run on a grid ``smoothing_scale`` times coarser and are resized back.

    Args:
        confidence, weighted: (H, W) float32.
        guide: (H, W, 3) or (H, W) uint8, the left image.
        config: the smoother.

    Returns:
        (H, W) float32 smoothed confidence and smoothed confidence * disparity.
    """
    H, W = confidence.shape
    grid = (max(W // config.smoothing_scale, 1), max(H // config.smoothing_scale, 1))

    def coarse(image: np.ndarray) -> np.ndarray:
        return image if grid == (W, H) else cv2.resize(image, grid, interpolation=cv2.INTER_AREA)

    def fine(image: np.ndarray) -> np.ndarray:
        return image if grid == (W, H) else cv2.resize(image, (W, H), interpolation=cv2.INTER_LINEAR)

    smoother = cv2.ximgproc.createFastGlobalSmootherFilter(coarse(guide), config.wls_lambda, config.wls_sigma_color,
                                                           0.25, config.wls_iterations)
    return fine(smoother.filter(coarse(confidence))), fine(smoother.filter(coarse(weighted)))


@numba.njit(cache=True)
def _filled_disparity(fixed, largest_fixed, confidence, weight, smoothed, keep_confidence):  # pragma: no cover
    """Confident SGBM disparities, else smoothed ones where the weight is trusted, else the row's background."""
    H, W = fixed.shape
    disparity = np.empty((H, W), np.float32)
    for row in range(H):
        for col in range(W):
            if confidence[row, col] >= keep_confidence:
                disparity[row, col] = min(fixed[row, col], largest_fixed - 8) * np.float32(1.0 / 16.0)
            elif weight[row, col] > 1.0e-3:  # less is the smoother's leak across colour edges
                disparity[row, col] = smoothed[row, col] / weight[row, col]
            else:
                disparity[row, col] = np.nan
    return _background_fill_rows(disparity)


def _fixed_to_pixels(fixed: np.ndarray, largest_fixed: int) -> np.ndarray:
    """SGBM's 1/16 px to float32 pixels, inf where invalid or beyond the range."""
    disparity = np.minimum(fixed, largest_fixed - 8).astype(np.float32) / np.float32(16.0)
    disparity[(fixed < 0) | (fixed > largest_fixed)] = np.inf
    return disparity


@numba.njit(cache=True)
def _background_fill_rows(disparity: np.ndarray) -> np.ndarray:  # pragma: no cover - numba
    """Each NaN takes the smaller of the nearest valid disparities left and right of it in its row.

    The smaller one is the farther surface: what a matcher cannot match is mostly background
    that a nearer surface hides from one of the two views. inf where a row has no valid pixel.
    """
    H, W = disparity.shape
    filled = disparity.copy()
    nearest_right = np.empty(W, np.float32)
    for row in range(H):
        value = np.float32(np.inf)
        for col in range(W - 1, -1, -1):
            if not np.isnan(disparity[row, col]):
                value = disparity[row, col]
            nearest_right[col] = value
        value = np.float32(np.inf)
        for col in range(W):
            if np.isnan(disparity[row, col]):
                filled[row, col] = min(value, nearest_right[col])
            else:
                value = disparity[row, col]
    return filled


def region_disparity(left_grey: np.ndarray, right_grey: np.ndarray, box: np.ndarray,
                     disparity_range: tuple[float, float], config: SGBMConfig = SGBMConfig()) -> RegionDisparity:
    """SGBM disparity of the left image inside ``box``, searched only within ``disparity_range``.

    Args:
        left_grey, right_grey: (H, W) uint8 rectified pair.
        box: (4,) x0, y0, x1, y1 left-image pixels (x1, y1 exclusive).
        disparity_range: (d_min, d_max) pixels expected inside the box.
        config: matcher and filters.

    Returns:
        The disparity (NaN invalid) of the box clipped to the image.
    """
    shift = max(int(np.floor(disparity_range[0])) - 1, 0)
    num_disparities = round_up_16(np.ceil(disparity_range[1]) + 2 - shift)
    # The left-right check's mirrored pass is blind on the crop's right side instead.
    pair = crop_pair(left_grey, right_grey, box, shift, num_disparities, config.block_size // 2,
                     right_margin=num_disparities if config.left_right_check else 0)
    disparity = sgbm_disparity(pair.left, pair.right, num_disparities, config)
    # A cost minimum on the search range's edge is no minimum: the match lies outside the prior,
    # or there is no texture at all (SGBM then returns the range's first disparity).
    disparity[(disparity <= 0) | (disparity >= num_disparities - 1)] = np.nan
    return pair.box_disparity(disparity + np.float32(shift))


@dataclass(frozen=True)
class CroppedPair:
    """The part of a rectified pair that a box's disparities depend on.

    ``right`` is shifted left by ``shift`` pixels against ``left``, so a disparity d of the
    full pair is d - shift in the crops. The crops have ``margin_left`` columns left of the
    box and ``margin_top`` rows above it.
    """

    left: np.ndarray
    right: np.ndarray
    shift: int
    x0: int
    y0: int
    width: int
    height: int
    margin_left: int
    margin_top: int

    def box_disparity(self, disparity: np.ndarray) -> RegionDisparity:
        """The box's part of a full-pair disparity computed on the crops."""
        rows = slice(self.margin_top, self.margin_top + self.height)
        cols = slice(self.margin_left, self.margin_left + self.width)
        return RegionDisparity(np.ascontiguousarray(disparity[rows, cols]), self.x0, self.y0)


def crop_pair(left_grey: np.ndarray, right_grey: np.ndarray, box: np.ndarray, shift: int, num_disparities: int,
              half_block: int, right_margin: int = 0) -> CroppedPair:
    """Crops a pair for matching ``box`` over disparities shift .. shift + num_disparities.

    Only the box's rows (plus half a block) are kept. The right crop is shifted left by the
    smallest disparity, so a matcher searches 0 .. num_disparities instead of 0 .. d_max; the
    left crop starts num_disparities (plus half a block) left of the box, the columns OpenCV's
    matchers leave invalid for want of right-image support. Beyond the image, edges repeat.

    Args:
        left_grey, right_grey: (H, W) uint8 rectified pair.
        box: (4,) x0, y0, x1, y1 left-image pixels; clipped to the image.
        shift: smallest disparity searched, pixels.
        num_disparities: width of the search, pixels.
        half_block: half the matcher's block side.
        right_margin: extra columns right of the box.
    """
    H, W = left_grey.shape
    x0, y0 = min(max(int(np.floor(box[0])), 0), W - 1), min(max(int(np.floor(box[1])), 0), H - 1)
    x1, y1 = max(min(int(np.ceil(box[2])), W), x0 + 1), max(min(int(np.ceil(box[3])), H), y0 + 1)
    rows = (y0 - half_block, y1 + half_block)
    cols = (x0 - num_disparities - half_block, x1 + half_block + right_margin)
    return CroppedPair(_crop(left_grey, rows, cols), _crop(right_grey, rows, (cols[0] - shift, cols[1] - shift)),
                       shift, x0, y0, x1 - x0, y1 - y0, num_disparities + half_block, half_block)


def _crop(image: np.ndarray, rows: tuple[int, int], cols: tuple[int, int]) -> np.ndarray:
    """image[rows, cols], repeating the edge pixels where the window leaves the image."""
    picked = image.take(np.arange(*rows), axis=0, mode="clip")
    return np.ascontiguousarray(picked.take(np.arange(*cols), axis=1, mode="clip"))


def _to_pixels(fixed_point: np.ndarray) -> np.ndarray:
    """SGBM's int16 disparities (1/16 px, negative = invalid) to float32 pixels, NaN invalid."""
    disparity = fixed_point.astype(np.float32) / np.float32(16.0)
    disparity[fixed_point < 0] = np.nan
    return disparity


def to_grey(image: np.ndarray) -> np.ndarray:
    """(H, W) uint8 grey of an (H, W, 3) RGB image; a grey image unchanged."""
    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image


def refine_disparity_plane(left_grey: np.ndarray, right_grey: np.ndarray, u: np.ndarray, v: np.ndarray,
                           plane: np.ndarray, iterations: int = 6) -> np.ndarray:
    """Sub-pixel refinement of a planar patch's disparity d = a u + b v + c by direct alignment.

    SGBM's 1/16-pixel disparities come from a parabola through its integer costs, which pulls
    them towards integers by up to 0.2 px ("pixel locking"): on a face seen head-on every pixel
    shares the bias, about 1 mm of depth at 0.7 m and f = 1236 px. Gauss-Newton on the
    photometric error sum (L(u, v) - g R(u - d(u, v), v) - o)^2 over the patch's pixels, with
    a gain g and offset o for the two imagers, removes it: its only interpolation is bicubic.

    Args:
        left_grey, right_grey: (H, W) uint8 rectified pair.
        u, v: (N,) pixel coordinates of the patch (away from its borders).
        plane: (3,) a, b, c from a disparity fit.
        iterations: Gauss-Newton steps.

    Returns:
        (3,) refined a, b, c; ``plane`` itself when the patch is too small or degenerate.
    """
    if len(u) < 16:
        return plane
    u0, v0 = float(u.mean()), float(v.mean())
    du, dv = u - u0, v - v0
    # Centered coordinates keep the normal equations well conditioned: d = a du + b dv + c0.
    p = np.array([plane[0], plane[1], plane[0] * u0 + plane[1] * v0 + plane[2], 1.0, 0.0])
    # Only the right-image window the patch maps into (a few pixels of slack for the steps).
    H, W = right_grey.shape
    columns = u - (p[0] * du + p[1] * dv + p[2])
    r0, r1 = max(int(v.min()) - 2, 0), min(int(v.max()) + 3, H)
    c0, c1 = max(int(np.floor(columns.min())) - 8, 0), min(int(np.ceil(columns.max())) + 9, W)
    right = right_grey[r0:r1, c0:c1].astype(np.float32)
    gradient = cv2.Sobel(right, cv2.CV_32F, 1, 0, ksize=1, scale=0.5)  # central difference
    left_values = left_grey[v.astype(np.int64), u.astype(np.int64)].astype(np.float64)
    for _ in range(iterations):
        columns = u - (p[0] * du + p[1] * dv + p[2])
        sampled, slope = _sample(right, gradient, columns - c0, v - r0)
        residual = p[3] * sampled + p[4] - left_values
        g_slope = -p[3] * slope
        J = np.column_stack([g_slope * du, g_slope * dv, g_slope, sampled, np.ones(len(u))])
        try:
            step = np.linalg.solve(J.T @ J, -(J.T @ residual))
        except np.linalg.LinAlgError:  # no texture across the patch
            return plane
        p += step
        if abs(step[2]) < 1e-4:
            break
    return np.array([p[0], p[1], p[2] - p[0] * u0 - p[1] * v0])


def _sample(image: np.ndarray, gradient: np.ndarray, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bicubic values of two float32 images at (N,) points; (N,) float64 each."""
    # remap takes maps below 32767 on a side: lay the points out in rows of 4096.
    n = len(x)
    size = -(-n // 4096) * 4096
    map_x = np.resize(x.astype(np.float32), size).reshape(-1, 4096)
    map_y = np.resize(y.astype(np.float32), size).reshape(-1, 4096)
    values, gradients = (
        cv2.remap(source, map_x, map_y, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE).ravel()[:n].astype(np.float64)
        for source in (image, gradient)
    )
    return values, gradients
