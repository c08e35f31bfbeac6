import numpy as np
import pytest

from manipercept.core import CameraIntrinsics
from manipercept.estimate.cylinder import fit_cylinder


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


def test_noise_costs_about_its_sigma():
    axis = np.array([1.0, 0.1, 0.05]) / np.linalg.norm([1.0, 0.1, 0.05])
    center = np.array([-0.05, 0.02, 0.7])
    points = visible_cylinder_points(axis, center, 0.014, 0.06)
    noisy = points + np.random.default_rng(1).normal(0, 0.001, points.shape)
    estimate = fit_cylinder(noisy)
    assert np.linalg.norm(estimate.centroid - center) < 0.002
