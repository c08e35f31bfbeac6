"""Which pellets of a scan to pick, and when to shake the bin (seed 004, Section IV).

The scan's estimates come in the pipeline's pick order. Each candidate is picked unless a rule
makes it wait for a later scan or a shake; the rules run in this order and the first that
holds names the skip:

- "collision avoided": the rod cannot reach it past the walls (Eq. 1-2, after re-routing).
- "not graspable": its patch is narrower than the suction cup.
- "low confidence": below ``min_confidence``, unless no estimate of the scan reaches it (then
  the best there is goes: no waiting forever).
- "merged": its patch still held several pellets after the image step: the pose is of no one
  pellet.
- "too steep": the approach (after re-routing) is tilted more than ``max_approach_tilt_deg``
  from vertical.
- "disturbed": a pick of this scan changed the photo over its footprint (its range points are
  deleted, Section IV-C): it waits for a new scan.
- "failed there": suction failed within ``failed_radius`` of it since the last shake: nothing
  moved it, the next scan finds it the same way, and trying again fails again.

A scan that clears fewer than ``low_yield`` pellets is followed by a shake, which moves the
pellets and so forgets the failures.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Annotated, Protocol

import numpy as np

from manipercept.core.config import Range
from manipercept.core.se3 import basis_across
from manipercept.estimate.pellets import PelletEstimate
from manipercept.manipulation.approachability import Approachability
from manipercept.manipulation.disturbance import DisturbanceMonitor


@dataclass(frozen=True)
class PickPolicyConfig:
    """Attributes:
    max_approach_tilt_deg: steeper approaches (after re-routing) wait for a later scan: the
        arm's wrist, not the rod, is what hits the walls or runs out of reach there.
        (50 pellets, seed 3: pick success 0.60 at 90 deg, 0.72 at 40, 0.85 at 32, 0.86 at 25;
        the bin cleared in each. The full bin of seed 0 at 30 deg: 6 collisions in 148 picks,
        all between 24 and 29 deg.)
    min_confidence: estimates less confident than this wait for a later scan, unless none in the
        scan reaches it (4 bins of seed 0, 531 picks: success 0.31 below 0.7, 0.81 at 0.7-0.8,
        0.93 at 0.8-0.9, 0.975 above).
    failed_radius: metres; a candidate this close to where suction failed since the last shake
        is the same pellet, seen the same way (the full bin of seed 0 tried one merged top 5
        times).
    low_yield: a scan that clears fewer pellets than this is followed by a shake.
    """

    max_approach_tilt_deg: Annotated[float, Range(0.0, 90.0)] = 25.0
    min_confidence: Annotated[float, Range(0.0, 1.0)] = 0.8
    failed_radius: Annotated[float, Range(0.0, 1.0)] = 0.003
    low_yield: Annotated[int, Range(0, 1000)] = 2


class ScanEstimates(Protocol):
    """What the policy reads of a scan's result (``pipelines.pellet_bin.PelletScanResult``):
    per pellet, in pick order, the estimate, its approachability and whether the cup fits."""

    @property
    def pellets(self) -> Sequence[PelletEstimate]: ...

    @property
    def approach(self) -> Sequence[Approachability]: ...

    @property
    def graspable(self) -> Sequence[bool]: ...


@dataclass(frozen=True)
class PickCandidate:
    """Attributes:
    index: position in the scan's pick order.
    pellet: the estimate.
    approach: its approachability (``adjusted_normal`` is the direction to pick along).
    skip: why it waits (one of the module docstring's names), None = pick it.
    """

    index: int
    pellet: PelletEstimate
    approach: Approachability
    skip: str | None


@dataclass
class PickPolicy:
    """The skip rules and the memory of failed picks (reset by a shake).

    Attributes:
        config: the thresholds.
        pellet_radius: metres; the footprint checked for disturbance.
        failed_at: (3,) world points where suction failed since the last shake.
    """

    config: PickPolicyConfig = field(default_factory=PickPolicyConfig)
    pellet_radius: float = 0.006
    failed_at: list[np.ndarray] = field(default_factory=list)

    def candidates(self, scan: ScanEstimates, disturbance: DisturbanceMonitor | None = None) -> Iterator[PickCandidate]:
        """The scan's candidates in pick order, each with its skip reason or None.

        Lazy: each candidate is judged when it is drawn, so picks made in between (their
        disturbance, their failures) count.

        Args:
            scan: the scan's estimates in pick order.
            disturbance: what the picks since the scan disturbed; None (a single scan, no picks
                yet) skips the "disturbed" rule.
        """
        config = self.config
        # With no estimate above the confidence gate the best there is goes (no waiting forever).
        gate = config.min_confidence if any(p.confidence >= config.min_confidence for p in scan.pellets) else 0.0
        min_up = np.cos(np.radians(config.max_approach_tilt_deg))
        for index, (pellet, approach, graspable) in enumerate(zip(scan.pellets, scan.approach, scan.graspable)):
            yield PickCandidate(index, pellet, approach,
                                self._skip(pellet, approach, graspable, gate, min_up, disturbance))

    def _skip(self, pellet: PelletEstimate, approach: Approachability, graspable: bool, gate: float, min_up: float,
              disturbance: DisturbanceMonitor | None) -> str | None:
        if not approach.approachable:
            return "collision avoided"
        if not graspable:
            return "not graspable"
        if pellet.confidence < gate:
            return "low confidence"
        if pellet.status == "merged":
            return "merged"
        if approach.adjusted_normal[2] < min_up:
            return "too steep"
        if disturbance is not None and disturbance.moved(pick_footprint(pellet, self.pellet_radius)):
            return "disturbed"
        if any(np.linalg.norm(pellet.surface_point - point) < self.config.failed_radius for point in self.failed_at):
            return "failed there"
        return None

    def record_failure(self, point: np.ndarray) -> None:
        """Suction failed at ``point`` (3,), world: candidates near it wait for a shake."""
        self.failed_at.append(np.asarray(point))

    def shake_after(self, picked: int) -> bool:
        """Whether a scan that cleared ``picked`` pellets is followed by a shake."""
        return picked < self.config.low_yield

    def reset(self) -> None:
        """The bin was shaken: every pellet moved, the failures are forgotten."""
        self.failed_at.clear()


def pick_footprint(pellet: PelletEstimate, radius: float) -> np.ndarray:
    """(9, 3) world: the pick point and 8 points a radius around it across the approach normal.

    A black pellet sliding over black pellets changes few pixels, so the whole footprint is
    checked for disturbance, not the pick point alone.
    """
    normal = pellet.approach_normal / np.linalg.norm(pellet.approach_normal)
    u, v = basis_across(normal)
    angles = np.linspace(0.0, 2.0 * np.pi, 8, endpoint=False)
    ring = pellet.surface_point + radius * (np.cos(angles)[:, None] * u + np.sin(angles)[:, None] * v)
    return np.vstack([pellet.surface_point, ring])
