"""Estimators on an object's points: centroids and oriented boxes."""

from manipercept.estimate.centroid import CENTROID_METHODS, PART_METHODS, PartEstimator, part_estimator
from manipercept.estimate.obb import minimal_obb

__all__ = ["CENTROID_METHODS", "PART_METHODS", "PartEstimator", "minimal_obb", "part_estimator"]
