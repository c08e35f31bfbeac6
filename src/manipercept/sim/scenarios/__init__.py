"""Simulated scenes, one module per scenario: world building, camera paths and ground truth."""
