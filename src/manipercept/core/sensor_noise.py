"""What a depth camera's noise is, as the estimators that weight their fits by it need it.

A structured-light or active-stereo camera (Kinect, RealSense class) measures depth along
each pixel's viewing ray; its error is mostly axial and grows with depth:

- axial: sigma(z) = a + b (z - c)^2 (Nguyen, Izadi, Lovell 2012, "Modeling Kinect sensor
  noise for improved 3D reconstruction": a = 1.2 mm, b = 1.9 mm/m^2, c = 0.4 m), plus the
  disparity quantization, a uniform error of step(z) = k z^2 (k = 1 / (f b s) for focal
  length f px, baseline b m and s disparity steps per pixel), variance step^2 / 12;
- lateral: a pixel reads a neighbouring pixel's depth, an offset across the ray of
  sigma_lateral(z) = theta z (theta = lateral pixels / f).

The simulator's own model (``sim/noise.py: DepthNoiseConfig``) is the same; the experiments
build this record from it (estimators may not import the simulator); a user sets theirs with
``--set pipeline.depth_noise.<field>=...``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

import numpy as np

from manipercept.core.config import Range


@dataclass(frozen=True)
class DepthNoiseModel:
    """Standard deviations of a depth camera's point errors; defaults: a Kinect-class sensor
    (640 x 480, f = 580 px, 75 mm baseline, 1/8 px disparity steps, 0.8 px lateral).

    Attributes:
        axial_sigma_base_m: a in sigma(z) = a + b (z - c)^2, metres.
        axial_sigma_quadratic: b, metres per metre squared.
        axial_sigma_center_m: c, the depth of least noise, metres.
        quantization_step_per_m: k in step(z) = k z^2, the depth step of one disparity step,
            1/metres (0: no quantization).
        lateral_sigma_rad: theta in sigma_lateral(z) = theta z, radians (pixels / f).
    """

    axial_sigma_base_m: Annotated[float, Range(0.0, 0.1)] = 0.0012
    axial_sigma_quadratic: Annotated[float, Range(0.0, 1.0)] = 0.0019
    axial_sigma_center_m: Annotated[float, Range(0.0, 10.0)] = 0.4
    quantization_step_per_m: Annotated[float, Range(0.0, 1.0)] = 1.0 / (580.0 * 0.075 * 8)
    lateral_sigma_rad: Annotated[float, Range(0.0, 1.0)] = 0.8 / 580.0

    def axial_variance(self, depth: np.ndarray) -> np.ndarray:
        """Variance (m^2) of the error along the viewing ray at depth ``depth`` (any shape, metres)."""
        z = np.asarray(depth, dtype=np.float64)
        sigma = self.axial_sigma_base_m + self.axial_sigma_quadratic * (z - self.axial_sigma_center_m) ** 2
        step = self.quantization_step_per_m * z * z
        return sigma * sigma + step * step / 12.0

    def lateral_variance(self, depth: np.ndarray) -> np.ndarray:
        """Variance (m^2) of the error across the viewing ray, per direction, at depth ``depth``."""
        z = np.asarray(depth, dtype=np.float64)
        return (self.lateral_sigma_rad * z) ** 2
