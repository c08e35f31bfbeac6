"""Metrics against ground truth, matching of detections to truth, and reports."""
