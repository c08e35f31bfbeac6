"""Estimators on an object's points: centroids and oriented boxes."""

from manipercept.estimate.centroid import CENTROID_METHODS, centroid_estimator, minimal_obb

__all__ = ["CENTROID_METHODS", "centroid_estimator", "minimal_obb"]
