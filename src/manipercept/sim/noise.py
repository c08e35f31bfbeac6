"""Noise models of simulated sensors: a structured-light / active-stereo depth camera and a colour imager.

Depth (:func:`apply_depth_noise`) follows what is measured on Kinect-class sensors:

- axial noise: Gaussian with sigma(z) = a + b (z - c)^2, a = 1.2 mm, b = 1.9 mm/m^2, c = 0.4 m
  (Nguyen, Izadi, Lovell 2012, "Modeling Kinect sensor noise for improved 3D reconstruction");
- lateral noise: each pixel reads the depth of a neighbour displaced by a Gaussian of
  ``lateral_sigma_px`` pixels (nearest-neighbour resampling, so no depth is invented);
- disparity quantization: depth comes from a disparity d = f b / z measured in 1/8 pixel steps;
- dropouts at depth discontinuities, on dark (low-albedo) surfaces, on surfaces seen at grazing
  incidence (angle from the depth image's own normals) and on specular surfaces (a mask);
- flying pixels: at discontinuities some pixels take a depth between foreground and background.

Colour (:func:`apply_image_noise`): shot noise (variance = gain * intensity, the Gaussian limit of
Poisson photon counts) plus Gaussian read noise, rounded and clipped to uint8.

Every part has a switch; ``enabled=False`` returns the input unchanged (as a copy). All draws go
through the ``numpy.random.Generator`` passed in. Everything is vectorised (numpy + OpenCV, no
per-pixel Python): a 640x480 depth image with every part on takes about 10 ms and its colour
image about 8 ms on one core of a shared 2-core machine; 2048x2048 about 0.3 s and 0.2 s.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Annotated

import cv2
import numpy as np

from manipercept.core.config import ConfigRule, Range, require_order


@dataclass(frozen=True)
class DepthNoiseConfig:
    """Depth-camera noise; each part can be switched off on its own.

    Attributes:
        enabled: master switch; False returns the true depth.
        axial: add Gaussian noise along the viewing ray (in z).
        axial_sigma_base_m: a in sigma(z) = a + b (z - c)^2, metres.
        axial_sigma_quadratic: b in sigma(z), metres per metre squared.
        axial_sigma_center_m: c in sigma(z), the depth of least noise, metres.
        lateral: resample each pixel at a Gaussian offset (edges wobble, surfaces keep their depth).
        lateral_sigma_px: standard deviation of that offset per axis, pixels.
        quantization: quantize the disparity d = f b / z (f = fx of K).
        baseline_m: projector-to-camera baseline b of the disparity, metres.
        subpixel_steps: disparity steps per pixel (8 = 1/8 pixel).
        edge_dropout: drop pixels at depth discontinuities.
        edge_jump_rel: a depth jump inside the neighbourhood larger than this fraction of its
            nearest depth is a discontinuity (relative, so steep but continuous surfaces far
            away are not mistaken for edges).
        edge_width_px: neighbourhood radius in pixels (1 = 3x3 window).
        edge_dropout_prob: probability that a discontinuity pixel has no reading.
        flying_pixels: give some discontinuity pixels a depth between foreground and background.
        flying_pixel_prob: probability that a discontinuity pixel is a flying pixel (taken out of
            the pixels not dropped; edge_dropout_prob + flying_pixel_prob must be <= 1).
        dark_dropout: drop pixels of dark surfaces (the pattern is not seen on low albedo).
        dark_intensity_threshold: intensity in [0, 1] (luma of the colour image) below which
            the dropout probability rises linearly from 0 ...
        dark_dropout_max_prob: ... to this probability at intensity 0.
        grazing_dropout: drop pixels of surfaces seen at grazing incidence.
        grazing_start_rad: incidence angle (between viewing ray and surface normal) where the
            dropout probability starts to rise linearly; it reaches ``grazing_dropout_max_prob``
            at 90 degrees.
        grazing_dropout_max_prob: probability at 90 degrees incidence.
        specular_dropout: drop pixels marked specular (``specular_mask`` argument).
        specular_dropout_prob: probability that a specular pixel has no reading.
        min_depth_m: readings nearer than this are dropped (sensor minimum range).
        max_depth_m: readings farther than this are dropped (sensor maximum range).
    """

    enabled: bool = True
    axial: bool = True
    axial_sigma_base_m: Annotated[float, Range(0.0, 0.1)] = 0.0012
    axial_sigma_quadratic: Annotated[float, Range(0.0, 1.0)] = 0.0019
    axial_sigma_center_m: Annotated[float, Range(0.0, 10.0)] = 0.4
    lateral: bool = True
    lateral_sigma_px: Annotated[float, Range(0.0, 10.0)] = 0.8
    quantization: bool = True
    baseline_m: Annotated[float, Range(0.001, 1.0)] = 0.075
    subpixel_steps: Annotated[int, Range(1, 256)] = 8
    edge_dropout: bool = True
    edge_jump_rel: Annotated[float, Range(0.0, 10.0)] = 0.02
    edge_width_px: Annotated[int, Range(1, 20)] = 1
    edge_dropout_prob: Annotated[float, Range(0.0, 1.0)] = 0.5
    flying_pixels: bool = True
    flying_pixel_prob: Annotated[float, Range(0.0, 1.0)] = 0.2
    dark_dropout: bool = True
    dark_intensity_threshold: Annotated[float, Range(0.0, 1.0)] = 0.12
    dark_dropout_max_prob: Annotated[float, Range(0.0, 1.0)] = 0.9
    grazing_dropout: bool = True
    grazing_start_rad: Annotated[float, Range(0.0, 1.5708)] = 1.22  # 70 degrees
    grazing_dropout_max_prob: Annotated[float, Range(0.0, 1.0)] = 1.0
    specular_dropout: bool = True
    specular_dropout_prob: Annotated[float, Range(0.0, 1.0)] = 0.6
    min_depth_m: Annotated[float, Range(0.0, 1000.0)] = 0.0
    max_depth_m: Annotated[float, Range(0.01, 1000.0)] = 100.0

    def __post_init__(self) -> None:
        require_order(self, ("min_depth_m", "max_depth_m"))
        if self.edge_dropout_prob + self.flying_pixel_prob > 1:
            raise ConfigRule(("edge_dropout_prob", "flying_pixel_prob"), "edge_dropout_prob + flying_pixel_prob "
                             f"({self.edge_dropout_prob} + {self.flying_pixel_prob}) must be at most 1")


@dataclass(frozen=True)
class ImageNoiseConfig:
    """Colour-imager noise in digital numbers (DN, 0..255).

    Attributes:
        enabled: master switch; False returns the image unchanged.
        shot_gain: shot-noise variance per DN of signal (variance = shot_gain * intensity);
            the Gaussian limit of Poisson photon noise with a conversion gain of this many DN
            per electron.
        read_sigma: standard deviation of the signal-independent read noise, DN.
    """

    enabled: bool = True
    shot_gain: Annotated[float, Range(0.0, 100.0)] = 0.3
    read_sigma: Annotated[float, Range(0.0, 255.0)] = 1.5


def axial_sigma(depth: np.ndarray, config: DepthNoiseConfig) -> np.ndarray:
    """Standard deviation (metres) of the axial noise at depth ``depth`` (metres)."""
    z = np.asarray(depth, dtype=np.float32)
    return np.float32(config.axial_sigma_base_m) + np.float32(config.axial_sigma_quadratic) * (
        z - np.float32(config.axial_sigma_center_m)
    ) ** 2


def depth_discontinuities(depth: np.ndarray, jump_rel: float, width_px: int = 1) -> np.ndarray:
    """(H, W) bool: valid pixels whose (2 width_px + 1)^2 neighbourhood spans a depth jump
    larger than ``jump_rel`` times its nearest depth.

    A pixel next to a pixel with no reading (background, out of range) counts as a
    discontinuity too: the far side of the jump is simply not measured.
    """
    z, valid = _as_depth(depth)
    z_min, z_max, next_to_none = _neighbourhood_range(z, valid, width_px)
    return valid & ((z_max - z_min > np.float32(jump_rel) * z_min) | next_to_none)


def incidence_cosine(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(H, W) float32 |cos| of the angle between each pixel's viewing ray and the surface normal.

    The normal comes from central differences of the depth image: with a = fx dz/du,
    b = fy dz/dv and the ray r = (x, y, 1), the (scaled) normal is n = (-a, -b, a x + b y + z),
    and n . r = z, so cos = z / (|n| |r|). Pixels without a reading, or next to one, get 1.
    """
    z, valid = _as_depth(depth)
    H, W = z.shape
    fx, fy, cx, cy = (float(v) for v in (K[0, 0], K[1, 1], K[0, 2], K[1, 2]))
    a = cv2.filter2D(z, -1, np.array([[-0.5 * fx, 0.0, 0.5 * fx]], np.float32), borderType=cv2.BORDER_REPLICATE)
    b = cv2.filter2D(z, -1, np.array([[-0.5 * fy], [0.0], [0.5 * fy]], np.float32), borderType=cv2.BORDER_REPLICATE)
    x = ((np.arange(W, dtype=np.float32) - np.float32(cx)) / np.float32(fx))[None, :]
    y = ((np.arange(H, dtype=np.float32) - np.float32(cy)) / np.float32(fy))[:, None]
    n_z = a * x
    n_z += b * y
    n_z += z
    norm_sq = a * a
    norm_sq += b * b
    norm_sq += n_z * n_z
    norm_sq *= x * x + y * y + np.float32(1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        cos = z / np.sqrt(norm_sq)
    # Differences across a pixel without a reading mean nothing: call those head-on. (Masks
    # are applied arithmetically: boolean indexing of a scattered mask is ten times slower.)
    no_neighbours = 1 - cv2.erode(valid.view(np.uint8), np.ones((3, 3), np.uint8))
    return np.fmax(cos, no_neighbours.astype(np.float32))  # fmax also replaces 0 / 0


def apply_depth_noise(
    depth: np.ndarray,
    color: np.ndarray | None,
    K: np.ndarray,
    rng: np.random.Generator,
    config: DepthNoiseConfig,
    specular_mask: np.ndarray | None = None,
) -> np.ndarray:
    """Turns a true depth image into what a structured-light depth camera would report.

    Steps, each switchable: dropouts of dark, grazing and specular surfaces (from the true
    image); lateral resampling; dropouts and flying pixels at discontinuities; axial noise;
    disparity quantization; range limits.

    Args:
        depth: (H, W) true depth in metres, 0 = no reading.
        color: (H, W, 3) uint8 RGB registered to the depth (for dark-surface dropouts); None
            skips that part.
        K: (3, 3) camera matrix (fx for the disparity, and the rays for the normals).
        rng: source of every random draw.
        config: which parts to apply, and how strongly.
        specular_mask: optional (H, W) bool, pixels of specular surfaces.

    Returns:
        (H, W) float32 depth in metres, 0 = no reading.
    """
    z, valid = _as_depth(depth)
    z = z.copy() if z is depth else z
    if not config.enabled:
        return z
    if config.edge_dropout_prob + config.flying_pixel_prob > 1.0 + 1e-9:
        raise ValueError("edge_dropout_prob + flying_pixel_prob must be <= 1")
    K = np.asarray(K, dtype=np.float64)
    H, W = z.shape

    # Surface properties (albedo, normal, material) come from the true image, before the
    # lateral resampling scrambles the depth gradient.
    dropped = _surface_dropouts(z, color, K, rng, config, specular_mask)

    if config.lateral and config.lateral_sigma_px > 0:
        z = _lateral_resample(z, rng, config.lateral_sigma_px)
        valid = z > 0

    # Discontinuities: one uniform draw per edge pixel decides drop / flying / untouched.
    p_edge_drop = config.edge_dropout_prob if config.edge_dropout else 0.0
    p_flying = config.flying_pixel_prob if config.flying_pixels else 0.0
    if p_edge_drop > 0 or p_flying > 0:
        z_min, z_max, next_to_none = _neighbourhood_range(z, valid, config.edge_width_px)
        jump = valid & (z_max - z_min > np.float32(config.edge_jump_rel) * z_min)
        edge = np.flatnonzero(jump | (valid & next_to_none))  # flat indices: fast on sparse masks
        draw = rng.random(edge.size)
        dropped.ravel()[edge[draw < p_edge_drop]] = True
        if p_flying > 0:
            # A flying pixel needs both sides of the jump measured.
            fly = (draw >= p_edge_drop) & (draw < p_edge_drop + p_flying) & jump.ravel()[edge]
            at = edge[fly]
            t = ((draw[fly] - p_edge_drop) / p_flying).astype(np.float32)  # uniform in [0, 1)
            low, high = z_min.ravel()[at], z_max.ravel()[at]
            z.ravel()[at] = low + t * (high - low)

    if config.axial:
        sigma = z - np.float32(config.axial_sigma_center_m)
        sigma *= sigma
        sigma *= np.float32(config.axial_sigma_quadratic)
        sigma += np.float32(config.axial_sigma_base_m)
        sigma *= standard_normal(rng, (H, W))
        z += sigma

    if config.quantization and config.subpixel_steps > 0:
        fb_steps = np.float32(K[0, 0] * config.baseline_m * config.subpixel_steps)
        with np.errstate(divide="ignore", invalid="ignore"):
            disparity_steps = np.rint(fb_steps / z)  # disparity in 1/steps pixel units
            z = fb_steps / disparity_steps
        dropped |= ~(disparity_steps > 0)  # beyond the last disparity step: no reading

    keep = valid & ~dropped
    if config.min_depth_m > 0:
        keep &= z >= np.float32(config.min_depth_m)
    keep &= z <= np.float32(config.max_depth_m)
    np.multiply(z, keep, out=z)  # no reading = 0
    return z


def _surface_dropouts(z: np.ndarray, color: np.ndarray | None, K: np.ndarray, rng: np.random.Generator,
                      config: DepthNoiseConfig, specular_mask: np.ndarray | None) -> np.ndarray:
    """(H, W) bool, pixels without a reading because of the surface: dark, grazing, specular.

    The causes are independent: keep probability = product of (1 - p_i).
    """
    keep_factors = []
    if config.dark_dropout and color is not None and config.dark_intensity_threshold > 0:
        luma: np.ndarray = cv2.cvtColor(np.ascontiguousarray(color, dtype=np.uint8), cv2.COLOR_RGB2GRAY)  # uint8
        ramp = np.clip(1.0 - np.arange(256) / (255.0 * config.dark_intensity_threshold), 0.0, 1.0)
        keep_of_level = (1.0 - config.dark_dropout_max_prob * ramp).astype(np.float32)
        keep_factors.append(np.take(keep_of_level, luma))
    if config.grazing_dropout and config.grazing_start_rad < np.pi / 2:
        start = np.float32(config.grazing_start_rad)
        # Angle beyond the start (0 below it), as a fraction of the way to 90 degrees.
        ramp = np.arccos(np.minimum(incidence_cosine(z, K), np.float32(np.cos(start))))
        ramp -= start
        ramp *= np.float32(config.grazing_dropout_max_prob / (np.pi / 2 - config.grazing_start_rad))
        keep_factors.append(np.float32(1.0) - ramp)
    if config.specular_dropout and specular_mask is not None and config.specular_dropout_prob > 0:
        specular = np.asarray(specular_mask, dtype=np.float32)
        keep_factors.append(np.float32(1.0) - np.float32(config.specular_dropout_prob) * specular)
    if not keep_factors:
        return np.zeros(z.shape, bool)
    return rng.random(z.shape, dtype=np.float32) >= functools.reduce(np.multiply, keep_factors)


def apply_image_noise(color: np.ndarray, rng: np.random.Generator, config: ImageNoiseConfig) -> np.ndarray:
    """Shot + read noise on an (H, W, 3) uint8 RGB image; returns a new uint8 image."""
    color = np.ascontiguousarray(color, dtype=np.uint8)
    if not config.enabled:
        return color.copy()
    # sigma depends only on the 8-bit level: one table lookup instead of per-pixel arithmetic.
    levels = np.arange(256, dtype=np.float32)
    sigma_of_level = np.sqrt(np.float32(config.shot_gain) * levels + np.float32(config.read_sigma) ** 2)
    noise = standard_normal(rng, color.shape)
    noise *= np.take(sigma_of_level, color)
    return cv2.add(color, noise, dtype=cv2.CV_8U)  # rounds and saturates to 0..255


def _as_depth(depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """float32 depth with NaN / inf replaced by 0, and the mask of valid (> 0) readings."""
    z = np.asarray(depth, dtype=np.float32)
    valid = z > 0
    if not np.all(np.isfinite(z)):
        valid &= np.isfinite(z)
        z = np.where(valid, z, np.float32(0.0))
    return z, valid


def _neighbourhood_range(z: np.ndarray, valid: np.ndarray, width_px: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Min and max valid depth in each (2 w + 1)^2 window, and whether the window holds a pixel
    without a reading."""
    kernel = np.ones((2 * width_px + 1, 2 * width_px + 1), np.uint8)
    z_max = cv2.dilate(z, kernel)  # no reading = 0 never wins a max over a valid depth
    z_min = cv2.erode(np.where(valid, z, np.float32(np.inf)), kernel)
    next_to_none = cv2.erode(valid.astype(np.uint8), kernel) == 0
    return z_min, z_max, next_to_none


def _lateral_resample(z: np.ndarray, rng: np.random.Generator, sigma_px: float) -> np.ndarray:
    """Each pixel reads the depth at a Gaussian offset, rounded to the nearest pixel (so no depth
    is invented). The rounded offsets are drawn directly from their discrete distribution."""
    H, W = z.shape
    table = _rounded_gaussian_table(float(sigma_px))
    source = np.take(table, rng.integers(0, table.size, size=(H, W, 2), dtype=np.uint16))
    source += _pixel_grid(H, W)
    # An int16 (x, y) map selects nearest-neighbour remapping; borders clamp.
    return cv2.remap(z, source, None, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)


@functools.lru_cache(maxsize=8)
def _rounded_gaussian_table(sigma: float, size: int = 65536) -> np.ndarray:
    """int16 lookup table: entry i = round(sigma * n) for the normal quantile n of (i + 0.5) / size."""
    from scipy.special import ndtri

    table = np.rint(sigma * ndtri((np.arange(size) + 0.5) / size)).astype(np.int16)
    table.flags.writeable = False
    return table


@functools.lru_cache(maxsize=8)
def _pixel_grid(height: int, width: int) -> np.ndarray:
    """(H, W, 2) int16 (u, v) of every pixel."""
    u, v = np.meshgrid(np.arange(width, dtype=np.int16), np.arange(height, dtype=np.int16))
    grid = np.stack([u, v], axis=-1)
    grid.flags.writeable = False
    return grid


def standard_normal(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """float32 standard normal draws by the Box-Muller transform of ``rng`` uniforms.

    Exact in distribution (tails end near 5.8 sigma, the float32 resolution of the uniforms) and
    about 2.5x faster than ``Generator.standard_normal``, which matters for per-pixel noise.
    """
    n = int(np.prod(shape))
    half = (n + 1) // 2
    u = rng.random(2 * half, dtype=np.float32)
    radius = np.sqrt(np.float32(-2.0) * np.log1p(-u[:half]))
    angle = u[half:] * np.float32(2.0 * np.pi)
    out = np.empty(2 * half, np.float32)
    np.multiply(radius, np.cos(angle), out=out[:half])
    np.multiply(radius, np.sin(angle), out=out[half:])
    return out[:n].reshape(shape)
