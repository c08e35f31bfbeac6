"""A synthetic scan of a heap of pellets in a bin, with the truth (seed 004's setting, no simulator).

Pellets (black cylinders, radius 6 +- 0.5 mm, height 14-17 mm) are dropped one by one into a
bin at random positions and orientations, each at the lowest height where it touches no pellet
already there (surface samples tested inside the others' cylinders, so interpenetration stays
below the ~1.5 mm sample spacing); then a top-down scanner's view: one vertical ray per cell of
a regular xy grid (the laser line along x, the sweep along y), the first hit of pellets, floor,
wall tops and the table outside, range noise along the ray. The visible fraction of a pellet is
the share of its own top-down footprint where it is the first hit: its camera-facing surface
that nothing covers. One ``seed`` draws the positions, orientations, sizes and noise.

``manipercept bench pellet-bin`` and the pellet-bin tests run on these scans.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from manipercept.core.se3 import basis_across
from manipercept.manipulation.approachability import BinGeometry
from manipercept.sim.rays import cylinder_entry

HEAP_BIN = BinGeometry(inner_min=(-0.075, -0.06), inner_max=(0.075, 0.06), floor_z=0.0, wall_top_z=0.08)
WALL_THICKNESS = 0.003
TABLE_BELOW_FLOOR = 0.01


@dataclass(frozen=True)
class PelletHeap:
    """A synthetic scan of pellets in a bin, with the truth.

    Attributes:
        points_world: (N, 3) scan points, world frame (z up, the scanner above).
        point_pellet: (N,) index of the pellet each point lies on, -1 for floor, walls, table.
        point_on_cap: (N,) True where the point lies on a pellet's flat end.
        centers: (P, 3) pellet centers, world.
        axes: (P, 3) unit pellet axes (z >= 0).
        radii: (P,) metres.
        heights: (P,) metres.
        visible_fraction: (P,) share of each pellet's top-down footprint the scanner sees.
        bin_geometry: the bin.
    """

    points_world: np.ndarray
    point_pellet: np.ndarray
    point_on_cap: np.ndarray
    centers: np.ndarray
    axes: np.ndarray
    radii: np.ndarray
    heights: np.ndarray
    visible_fraction: np.ndarray
    bin_geometry: BinGeometry


def pellet_heap(count: int = 125, seed: int = 0, bin_geometry: BinGeometry = HEAP_BIN, spacing: float = 0.0006,
                range_noise: float = 0.0002, radius: float = 0.006, radius_tolerance: float = 0.0005,
                height_range: tuple[float, float] = (0.014, 0.017)) -> PelletHeap:
    """A heap of ``count`` pellets dropped into the bin, scanned from above.

    Args:
        count: pellets.
        seed: of the random generator (positions, orientations, sizes, noise).
        bin_geometry: the bin; the scan also covers a 5 mm band around it.
        spacing: of the scan grid, metres.
        range_noise: standard deviation of the range (z) noise, metres.
        radius: nominal pellet radius; each is drawn within +- ``radius_tolerance``.
        radius_tolerance: metres.
        height_range: (min, max) pellet height, metres.
    """
    rng = np.random.default_rng(seed)
    centers, axes, radii, heights = drop_pellets(count, rng, bin_geometry, radius, radius_tolerance, height_range)
    return scan_top_down(centers, axes, radii, heights, bin_geometry, rng, spacing, range_noise)


def drop_pellets(count: int, rng: np.random.Generator, bin_geometry: BinGeometry, radius: float,
                 radius_tolerance: float, height_range: tuple[float, float]):
    """Places pellets one by one at the lowest free height over a random spot.

    Returns:
        centers (P, 3), unit axes (P, 3), radii (P,), heights (P,); P < ``count`` when the
        bin is full (a pellet finds no free spot below the wall top in 50 tries).
    """
    template_caps, template_side = _surface_template()
    centers: list[np.ndarray] = []
    axes: list[np.ndarray] = []
    radii: list[float] = []
    heights: list[float] = []
    samples: list[np.ndarray] = []
    lo, hi = np.array(bin_geometry.inner_min), np.array(bin_geometry.inner_max)
    for _ in range(count):
        r = radius + rng.uniform(-radius_tolerance, radius_tolerance)
        h = rng.uniform(*height_range)
        axis = rng.normal(size=3)
        axis = axis / np.linalg.norm(axis) * np.sign(axis[2] or 1.0)
        # Half extents of the pellet along x, y, z: its bounding box.
        half = 0.5 * h * np.abs(axis) + r * np.sqrt(np.clip(1.0 - axis ** 2, 0.0, 1.0))
        local = _posed_template(template_caps, template_side, axis, r, h)  # (S, 3) about the center
        for _ in range(50):
            xy = rng.uniform(lo + half[:2], hi - half[:2])
            z = _lowest_free_z(xy, local, (axis, r, h), half, bin_geometry, centers, axes, radii, heights, samples)
            if z is not None:
                break
        else:
            break
        centers.append(np.array([xy[0], xy[1], z]))
        axes.append(axis)
        radii.append(r)
        heights.append(h)
        samples.append(local + centers[-1])
    return np.array(centers).reshape(-1, 3), np.array(axes).reshape(-1, 3), np.array(radii), np.array(heights)


def _surface_template() -> tuple[np.ndarray, np.ndarray]:
    """Samples ~1.5 mm apart on a unit-radius cylinder of unit height: (cap rho, phi) and (side t, phi)."""
    rings = [(rho, phi) for rho, n in ((0.0, 1), (0.33, 8), (0.67, 16), (1.0, 24))
             for phi in np.linspace(0, 2 * np.pi, n, endpoint=False)]
    side = [(t, phi) for t in np.linspace(-0.5, 0.5, 11) for phi in np.linspace(0, 2 * np.pi, 24, endpoint=False)]
    return np.array(rings), np.array(side)


def _posed_template(caps: np.ndarray, side: np.ndarray, axis: np.ndarray, r: float, h: float) -> np.ndarray:
    u, v = basis_across(axis)
    rho = np.concatenate([caps[:, 0], caps[:, 0], np.ones(len(side))]) * r
    phi = np.concatenate([caps[:, 1], caps[:, 1], side[:, 1]])
    t = np.concatenate([np.full(len(caps), 0.5), np.full(len(caps), -0.5), side[:, 0]]) * h
    return t[:, None] * axis + (rho * np.cos(phi))[:, None] * u + (rho * np.sin(phi))[:, None] * v


def _lowest_free_z(xy, local, shape, half, bin_geometry, centers, axes, radii, heights, samples) -> float | None:
    """Lowest center height where the pellet touches neither the floor nor the pellets near it.

    A vertical line meets a cylinder in one interval of z, so each sample of the candidate
    over another pellet, and each sample of that pellet under the candidate, forbids one
    interval of the candidate's height; the answer is the lowest height in none of them.
    ``local``: the candidate's surface samples about its center; ``shape``: its (axis, r, h).
    """
    lowest = bin_geometry.floor_z + half[2]
    starts, ends = [], []
    for j, c in enumerate(centers):
        if np.linalg.norm(c[:2] - xy) > 0.03:  # farther than two pellet diagonals
            continue
        low, high = _vertical_extent(xy + local[:, :2], c, axes[j], radii[j], heights[j])
        starts.append(low - local[:, 2])
        ends.append(high - local[:, 2])
        low, high = _vertical_extent(samples[j][:, :2], np.array([xy[0], xy[1], 0.0]), *shape)
        starts.append(samples[j][:, 2] - high)
        ends.append(samples[j][:, 2] - low)
    start, end = np.concatenate(starts or [[]]), np.concatenate(ends or [[]])
    keep = (end > start) & (end > lowest)
    order = np.argsort(start[keep])
    start, end = start[keep][order], end[keep][order]
    if len(start):
        # Highest forbidden z among the intervals before each one: where an interval starts
        # above it, the candidate fits in between.
        before = np.concatenate([[lowest], np.maximum(lowest, np.maximum.accumulate(end))[:-1]])
        gap = start > before
        lowest = float(before[np.argmax(gap)]) if gap.any() else float(end.max())
    return None if lowest > bin_geometry.wall_top_z - half[2] else float(lowest)


def _vertical_extent(points_xy: np.ndarray, center: np.ndarray, axis: np.ndarray, r: float, h: float):
    """(M,) z interval [low, high] of each vertical line through ``points_xy`` inside a cylinder; low >= high: none."""
    wx, wy = points_xy[:, 0] - center[0], points_xy[:, 1] - center[1]
    s0 = wx * axis[0] + wy * axis[1]  # (w . a) at z = center z
    az = axis[2]
    # Infinite cylinder: (1 - az^2) dz^2 - 2 s0 az dz + (wx^2 + wy^2 - s0^2 - r^2) <= 0.
    a, b, c = 1.0 - az * az, -s0 * az, wx * wx + wy * wy - s0 * s0 - r * r
    if a > 1e-12:
        root = np.sqrt(np.maximum(b * b - a * c, 0.0))
        inside = b * b - a * c > 0
        low, high = np.where(inside, (-b - root) / a, np.inf), np.where(inside, (-b + root) / a, -np.inf)
    else:  # a vertical axis: the whole line or nothing
        low, high = np.where(c <= 0, -np.inf, np.inf), np.where(c <= 0, np.inf, -np.inf)
    if abs(az) > 1e-12:  # the slab |s0 + az dz| <= h / 2
        slab = np.sort(np.column_stack([(-0.5 * h - s0) / az, (0.5 * h - s0) / az]), axis=1)
        low, high = np.maximum(low, slab[:, 0]), np.minimum(high, slab[:, 1])
    else:
        outside = np.abs(s0) > 0.5 * h
        low, high = np.where(outside, np.inf, low), np.where(outside, -np.inf, high)
    return low + center[2], high + center[2]


def ray_cylinder(origins: np.ndarray, directions: np.ndarray, center: np.ndarray, axis: np.ndarray,
                 r: float, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """First hits of rays on a closed cylinder.

    Args:
        origins: (M, 3) ray origins.
        directions: (M, 3) unit ray directions.
        center, axis, r, h: the cylinder (unit axis, radius, full height).

    Returns:
        t (M,) distances (inf = miss), on_cap (M,) bool, normals (M, 3) outward at the hit.
    """
    # The cylinder's frame: axis as z; the entry is sim.rays' exact one.
    R = np.column_stack([*basis_across(axis), axis])
    t, normal_local, on_cap = cylinder_entry((origins - center) @ R, directions @ R, r, 0.5 * h)
    return t, on_cap, normal_local @ R.T


def scan_top_down(centers: np.ndarray, axes: np.ndarray, radii: np.ndarray, heights: np.ndarray,
                  bin_geometry: BinGeometry, rng: np.random.Generator, spacing: float = 0.0006,
                  range_noise: float = 0.0002) -> PelletHeap:
    """A top-down scanner's points of the pellets, the bin floor, the wall tops and the table.

    Args:
        centers, axes, radii, heights: the pellets (P, 3), (P, 3), (P,), (P,).
        bin_geometry: the bin; walls are ``WALL_THICKNESS`` thick, the table 10 mm below the floor.
        rng: for the noise.
        spacing: scan grid, metres.
        range_noise: z noise standard deviation, metres.
    """
    lo = np.array(bin_geometry.inner_min) - 0.005
    hi = np.array(bin_geometry.inner_max) + 0.005
    xs = np.arange(lo[0], hi[0], spacing)
    ys = np.arange(lo[1], hi[1], spacing)
    gx, gy = np.meshgrid(xs, ys)
    inner = ((gx > bin_geometry.inner_min[0]) & (gx < bin_geometry.inner_max[0])
             & (gy > bin_geometry.inner_min[1]) & (gy < bin_geometry.inner_max[1]))
    wall = ((gx > bin_geometry.inner_min[0] - WALL_THICKNESS) & (gx < bin_geometry.inner_max[0] + WALL_THICKNESS)
            & (gy > bin_geometry.inner_min[1] - WALL_THICKNESS) & (gy < bin_geometry.inner_max[1] + WALL_THICKNESS)
            & ~inner)
    top = np.where(inner, bin_geometry.floor_z, np.where(wall, bin_geometry.wall_top_z,
                                                         bin_geometry.floor_z - TABLE_BELOW_FLOOR)).ravel()
    owner = np.full(top.shape, -1)
    on_cap = np.zeros(top.shape, dtype=bool)
    footprint = np.zeros(len(centers), dtype=np.int64)
    sky = bin_geometry.wall_top_z + 1.0
    for p, (c, a, r, h) in enumerate(zip(centers, axes, radii, heights)):
        half = 0.5 * h * np.abs(a[:2]) + r * np.sqrt(np.clip(1.0 - a[:2] ** 2, 0.0, 1.0))
        ix = np.flatnonzero((xs >= c[0] - half[0]) & (xs <= c[0] + half[0]))
        iy = np.flatnonzero((ys >= c[1] - half[1]) & (ys <= c[1] + half[1]))
        cells = (iy[:, None] * len(xs) + ix[None, :]).ravel()
        origins = np.column_stack([gx.ravel()[cells], gy.ravel()[cells], np.full(len(cells), sky)])
        t, cap, _ = ray_cylinder(origins, np.tile([0.0, 0.0, -1.0], (len(cells), 1)), c, a, r, h)
        hit = np.isfinite(t)
        footprint[p] = np.count_nonzero(hit)
        z = sky - t[hit]
        cells, cap = cells[hit], cap[hit]
        higher = z > top[cells]
        top[cells[higher]] = z[higher]
        owner[cells[higher]] = p
        on_cap[cells[higher]] = cap[higher]
    visible = np.bincount(owner[owner >= 0], minlength=len(centers)) / np.maximum(footprint, 1)
    jitter = rng.normal(0.0, 0.05 * spacing, (top.size, 2))
    points = np.column_stack([gx.ravel() + jitter[:, 0], gy.ravel() + jitter[:, 1],
                              top + rng.normal(0.0, range_noise, top.size)])
    return PelletHeap(points, owner, on_cap, centers, axes, radii, heights, visible, bin_geometry)
