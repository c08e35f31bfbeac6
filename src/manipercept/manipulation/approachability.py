"""Approachability of a pick against the bin walls (seed 004, Section IV-B, Eq. 1-2).

The gripper rod is a cylinder of radius r whose face is centered on the pick point p (the
patch's surface centroid) and whose axis runs along the approach normal n. The bin's walls
are four finite vertical planes over the inner rectangle of the bin, up to the wall top h_b.
Seen from above, the rod leans toward the walls of the quadrant of (n_x, n_y) (f), and the
wall it would reach first lies g away along that direction (Eq. 1). In the vertical plane of
the rod's axis, the wall's top edge is a point at (g, h) from p with h = h_b - p_z; the rod's
lower surface line passes above it iff g sin(theta) - h cos(theta) >= r, where theta is the
rod's elevation. The smallest such elevation is the required clearance gamma.

What we fixed in Eq. 2. The paper writes gamma = asin(r / sqrt(h^2 + g^2)) + alpha with
tan(alpha) = g / h. Solving its own condition sin(gamma) g - cos(gamma) h = r gives
sqrt(g^2 + h^2) sin(gamma - alpha) = r with tan(alpha) = h / g: alpha is the elevation of the
wall's top edge seen from the pick point. With g / h the clearance would shrink as the point
nears the wall (g -> 0) and get deeper (h up), the opposite of the geometry; with h / g it
grows toward 90 degrees in both cases. All angles are elevations above the bin's floor plane
(theta = atan(n_z / |n_xy|), measured in the same plane as alpha), so theta > gamma is free.

The rod's sides: the paper repeats the analysis on lines shifted sideways by the rod radius.
In a vertical plane shifted by delta = r sin(phi) across the approach direction, the rod's
lower boundary lies r cos(phi) below its axis, so each shifted line is the same problem with
that radius; we take the largest gamma over phi in [-90, 90] degrees (the paper's center and
two side lines, and five between, which matter when the rod meets a wall obliquely). The face:
the rod's face (a disk of radius r normal to n) projects onto the floor plane as an ellipse;
its extent toward each wall must stay below the pick point's distance to that wall.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Walls in the paper's order around the bin, counter-clockwise seen from above (Fig. 8a):
# AB at x = x_max, BC at y = y_max, CD at x = x_min, DA at y = y_min.
WALL_NAMES = ("AB", "BC", "CD", "DA")
_WALL_OUTWARD = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
_SIDE_PHIS = np.radians(np.linspace(-90.0, 90.0, 9))


@dataclass(frozen=True)
class BinGeometry:
    """The bin in the world frame (z up, the floor parallel to the world xy plane).

    Attributes:
        inner_min: (x, y) metres, corner of the inner rectangle at the smallest x and y.
        inner_max: (x, y) metres, the opposite corner.
        floor_z: height of the bin's floor, metres.
        wall_top_z: height of the walls' top edge, metres (h_b of Eq. 2).
    """

    inner_min: tuple[float, float] = (-0.1, -0.075)
    inner_max: tuple[float, float] = (0.1, 0.075)
    floor_z: float = 0.0
    wall_top_z: float = 0.08

    def wall_offsets(self) -> np.ndarray:
        """(4,) signed offsets c of the walls AB, BC, CD, DA: a wall holds x_xy . outward = c."""
        (x0, y0), (x1, y1) = self.inner_min, self.inner_max
        return np.array([x1, y1, -x0, -y0])


@dataclass(frozen=True)
class Approachability:
    """Attributes:
    approachable: the rod reaches the pick point without touching a wall (possibly re-routed).
    adjusted_normal: (3,) unit approach direction to use, world; the input normal when free.
    gamma: required clearance elevation, radians (Eq. 2, largest over the rod's side lines).
    theta: elevation of the input approach normal, radians.
    reason: "free", "re-routed by X deg", or why the pick is skipped.
    """

    approachable: bool
    adjusted_normal: np.ndarray
    gamma: float
    theta: float
    reason: str


def wall_pair(direction_xy: np.ndarray) -> tuple[int, int]:
    """f(n_x, n_y): indices into WALL_NAMES of the two walls in the direction's quadrant."""
    azimuth = np.degrees(np.arctan2(direction_xy[1], direction_xy[0])) % 360.0
    quadrant = int(azimuth // 90.0) % 4
    return quadrant, (quadrant + 1) % 4


def wall_distance(points_xy: np.ndarray, direction_xy: np.ndarray, bin_geometry: BinGeometry) -> np.ndarray:
    """g of Eq. 1: distance from each point along the direction to the nearer wall of f's pair.

    Args:
        points_xy: (M, 2) world xy.
        direction_xy: (2,) horizontal approach direction (any length > 0).
        bin_geometry: the bin.

    Returns:
        (M,) metres, >= 0: 0 for points outside the bin, inf where no wall lies ahead.
    """
    u = np.asarray(direction_xy, dtype=np.float64) / np.linalg.norm(direction_xy)
    walls = list(wall_pair(u))
    points_xy = np.atleast_2d(points_xy)
    rate = _WALL_OUTWARD[walls] @ u  # how fast a step along u approaches each wall
    gap = bin_geometry.wall_offsets()[None, :] - points_xy @ _WALL_OUTWARD.T  # (M, 4), < 0 beyond a wall
    with np.errstate(divide="ignore"):
        along = np.where(rate > 1e-12, gap[:, walls] / rate, np.inf)
    # A rod side line shifted beyond any wall (also one parallel to it) is in that wall.
    return np.where((gap < 0).any(axis=1), 0.0, np.maximum(along.min(axis=1), 0.0))


def clearance_angle(g: np.ndarray, h: np.ndarray | float, radius: np.ndarray | float) -> np.ndarray:
    """gamma of Eq. 2 (corrected, see the module docstring): asin(r / rho) + atan2(h, g).

    Args:
        g: distances to the wall along the approach direction (Eq. 1), metres.
        h: height of the wall's top above the pick point, h_b - p_z, metres (may be < 0).
        radius: the rod's radius in this plane, metres.

    Returns:
        Elevations in radians; pi / 2 or more where no tilt clears the edge.
    """
    g, h, radius = np.broadcast_arrays(np.asarray(g, dtype=np.float64), np.asarray(h, dtype=np.float64),
                                       np.asarray(radius, dtype=np.float64))
    rho = np.hypot(g, h)
    with np.errstate(invalid="ignore", divide="ignore"):
        edge = np.where(np.isinf(g), 0.0, np.arctan2(h, g))  # no wall ahead: nothing to clear
        lean = np.where(rho > radius, np.arcsin(np.clip(radius / rho, 0.0, 1.0)), np.pi / 2)
    return np.where(np.isinf(g), 0.0, edge + lean)


def check_approach(pick_point: np.ndarray, approach_normal: np.ndarray, bin_geometry: BinGeometry, rod_radius: float,
                   max_reroute: float = float(np.radians(15.0)),
                   reroute_margin: float = float(np.radians(1.0))) -> Approachability:
    """Whether the rod reaches ``pick_point`` along ``approach_normal`` without touching a wall.

    Args:
        pick_point: (3,) world, the surface centroid where the rod's face lands.
        approach_normal: (3,) world, pointing out of the surface toward the rod.
        bin_geometry: the bin.
        rod_radius: the rod's radius, metres.
        max_reroute: largest tilt toward vertical the suction cup tolerates (the paper's 15 deg).
        reroute_margin: extra elevation above gamma when re-routing.

    Returns:
        Free (theta > gamma), re-routed (the normal tilted toward vertical to gamma + margin),
        or skipped, with the angles.
    """
    p = np.asarray(pick_point, dtype=np.float64)
    n = np.asarray(approach_normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    horizontal = float(np.hypot(n[0], n[1]))
    theta = float(np.arctan2(n[2], horizontal))
    gamma = 0.0
    adjusted = n
    if horizontal > 1e-9:
        u = n[:2] / horizontal
        across = np.array([-u[1], u[0]])
        shifted = p[:2][None, :] + (rod_radius * np.sin(_SIDE_PHIS))[:, None] * across[None, :]
        g = wall_distance(shifted, u, bin_geometry)
        gamma = float(clearance_angle(g, bin_geometry.wall_top_z - p[2], rod_radius * np.cos(_SIDE_PHIS)).max())
        if theta <= gamma:
            needed = gamma - theta
            if needed >= max_reroute or gamma >= np.pi / 2:
                return Approachability(False, n, gamma, theta, f"skipped: needs {np.degrees(needed):.1f} deg "
                                                                 f"of tilt (limit {np.degrees(max_reroute):.0f})")
            elevation = min(gamma + reroute_margin, np.pi / 2)
            adjusted = np.array([np.cos(elevation) * u[0], np.cos(elevation) * u[1], np.sin(elevation)])
    if not _face_clear(p, adjusted, bin_geometry, rod_radius):
        return Approachability(False, adjusted, gamma, theta, "skipped: rod face within its radius of a wall")
    reason = "free" if adjusted is n else f"re-routed by {np.degrees(np.arccos(np.clip(adjusted @ n, -1, 1))):.1f} deg"
    return Approachability(True, adjusted, gamma, theta, reason)


def _face_clear(p: np.ndarray, n: np.ndarray, bin_geometry: BinGeometry, rod_radius: float) -> bool:
    """The face's projected extent toward each wall, r sqrt(1 - (n . w)^2), stays inside the bin."""
    distance = bin_geometry.wall_offsets() - _WALL_OUTWARD @ p[:2]
    extent = rod_radius * np.sqrt(np.clip(1.0 - (_WALL_OUTWARD @ n[:2]) ** 2, 0.0, 1.0))
    return bool(np.all(distance > extent))
