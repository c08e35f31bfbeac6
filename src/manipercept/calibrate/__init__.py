"""Camera calibration from checkerboard views: corners, stereo calibration, rectification."""

from manipercept.calibrate.chessboard import BoardSpec, StereoCalibration, calibrate_stereo, find_corners

__all__ = ["BoardSpec", "StereoCalibration", "calibrate_stereo", "find_corners"]
