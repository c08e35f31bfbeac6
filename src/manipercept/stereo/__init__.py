"""Stereo perception: rectification, feature and block matching, dense disparity, cube pose."""

from manipercept.stereo.rectify import Rectifier

__all__ = ["Rectifier"]
