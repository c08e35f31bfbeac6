"""Centroid and box of a part from its points, by the method config names, per part shape.

Methods (``part_estimator``):

- "mean": the point mean, with the minimal oriented box;
- "obb": the center of the minimal oriented box (seed 000's);
- "shape": a fit of the part's shape: a cylinder's axis (rods, bearings; estimate/cylinder.py),
  a box upright on its support when gravity is known (estimate/box_fit.py), else the minimal box.

The first two see only the surfaces that face the sensor, so both are biased toward the
camera; the shape fits complete the unseen side.

A cylinder fit whose radius exceeds ``max_radius`` (what the detection's box allows at its
depth, estimate/box_check.py) or is not finite falls back to the box estimator, the fit's
radius in ``extras["fallback"]``: on real cans and tubes the fit can diverge (radius 0.2 m
for a can of 35 mm).

Shapes: "box", "cylinder", and "rod" (a cylinder whose axis is tracked whichever method: from
the long side of the box when the method fits no cylinder). A rod's axis is by default its
points' principal axis and the surface fit's axis combined by their covariances
(``rod_axis="fused"``, ``fit_cylinder(axis_source="fused")``): the surface fit's axis of a rod
a few mm thick trades against its poorly seen curvature, and the principal axis of a short
stub is poorly pinned.
"""

from __future__ import annotations

import dataclasses
import functools
import typing
from collections.abc import Callable
from typing import Literal, Protocol

import numpy as np

from manipercept.core.records import ObjectEstimate, OrientedBox
from manipercept.core.sensor_noise import DepthNoiseModel
from manipercept.estimate.box_fit import upright_box
from manipercept.estimate.cylinder import AxisSource, fit_cylinder
from manipercept.estimate.obb import minimal_obb

CentroidMethod = Literal["mean", "obb"]
"""The methods that use the points alone, for a part of any shape."""
PartMethod = Literal[CentroidMethod, "shape"]
CENTROID_METHODS: tuple[CentroidMethod, ...] = typing.get_args(CentroidMethod)
PART_METHODS: tuple[PartMethod, ...] = typing.get_args(PartMethod)
SHAPES = ("box", "cylinder", "rod")
RodAxis = Literal["fused", "moments", "surface"]


class PartEstimator(Protocol):
    def __call__(self, label: str, points: np.ndarray, frame_id: str, viewpoint: np.ndarray | None = None,
                 up: np.ndarray | None = None, max_radius: float | None = None) -> ObjectEstimate:
        """One part's estimate from its (N, 3) points.

        Args:
            label: the part's class.
            points: (N, 3) the part's points in ``frame_id`` coordinates.
            frame_id: the frame of the points and of the estimate.
            viewpoint: (3,) camera center in that frame (None: its origin, a camera frame).
            up: (3,) the vertical in that frame, when gravity is known (None: unknown).
            max_radius: the largest cylinder radius the detection allows (None: no bound).
        """
        ...


def part_estimator(method: str, shape: str = "box", noise: DepthNoiseModel | None = None,
                   rod_axis: RodAxis = "fused") -> PartEstimator:
    """The estimator config names (one of :data:`PART_METHODS`) for parts of ``shape``; the
    cylinder fits weight their points by the sensor's ``noise`` (None: equally); a rod's axis
    is its points' principal axis and the surface fit's combined by their covariances
    ("fused"), the principal axis alone ("moments") or the surface fit's ("surface")."""
    if shape not in SHAPES:
        raise ValueError(f"unknown part shape {shape!r}; choose from {', '.join(SHAPES)}")
    if rod_axis not in typing.get_args(RodAxis):
        raise ValueError(f"unknown rod axis {rod_axis!r}; choose from {', '.join(typing.get_args(RodAxis))}")
    if method == "shape":
        fit = _SHAPE_FITS[shape]
        if fit is not _cylinder_fit:
            return fit
        return functools.partial(_cylinder_fit, noise=noise, axis_source=rod_axis if shape == "rod" else "surface")
    try:
        centroid_and_box = _CENTROID_AND_BOX[method]
    except KeyError:
        raise ValueError(f"unknown centroid method {method!r}; choose from {', '.join(PART_METHODS)}") from None
    return functools.partial(_from_points, centroid_and_box, shape == "rod")


def _mean(points: np.ndarray) -> tuple[np.ndarray, OrientedBox]:
    return points.mean(axis=0).astype(np.float64), minimal_obb(points)


def _obb(points: np.ndarray) -> tuple[np.ndarray, OrientedBox]:
    box = minimal_obb(points)
    return box.center, box


_CENTROID_AND_BOX: dict[str, Callable[[np.ndarray], tuple[np.ndarray, OrientedBox]]] = {"mean": _mean, "obb": _obb}


def _from_points(centroid_and_box, long_axis: bool, label: str, points: np.ndarray, frame_id: str,
                 viewpoint: np.ndarray | None = None, up: np.ndarray | None = None,
                 max_radius: float | None = None) -> ObjectEstimate:
    centroid, box = centroid_and_box(points)
    extras = {"axis": box.R[:, int(np.argmax(box.extent))]} if long_axis else {}
    return ObjectEstimate(label, centroid, len(points), box, frame_id=frame_id, extras=extras)


def _cylinder_fit(label: str, points: np.ndarray, frame_id: str, viewpoint: np.ndarray | None = None,
                  up: np.ndarray | None = None, max_radius: float | None = None,
                  noise: DepthNoiseModel | None = None, axis_source: AxisSource = "surface") -> ObjectEstimate:
    cylinder = fit_cylinder(points, viewpoint, noise=noise, axis_source=axis_source)
    if not (np.isfinite(cylinder.radius) and np.all(np.isfinite(cylinder.centroid))) or (
            max_radius is not None and cylinder.radius > max_radius):
        # The box estimator's box, its long side as the axis.
        estimate = _box_fit(label, points, frame_id, viewpoint, up)
        box = estimate.obb
        assert box is not None
        long_side = int(np.argmax(box.extent))
        return dataclasses.replace(estimate, extras={
            "axis": _weighted_axis(box.R[:, long_side], len(points), box.extent[long_side]),
            "fallback": np.array([cylinder.radius])})
    return ObjectEstimate(label, cylinder.centroid, len(points), cylinder.box, frame_id=frame_id,
                          extras={"axis": _weighted_axis(cylinder.axis, len(points), cylinder.length)})


def _weighted_axis(axis: np.ndarray, count: int, length: float) -> np.ndarray:
    """The axis weighted by its information, ~ points x length^2: a rod half out of view or
    hidden by the block tells little about the rail's direction."""
    return axis * (count * length**2)


def _box_fit(label: str, points: np.ndarray, frame_id: str, viewpoint: np.ndarray | None = None,
             up: np.ndarray | None = None, max_radius: float | None = None) -> ObjectEstimate:
    box = minimal_obb(points) if up is None else upright_box(points, up)
    return ObjectEstimate(label, box.center, len(points), box, frame_id=frame_id)


_SHAPE_FITS: dict[str, PartEstimator] = {"box": _box_fit, "cylinder": _cylinder_fit, "rod": _cylinder_fit}
