"""The pellet-bin pick policy (seed 004): skip rules in order, the confidence gate, failures
forgotten on a shake, disturbance over a candidate's footprint, the shake decision."""

from dataclasses import dataclass

import numpy as np
import pytest
from pellet_clouds import camera_over_bin

from manipercept.core.records import RGBDFrame
from manipercept.estimate.pellets import PelletEstimate
from manipercept.manipulation.approachability import Approachability
from manipercept.manipulation.disturbance import DisturbanceConfig, DisturbanceMonitor
from manipercept.manipulation.pick_policy import PickPolicy, PickPolicyConfig, pick_footprint

UP = np.array([0.0, 0.0, 1.0])


def pellet(x=0.0, y=0.0, confidence=0.9, status="qualified", normal=UP) -> PelletEstimate:
    point = np.array([x, y, 0.02])
    return PelletEstimate(point - [0, 0, 0.008], point, UP, np.asarray(normal, float), "flat", status, confidence,
                          np.array([0.012, 0.012]), 200)


def approach(approachable=True, normal=UP) -> Approachability:
    return Approachability(approachable, np.asarray(normal, float), 0.0, np.pi / 2, "free")


@dataclass
class Scan:
    pellets: list
    approach: list
    graspable: list


def skips(policy, scan, disturbance=None):
    return [candidate.skip for candidate in policy.candidates(scan, disturbance)]


def test_each_rule_names_its_skip_in_order():
    tilted = np.array([np.sin(np.radians(30)), 0.0, np.cos(np.radians(30))])
    scan = Scan([pellet(0.00), pellet(0.01), pellet(0.02, confidence=0.5), pellet(0.03, status="merged"),
                 pellet(0.04, normal=tilted), pellet(0.05, confidence=0.5, status="merged"), pellet(0.06)],
                [approach(False), approach(), approach(), approach(), approach(normal=tilted), approach(), approach()],
                [True, False, True, True, True, True, True])
    assert skips(PickPolicy(), scan) == ["collision avoided", "not graspable", "low confidence", "merged", "too steep",
                                         "low confidence", None]
    # A wider tilt limit lets the tilted one go.
    assert skips(PickPolicy(PickPolicyConfig(max_approach_tilt_deg=35.0)), scan)[4] is None


def test_with_none_above_the_gate_the_best_there_is_goes():
    scan = Scan([pellet(0.0, confidence=0.5), pellet(0.02, confidence=0.79)], [approach(), approach()], [True, True])
    assert skips(PickPolicy(), scan) == [None, None]
    scan.pellets.append(pellet(0.04, confidence=0.8))
    scan.approach.append(approach())
    scan.graspable.append(True)
    assert skips(PickPolicy(), scan) == ["low confidence", "low confidence", None]


def test_failed_there_waits_for_a_shake_and_is_judged_when_drawn():
    policy = PickPolicy()
    scan = Scan([pellet(0.0), pellet(0.0025), pellet(0.0035)], [approach()] * 3, [True] * 3)
    reasons = []
    for candidate in policy.candidates(scan):
        reasons.append(candidate.skip)
        if candidate.index == 0:
            policy.record_failure(candidate.pellet.surface_point)  # counts for the candidates after it
    assert reasons == [None, "failed there", None]  # 3 mm radius
    policy.reset()
    assert skips(policy, scan) == [None, None, None]
    assert policy.shake_after(1) and not policy.shake_after(2)


def test_disturbed_pixels_over_the_footprint_skip_a_candidate():
    intrinsics, T_world_camera = camera_over_bin(width=160, height=120)
    rng = np.random.default_rng(0)
    still = np.full((120, 160, 3), 150, np.uint8)

    def frame(image):
        return RGBDFrame(image, None, intrinsics, T_world_camera=T_world_camera)

    monitor = DisturbanceMonitor([frame(np.clip(still + rng.normal(0, 2, still.shape), 0, 255).astype(np.uint8))
                                  for _ in range(3)], DisturbanceConfig())
    target = pellet(0.0, 0.0)
    scan = Scan([target], [approach()], [True])
    monitor.start_scan()
    assert skips(PickPolicy(), scan, monitor) == [None]
    # A dark blob where the footprint lands: the photo after a pick saw something move there.
    pixels = np.rint(intrinsics.project((np.linalg.inv(T_world_camera) @ np.append(target.surface_point, 1))[None, :3]))
    u, v = pixels[0].astype(int)
    moved = monitor.last_photo.color.copy()
    moved[v - 6:v + 7, u - 6:u + 7] = 40
    monitor.observe(frame(moved))
    assert monitor.disturbed[v, u]
    assert skips(PickPolicy(), scan, monitor) == ["disturbed"]
    monitor.start_scan()  # a new scan sees the bin as it is
    assert skips(PickPolicy(), scan, monitor) == [None]


def test_footprint_is_a_ring_across_the_approach_normal():
    target = pellet(normal=[0.0, 0.6, 0.8])
    footprint = pick_footprint(target, 0.006)
    assert footprint.shape == (9, 3)
    np.testing.assert_allclose(footprint[0], target.surface_point)
    offsets = footprint[1:] - target.surface_point
    np.testing.assert_allclose(np.linalg.norm(offsets, axis=1), 0.006)
    np.testing.assert_allclose(offsets @ target.approach_normal, 0.0, atol=1e-15)


def test_disturbance_sizes_scale_with_the_camera():
    assert DisturbanceConfig().scaled(1.0) == DisturbanceConfig()
    assert DisturbanceConfig().scaled(0.5) == DisturbanceConfig(blur_sigma_px=1.0, open_px=3, grow_px=3)
    # The opening's half side (2.5 px at 1224 px) is what scales: 5 px at 2448, an 11 px side.
    assert DisturbanceConfig().scaled(2.0) == DisturbanceConfig(blur_sigma_px=4.0, open_px=11, grow_px=12)
    with pytest.raises(ValueError):
        DisturbanceMonitor([RGBDFrame(np.zeros((4, 4, 3), np.uint8), None, camera_over_bin()[0])])
