from dataclasses import replace as dataclasses_replace

import numpy as np
import pytest

from manipercept.core import CameraIntrinsics
from manipercept.core.sensor_noise import DepthNoiseModel
from manipercept.estimate.cylinder import fit_cylinder, fuse_axes, principal_axis_covariance


def visible_cylinder_points(axis, center, radius, length, width=640, height=480):
    """Ray-cast an ideal pinhole camera at the origin onto a finite cylinder: the visible side."""
    camera = CameraIntrinsics.from_fov(width, height, np.radians(45))
    u, v = np.meshgrid(np.arange(width), np.arange(height))
    rays = camera.normalized_rays(np.column_stack([u.ravel(), v.ravel()]))
    ray_x_axis, offset_x_axis = np.cross(rays, axis), np.cross(-center, axis)
    a = (ray_x_axis ** 2).sum(1)
    b = 2 * (ray_x_axis * offset_x_axis).sum(1)
    c = (offset_x_axis ** 2).sum() - radius ** 2
    disc = b * b - 4 * a * c
    hit = disc > 0
    t = (-b - np.sqrt(np.where(hit, disc, 0))) / (2 * a)  # the nearer intersection: the visible side
    points = rays * t[:, None]
    hit &= np.abs((points - center) @ axis) < length / 2
    return points[hit]


@pytest.mark.parametrize("direction", [(1, 0.2, 0.1), (0.3, 1, -0.2), (1, 0, 0.6)])
def test_axis_centroid_and_radius_of_a_visible_half(direction):
    axis = np.array(direction, dtype=float) / np.linalg.norm(direction)
    center, radius = np.array([0.02, 0.05, 0.6]), 0.006
    points = visible_cylinder_points(axis, center, radius, 0.3)
    estimate = fit_cylinder(points)
    assert np.linalg.norm(estimate.centroid - center) < 0.0005  # the mean alone is pi r / 4 = 4.7 mm off
    assert np.linalg.norm(points.mean(axis=0) - center) > 0.003
    assert np.arccos(min(1.0, abs(estimate.axis @ axis))) < 2e-4
    assert abs(estimate.radius - radius) < 0.0005 and abs(estimate.length - 0.3) < 0.003


@pytest.mark.parametrize("axis_source", ["moments", "fused"])
@pytest.mark.parametrize("direction", [(1, 0.2, 0.1), (0.3, 1, -0.2), (1, 0, 0.6)])
def test_the_principal_axis_of_a_visible_half_runs_along_the_cylinder(direction, axis_source):
    # Every cross-section shows the same arc (the camera's offset across the axis is the same
    # along it), so the held principal axis is off by pixel sampling alone: 4-7e-5 rad measured.
    axis = np.array(direction, dtype=float) / np.linalg.norm(direction)
    center, radius = np.array([0.02, 0.05, 0.6]), 0.006
    estimate = fit_cylinder(visible_cylinder_points(axis, center, radius, 0.3), axis_source=axis_source)
    assert np.arccos(min(1.0, abs(estimate.axis @ axis))) < 1.5e-4
    # The surface fit still places the axis and sizes the radius (measured 0.02-0.1 mm, 1 um).
    assert np.linalg.norm(estimate.centroid - center) < 0.0005
    assert abs(estimate.radius - radius) < 0.0002 and abs(estimate.length - 0.3) < 0.003


def test_noise_costs_about_its_sigma():
    axis = np.array([1.0, 0.1, 0.05]) / np.linalg.norm([1.0, 0.1, 0.05])
    center = np.array([-0.05, 0.02, 0.7])
    points = visible_cylinder_points(axis, center, 0.014, 0.06)
    noisy = points + np.random.default_rng(1).normal(0, 0.001, points.shape)
    estimate = fit_cylinder(noisy)
    assert np.linalg.norm(estimate.centroid - center) < 0.002


# A rod receding from 0.43 m to 0.67 m, seen by a Kinect-class camera's axial noise
# (sigma = 1.2 mm + 1.9 mm/m^2 (z - 0.4 m)^2, along each pixel's ray), no quantization or
# lateral noise.
RECEDING_AXIS = np.array([0.15, 0.25, 0.4]) / np.linalg.norm([0.15, 0.25, 0.4])
RECEDING_CENTER = np.array([-0.03, -0.025, 0.55])
AXIAL_NOISE = DepthNoiseModel(quantization_step_per_m=0.0, lateral_sigma_rad=0.0)


def _axis_error(estimate) -> float:
    return float(np.arccos(min(1.0, abs(estimate.axis @ RECEDING_AXIS))))


def test_weighting_by_axial_noise_shrinks_the_axis_error_of_a_receding_rod():
    points = visible_cylinder_points(RECEDING_AXIS, RECEDING_CENTER, 0.005, 0.3)
    depth = points[:, 2]
    errors: dict[str, list[float]] = {"uniform": [], "weighted": []}
    for seed in range(12):
        draw = np.random.default_rng(seed).standard_normal(len(depth))
        noisy = points * (1 + np.sqrt(AXIAL_NOISE.axial_variance(depth)) * draw / depth)[:, None]  # along the rays
        errors["uniform"].append(_axis_error(fit_cylinder(noisy)))
        errors["weighted"].append(_axis_error(fit_cylinder(noisy, noise=AXIAL_NOISE)))
    uniform, weighted = np.median(errors["uniform"]), np.median(errors["weighted"])
    # Measured: median 9.9e-4 rad equally weighted, 5.1e-4 rad weighted (ratio 0.52).
    assert weighted < 0.7 * uniform
    assert weighted < 7e-4


def test_holding_the_principal_axis_shrinks_the_axis_error_of_a_noisy_thin_rod():
    # The 5 mm rod's arc bulges less than the noise: the surface fit's axis trades against its
    # radius; the principal axis depends on the points' means along the rod alone.
    points = visible_cylinder_points(RECEDING_AXIS, RECEDING_CENTER, 0.005, 0.3)
    depth = points[:, 2]
    errors: dict[str, list[float]] = {"surface": [], "held": []}
    for seed in range(12):
        draw = np.random.default_rng(seed).standard_normal(len(depth))
        noisy = points * (1 + np.sqrt(AXIAL_NOISE.axial_variance(depth)) * draw / depth)[:, None]  # along the rays
        errors["surface"].append(_axis_error(fit_cylinder(noisy)))
        errors["held"].append(_axis_error(fit_cylinder(noisy, axis_source="moments")))
    surface, held = np.median(errors["surface"]), np.median(errors["held"])
    # Measured: median 9.9e-4 rad from the surface fit, 3.2e-4 rad held (the weighted fit: 5.1e-4).
    assert held < 0.5 * surface
    assert held < 4.5e-4


def test_without_noise_the_weighted_and_the_equal_fit_agree():
    points = visible_cylinder_points(RECEDING_AXIS, RECEDING_CENTER, 0.005, 0.3)
    uniform, weighted = fit_cylinder(points), fit_cylinder(points, noise=AXIAL_NOISE)
    assert _axis_error(uniform) < 2e-5 and _axis_error(weighted) < 2e-5
    assert np.arccos(min(1.0, abs(uniform.axis @ weighted.axis))) < 1e-5
    assert np.linalg.norm(uniform.centroid - weighted.centroid) < 1e-5
    silent = DepthNoiseModel(0.0, 0.0, 0.0, 0.0, 0.0)  # a noiseless sensor weighs every point the same
    same = fit_cylinder(points, noise=silent)
    assert np.array_equal(same.axis, uniform.axis) and np.array_equal(same.centroid, uniform.centroid)


def test_the_noise_model_of_the_simulated_camera_is_the_simulators():
    from manipercept.experiments.rail_block import depth_noise_model
    from manipercept.sim.noise import DepthNoiseConfig, axial_sigma

    config = DepthNoiseConfig()
    model = depth_noise_model(dataclasses_replace(config, quantization=False), 579.4)
    depth = np.array([0.3, 0.6, 1.2])
    np.testing.assert_allclose(np.sqrt(model.axial_variance(depth)), axial_sigma(depth, config), rtol=1e-6)
    np.testing.assert_allclose(np.sqrt(model.lateral_variance(depth)), 0.8 * depth / 579.4)
    quantized = depth_noise_model(config, 579.4)  # adds a uniform step of z^2 / (f b s)
    step = depth**2 / (579.4 * config.baseline_m * config.subpixel_steps)
    np.testing.assert_allclose(quantized.axial_variance(depth) - model.axial_variance(depth), step**2 / 12)
    assert depth_noise_model(dataclasses_replace(config, enabled=False), 579.4).axial_variance(depth).max() == 0.0


def test_fused_axis_is_the_inverse_covariance_weighted_mean():
    x, tilted = np.array([1.0, 0.0, 0.0]), np.array([1.0, 2e-3, 0.0]) / np.linalg.norm([1.0, 2e-3, 0.0])
    across = np.diag([0.0, 1.0, 1.0])
    # Equal covariances: halfway (the sign of the first does not matter; the tangent plane
    # stands in for the sphere: 2e-9 rad off at 2 mrad).
    halfway = fuse_axes(-tilted, 1e-6 * across, x, 1e-6 * across)
    assert abs(np.arctan2(halfway[1], halfway[0]) - 1e-3) < 1e-8 and abs(np.linalg.norm(halfway) - 1) < 1e-12
    # The first 3x as uncertain: a quarter of the way from the second.
    quarter = fuse_axes(tilted, 3e-6 * across, x, 1e-6 * across)
    assert abs(np.arctan2(quarter[1], quarter[0]) - 0.5e-3) < 1e-8
    # Weighted per direction: the first's tilt along y is known well, along z it says nothing.
    mixed = fuse_axes(np.array([1.0, 2e-3, 2e-3]) / np.linalg.norm([1, 2e-3, 2e-3]), np.diag([0.0, 1e-9, 1.0]),
                      x, 1e-6 * across)
    assert abs(mixed[1] / mixed[0] - 2e-3) < 1e-5 and abs(mixed[2] / mixed[0]) < 1e-8
    # A covariance of zero across (the fit held its axis, or had too few inliers): the second alone.
    np.testing.assert_array_equal(fuse_axes(tilted, np.zeros((3, 3)), x, 1e-6 * across), x)


def test_principal_axis_covariance_predicts_the_axis_spread():
    rng = np.random.default_rng(3)
    n, length, sigma = 300, 0.2, np.array([1e-3, 3e-3])  # a line along x, spread 1 / 3 mm in y / z
    tilts = []
    for _ in range(400):
        points = np.column_stack([rng.uniform(-length / 2, length / 2, n), rng.normal(0, 1, (n, 2)) * sigma])
        axis = np.linalg.eigh(np.cov(points.T))[1][:, 2]
        tilts.append(axis[1:] / axis[0])
    measured = np.var(tilts, axis=0)
    predicted = np.diag(principal_axis_covariance(points))[1:]
    # sigma^2 / (n L^2 / 12): 1.0e-6 and 9.0e-6 here; 400 draws: a 7 % spread of the variance.
    np.testing.assert_allclose(measured, predicted, rtol=0.25)


def test_the_fused_axis_of_a_noisy_thin_rod_leans_on_the_principal_axis():
    points = visible_cylinder_points(RECEDING_AXIS, RECEDING_CENTER, 0.005, 0.3)
    depth = points[:, 2]
    errors: dict[str, list[float]] = {"surface": [], "moments": [], "fused": []}
    for seed in range(12):
        draw = np.random.default_rng(seed).standard_normal(len(depth))
        noisy = points * (1 + np.sqrt(AXIAL_NOISE.axial_variance(depth)) * draw / depth)[:, None]  # along the rays
        for source in errors:
            errors[source].append(_axis_error(fit_cylinder(noisy, axis_source=source)))  # type: ignore[arg-type]
    medians = {source: float(np.median(e)) for source, e in errors.items()}
    # Measured: 9.9e-4 (surface), 3.2e-4 (moments), 4.8e-4 rad fused: the fit's covariance
    # holds only its noise, not its bias, so the fused axis sits between the two.
    assert medians["fused"] < 0.6 * medians["surface"]
    assert medians["fused"] < 6e-4


def test_an_unknown_axis_source_is_refused():
    with pytest.raises(ValueError, match="axis source"):
        fit_cylinder(visible_cylinder_points(RECEDING_AXIS, RECEDING_CENTER, 0.005, 0.3), axis_source="mean")  # type: ignore[arg-type]
