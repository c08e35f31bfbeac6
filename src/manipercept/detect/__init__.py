"""Detectors: the protocol every source of boxes follows, and the oracle built from simulation."""

from manipercept.detect.base import Detector, detections_from_json
from manipercept.detect.oracle import OracleConfig, OracleDetector

__all__ = ["Detector", "OracleConfig", "OracleDetector", "detections_from_json"]
