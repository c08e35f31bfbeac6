"""Metrics against ground truth, stage timing and reports."""
