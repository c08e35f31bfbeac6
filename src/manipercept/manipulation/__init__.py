"""Manipulation: whether the gripper can reach an estimate (approachability against the bin
walls) and what a pick disturbed (image differencing, back projection onto the scan)."""
