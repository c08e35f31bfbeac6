"""Segmentation: from a detection and a depth image to the object's own pixels and points."""

from manipercept.segment.depth_edges import (
    DepthEdgeConfig,
    SegmentResult,
    SurfaceMaps,
    group_surfaces_by_box,
    segment_by_depth_edges,
    surface_patches,
)
from manipercept.segment.detection_points import ObjectPointsConfig, SkipReason, object_points

__all__ = [
    "DepthEdgeConfig",
    "ObjectPointsConfig",
    "SegmentResult",
    "SkipReason",
    "SurfaceMaps",
    "group_surfaces_by_box",
    "object_points",
    "segment_by_depth_edges",
    "surface_patches",
]
