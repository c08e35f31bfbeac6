"""Tracking: association of per-frame estimates to identities, Kalman filters, smoothing."""

from manipercept.track.centroid_tracker import (
    CentroidTracker,
    Track,
    TrackerConfig,
    constant_velocity_transition,
    q_discrete_white_noise,
)

__all__ = ["CentroidTracker", "Track", "TrackerConfig", "constant_velocity_transition", "q_discrete_white_noise"]
