"""Simulated laser line profile scanner (a triangulation sensor) swept along a path of poses.

Sensor frame: the laser emitter is at the origin and fans its line in the x-z plane (z is the
center of the fan, x runs along the profile), as in the scanner frame of seed 004. The receiver
(the triangulation camera) sits at (0, triangulation_baseline, 0): off the laser plane, along
its normal, which is the usual sweep direction. A point is measured only when the laser reaches
it and the receiver sees it, so steps cast two kinds of shadow: the laser's (beside an object,
along x) and the receiver's (on the side of an object away from the receiver, along y).

Rays are cast with PyBullet's ``rayTestBatch`` against collision shapes
(:func:`~manipercept.sim.rays.cast_rays`) unless a scan is given another caster, e.g. the exact
one of :class:`~manipercept.sim.rays.ExactRays`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

import numpy as np

from manipercept.core.config import Range, require_order
from manipercept.core.records import RangeScan
from manipercept.sim.noise import standard_normal
from manipercept.sim.rays import RayCaster, cast_rays
from manipercept.sim.world import World


@dataclass(frozen=True)
class SimScan:
    """A simulated scan with its ground truth; all arrays are per measured point.

    Attributes:
        scan: what the sensor reports: noisy points in the sensor frame, and each point's
            sensor pose.
        hit_body_ids: (N,) int32 PyBullet body id the laser hit.
        hit_link_ids: (N,) int32 link index hit (-1 = base).
        profile_index: (N,) int32 index of the pose in the path that measured the point.
        beam_index: (N,) int32 index of the beam within its profile (0 = most negative x).
        points_sensor_true: (N, 3) float64 noise-free points in the sensor frame.
        num_receiver_shadowed: laser hits dropped because the receiver could not see them.
    """

    scan: RangeScan
    hit_body_ids: np.ndarray
    hit_link_ids: np.ndarray
    profile_index: np.ndarray
    beam_index: np.ndarray
    points_sensor_true: np.ndarray
    num_receiver_shadowed: int


@dataclass(frozen=True)
class LaserProfileScanner:
    """A laser line triangulation scanner; the fields are its configuration.

    Attributes:
        num_points_per_profile: beams in one laser line.
        fov_rad: full opening angle of the laser fan.
        max_range: farthest measurable distance along a beam, metres.
        triangulation_baseline: emitter-to-receiver offset along the sensor y axis, metres
            (the sign picks the side).
        range_noise_sigma: Gaussian noise along each beam, metres.
        min_range: nearest measurable distance along a beam, metres.
        receiver_check: require the receiver to see the laser spot (triangulation shadows).
        visibility_tolerance_m: the receiver's first hit must lie within this of the laser spot.
    """

    num_points_per_profile: Annotated[int, Range(1, 100000)] = 256
    fov_rad: Annotated[float, Range(0.001, 3.1416)] = 0.6
    max_range: Annotated[float, Range(0.001, 100.0)] = 1.0
    triangulation_baseline: Annotated[float, Range(-1.0, 1.0)] = 0.1
    range_noise_sigma: Annotated[float, Range(0.0, 1.0)] = 0.0002
    min_range: Annotated[float, Range(0.0, 100.0)] = 0.0
    receiver_check: bool = True
    visibility_tolerance_m: Annotated[float, Range(0.0, 1.0)] = 0.001

    def __post_init__(self) -> None:
        require_order(self, ("min_range", "max_range"))


    def beam_directions(self) -> np.ndarray:
        """(P, 3) unit beam directions in the sensor frame, in the x-z plane."""
        angles = np.linspace(-self.fov_rad / 2.0, self.fov_rad / 2.0, self.num_points_per_profile)
        return np.column_stack([np.sin(angles), np.zeros_like(angles), np.cos(angles)])

    @property
    def receiver_sensor(self) -> np.ndarray:
        """(3,) receiver position in the sensor frame."""
        return np.array([0.0, self.triangulation_baseline, 0.0])

    def scan(self, world: World, T_world_sensor_path: np.ndarray, rng: np.random.Generator,
             stamp: float | None = None, caster: RayCaster | None = None) -> SimScan:
        """Measures one profile at each pose of the path.

        Args:
            world: the scene.
            T_world_sensor_path: (M, 4, 4) sensor poses, one profile each.
            rng: source of the range noise.
            stamp: time of the first profile; defaults to ``world.time``.
            caster: casts the laser's and the receiver's rays; default PyBullet's ray test on
                the world's collision shapes (:func:`~manipercept.sim.rays.cast_rays`).

        Returns:
            The points that both the laser and the receiver see, with their truth.
        """
        path = np.asarray(T_world_sensor_path, dtype=np.float64).reshape(-1, 4, 4)
        cast = caster or (lambda ray_from, ray_to: cast_rays(world, ray_from, ray_to))
        directions = self.beam_directions()
        num_beams = len(directions)
        # Every beam of every pose in the world frame: (M * P, 3).
        origins = np.repeat(path[:, :3, 3], num_beams, axis=0)
        directions_world = np.einsum("mij,pj->mpi", path[:, :3, :3], directions).reshape(-1, 3)
        hits = cast(origins, origins + self.max_range * directions_world)
        ranges = hits.fraction * self.max_range
        measured = (hits.body >= 0) & (ranges >= self.min_range)

        num_shadowed = 0
        if self.receiver_check and np.any(measured):
            index = np.nonzero(measured)[0]
            receivers = np.repeat(path[:, :3, :3] @ self.receiver_sensor + path[:, :3, 3], num_beams, axis=0)[index]
            seen = receiver_sees(cast, receivers, hits.point[index], self.visibility_tolerance_m)
            num_shadowed = int(np.count_nonzero(~seen))
            measured[index[~seen]] = False

        index = np.nonzero(measured)[0]
        profile = (index // num_beams).astype(np.int32)
        beam = (index % num_beams).astype(np.int32)
        true_ranges = ranges[index]
        noisy_ranges = true_ranges
        if self.range_noise_sigma > 0:
            noisy_ranges = true_ranges + self.range_noise_sigma * standard_normal(rng, (index.size,)).astype(np.float64)
        points_true = directions[beam] * true_ranges[:, None]
        points = directions[beam] * noisy_ranges[:, None]
        scan = RangeScan(points_sensor=points, T_world_sensor=path[profile],
                         stamp=world.time if stamp is None else float(stamp))
        return SimScan(scan=scan, hit_body_ids=hits.body[index].astype(np.int32),
                       hit_link_ids=hits.link[index].astype(np.int32),
                       profile_index=profile, beam_index=beam, points_sensor_true=points_true,
                       num_receiver_shadowed=num_shadowed)


def receiver_sees(cast: RayCaster, receivers: np.ndarray, spots: np.ndarray, tolerance_m: float) -> np.ndarray:
    """(N,) bool: the first surface on the ray receiver -> spot (both (N, 3) world points) is
    the spot itself (within tolerance)."""
    offsets = spots - receivers
    lengths = np.linalg.norm(offsets, axis=1, keepdims=True)
    # Run the ray a little past the spot so the spot's own surface is always reached.
    ends = receivers + offsets * (1.0 + 2.0 * tolerance_m / np.maximum(lengths, 1e-9))
    hits = cast(receivers, ends)
    return (hits.body >= 0) & (np.linalg.norm(hits.point - spots, axis=1) <= tolerance_m)


def linear_sweep(T_world_start: np.ndarray, displacement_world: np.ndarray, num_profiles: int) -> np.ndarray:
    """(M, 4, 4) poses moving ``T_world_start`` in a straight line by ``displacement_world``
    (endpoints included), orientation fixed."""
    steps = np.linspace(0.0, 1.0, num_profiles)
    path = np.repeat(np.asarray(T_world_start, dtype=np.float64)[None], num_profiles, axis=0)
    path[:, :3, 3] += steps[:, None] * np.asarray(displacement_world, dtype=np.float64)
    return path
