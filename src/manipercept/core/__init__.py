"""Camera models, SE(3) helpers, configuration and the records that flow between stages."""

from manipercept.core.camera import (
    CameraIntrinsics,
    depth_to_point_map,
)
from manipercept.core.records import (
    Detection,
    ObjectEstimate,
    OrientedBox,
    RangeScan,
    RGBDFrame,
    StereoFrame,
)
from manipercept.core.se3 import apply, compose, invert, make_T, rotation_angle

__all__ = [
    "CameraIntrinsics",
    "Detection",
    "ObjectEstimate",
    "OrientedBox",
    "RGBDFrame",
    "RangeScan",
    "StereoFrame",
    "apply",
    "compose",
    "depth_to_point_map",
    "invert",
    "make_T",
    "rotation_angle",
]
