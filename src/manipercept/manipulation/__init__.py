"""Manipulation: whether the gripper can reach an estimate (approachability against the bin
walls), what a pick disturbed (image differencing, back projection onto the scan) and which
candidates to pick (the pick policy's skip rules, failures, shakes)."""
