"""The depth and image noise models do what their documentation says, part by part."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from manipercept.sim.noise import (
    DepthNoiseConfig,
    ImageNoiseConfig,
    apply_depth_noise,
    apply_image_noise,
    axial_sigma,
    depth_discontinuities,
    incidence_cosine,
    standard_normal,
)

H, W = 240, 320
K = np.array([[300.0, 0.0, 161.3], [0.0, 310.0, 118.7], [0.0, 0.0, 1.0]])
ALL_OFF = DepthNoiseConfig(axial=False, lateral=False, quantization=False, edge_dropout=False, flying_pixels=False,
                           dark_dropout=False, grazing_dropout=False, specular_dropout=False)
GREY = np.full((H, W, 3), 128, np.uint8)


def only(**parts) -> DepthNoiseConfig:
    return dataclasses.replace(ALL_OFF, **parts)


def plane_depth(normal_camera, distance: float) -> np.ndarray:
    """Depth image of the plane n . X = distance seen by K (n towards the camera's far side)."""
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, dtype=float)], axis=-1)
    return (distance / (rays @ np.asarray(normal_camera, float))).astype(np.float32)


def step_depth(near: float = 0.6, far: float = 1.0) -> np.ndarray:
    """Background at ``far`` with a square at ``near`` in the middle."""
    z = np.full((H, W), far, np.float32)
    z[80:160, 100:220] = near
    return z


def test_everything_off_is_exact():
    rng = np.random.default_rng(0)
    z = step_depth()
    z[:5] = 0.0
    assert np.array_equal(apply_depth_noise(z, GREY, K, rng, ALL_OFF), z)
    assert np.array_equal(apply_depth_noise(z, GREY, K, rng, DepthNoiseConfig(enabled=False)), z)
    assert np.array_equal(apply_image_noise(GREY, rng, ImageNoiseConfig(enabled=False)), GREY)


def test_same_seed_same_noise_and_zero_stays_zero():
    z = step_depth()
    z[:10] = 0.0
    a = apply_depth_noise(z, GREY, K, np.random.default_rng(5), DepthNoiseConfig())
    b = apply_depth_noise(z, GREY, K, np.random.default_rng(5), DepthNoiseConfig())
    assert np.array_equal(a, b)
    assert a.dtype == np.float32 and a.shape == z.shape
    assert np.all(a[:7] == 0)  # no reading stays so (lateral offsets reach 3 px at most)


@pytest.mark.parametrize("depth", [0.8, 2.0])
def test_axial_noise_std_matches_sigma_of_z(depth):
    rng = np.random.default_rng(1)
    z = np.full((H, W), depth, np.float32)
    noisy = apply_depth_noise(z, GREY, K, rng, only(axial=True))
    expected = 0.0012 + 0.0019 * (depth - 0.4) ** 2
    assert float(axial_sigma(np.float32(depth), DepthNoiseConfig())) == pytest.approx(expected, rel=1e-5)
    error = noisy - z
    assert abs(error.mean()) < 0.05 * expected
    assert error.std() == pytest.approx(expected, rel=0.15)


def test_quantization_puts_depths_on_eighth_pixel_disparity_steps():
    rng = np.random.default_rng(2)
    cfg = only(quantization=True)
    z = np.linspace(0.5, 3.0, H * W, dtype=np.float32).reshape(H, W)
    quantized = apply_depth_noise(z, GREY, K, rng, cfg)
    fb = K[0, 0] * cfg.baseline_m
    steps = fb / quantized.astype(np.float64) * cfg.subpixel_steps
    assert np.abs(steps - np.rint(steps)).max() < 1e-3
    # The step between neighbouring depth levels is z^2 / (f b) / 8: visible, and as predicted.
    levels = np.unique(quantized[(quantized > 1.95) & (quantized < 2.05)])
    assert np.diff(levels).mean() == pytest.approx(2.0**2 / fb / 8, rel=0.05)
    assert np.abs(quantized - z).max() <= 3.0**2 / fb / 16 * 1.01  # at most half a step


def test_lateral_noise_moves_samples_not_values():
    rng = np.random.default_rng(3)
    ramp_u = (1.0 + np.arange(W, dtype=np.float32) / 1000.0)[None, :].repeat(H, axis=0)
    shifted = apply_depth_noise(ramp_u, GREY, K, rng, only(lateral=True))
    offsets_px = np.rint((shifted - ramp_u) * 1000.0)[:, 5:-5]
    # Rounded Gaussian of sigma 0.8 px: std sqrt(E[round(0.8 n)^2]) = 0.849 px.
    assert offsets_px.std() == pytest.approx(0.849, rel=0.05)
    assert np.isin(shifted, ramp_u).all()  # nearest-neighbour: no new depths


def test_dark_surfaces_drop_more_than_bright():
    rng = np.random.default_rng(4)
    z = np.full((H, W), 1.0, np.float32)
    cfg = only(dark_dropout=True)
    dark = apply_depth_noise(z, np.full((H, W, 3), 8, np.uint8), K, rng, cfg)
    bright = apply_depth_noise(z, np.full((H, W, 3), 200, np.uint8), K, rng, cfg)
    luma = 8 / 255.0
    expected = cfg.dark_dropout_max_prob * (1 - luma / cfg.dark_intensity_threshold)
    assert np.mean(dark == 0) == pytest.approx(expected, abs=0.02)
    assert np.mean(bright == 0) == 0.0


def test_flying_pixels_only_at_discontinuities_and_between_the_two_sides():
    rng = np.random.default_rng(5)
    z = step_depth(0.6, 1.0)
    noisy = apply_depth_noise(z, GREY, K, rng, only(flying_pixels=True, flying_pixel_prob=0.5))
    changed = noisy != z
    edges = depth_discontinuities(z, DepthNoiseConfig().edge_jump_rel)
    assert changed.sum() > 0.3 * edges.sum()
    assert not np.any(changed & ~edges)
    assert np.all((noisy[changed] >= 0.6) & (noisy[changed] <= 1.0))
    # They fill the gap between foreground and background, not just its ends.
    inner = (noisy[changed] > 0.65) & (noisy[changed] < 0.95)
    assert inner.mean() > 0.5


def test_edge_dropouts_only_at_discontinuities():
    rng = np.random.default_rng(6)
    z = step_depth(0.6, 1.0)
    cfg = only(edge_dropout=True, edge_dropout_prob=0.5)
    noisy = apply_depth_noise(z, GREY, K, rng, cfg)
    edges = depth_discontinuities(z, cfg.edge_jump_rel)
    dropped = noisy == 0
    assert not np.any(dropped & ~edges)
    assert dropped[edges].mean() == pytest.approx(0.5, abs=0.06)
    # A continuous slope is not a discontinuity.
    slope = plane_depth([0.0, 0.5, 1.0], 1.0)
    assert not depth_discontinuities(slope, cfg.edge_jump_rel).any()


def test_incidence_cosine_of_a_tilted_plane():
    normal = np.array([0.3, -0.2, 1.0])
    z = plane_depth(normal, 1.0)
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, dtype=float)], axis=-1)
    expected = np.abs(rays @ normal) / np.linalg.norm(rays, axis=-1) / np.linalg.norm(normal)
    assert np.abs(incidence_cosine(z, K) - expected)[1:-1, 1:-1].max() < 1e-3


def test_grazing_surfaces_drop_and_head_on_ones_do_not():
    rng = np.random.default_rng(7)
    cfg = only(grazing_dropout=True)
    head_on = apply_depth_noise(np.full((H, W), 1.0, np.float32), GREY, K, rng, cfg)
    assert np.all(head_on > 0)
    # A plane seen at about 80 degrees (normal almost perpendicular to the optical axis).
    tilt = np.radians(80.0)
    z = plane_depth([0.0, np.sin(tilt), np.cos(tilt)], 0.5)
    z[~((z > 0.2) & (z < 5.0))] = 0.0  # keep the part in front of the camera
    noisy = apply_depth_noise(z, GREY, K, rng, cfg)
    angle = np.arccos(incidence_cosine(z, K))
    band = (z > 0) & (np.abs(angle - np.radians(80.0)) < np.radians(1.0))
    expected = (np.radians(80.0) - cfg.grazing_start_rad) / (np.pi / 2 - cfg.grazing_start_rad)
    assert np.mean(noisy[band] == 0) == pytest.approx(expected, abs=0.07)


def test_specular_mask_drops_its_pixels():
    rng = np.random.default_rng(8)
    z = np.full((H, W), 1.0, np.float32)
    mask = np.zeros((H, W), bool)
    mask[:, : W // 2] = True
    cfg = only(specular_dropout=True, specular_dropout_prob=0.6)
    noisy = apply_depth_noise(z, GREY, K, rng, cfg, specular_mask=mask)
    assert np.mean(noisy[mask] == 0) == pytest.approx(0.6, abs=0.02)
    assert np.all(noisy[~mask] > 0)


def test_range_limits():
    z = np.linspace(0.1, 4.0, H * W, dtype=np.float32).reshape(H, W)
    noisy = apply_depth_noise(z, GREY, K, np.random.default_rng(0), only(min_depth_m=0.3, max_depth_m=3.0))
    assert np.all(noisy[(z < 0.3) | (z > 3.0)] == 0)
    assert np.array_equal(noisy[(z >= 0.3) & (z <= 3.0)], z[(z >= 0.3) & (z <= 3.0)])


@pytest.mark.parametrize("level", [20, 180])
def test_image_noise_variance_is_shot_plus_read(level):
    rng = np.random.default_rng(9)
    cfg = ImageNoiseConfig(shot_gain=0.5, read_sigma=2.0)
    image = np.full((200, 200, 3), level, np.uint8)
    noisy = apply_image_noise(image, rng, cfg)
    assert noisy.dtype == np.uint8
    error = noisy.astype(np.float64) - level
    assert abs(error.mean()) < 0.1
    # Rounding to integers adds 1/12 DN^2 of variance.
    assert error.var() == pytest.approx(cfg.shot_gain * level + cfg.read_sigma**2 + 1 / 12, rel=0.05)


def test_image_noise_clips_to_uint8():
    rng = np.random.default_rng(10)
    image = np.zeros((50, 50, 3), np.uint8)
    image[:25] = 255
    noisy = apply_image_noise(image, rng, ImageNoiseConfig(shot_gain=4.0, read_sigma=10.0))
    assert noisy[:25].min() < 255 and noisy[25:].max() > 0  # noise reaches both ends ...
    assert noisy[:25].mean() < 255 and noisy[25:].mean() > 0  # ... and saturates there


def test_standard_normal_moments():
    x = standard_normal(np.random.default_rng(11), (1001, 999))
    assert x.dtype == np.float32 and x.shape == (1001, 999)
    assert abs(x.mean()) < 0.005 and x.std() == pytest.approx(1.0, abs=0.005)
    assert np.mean(np.abs(x) < 1.0) == pytest.approx(0.6827, abs=0.003)
