"""Segmentation: from a detection and a depth image to the object's own pixels and points."""

from manipercept.segment.detection_points import ObjectPointsConfig, SkipReason, object_points

__all__ = ["ObjectPointsConfig", "SkipReason", "object_points"]
