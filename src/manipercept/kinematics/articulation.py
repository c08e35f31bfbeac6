"""Joints of cabinet fronts: a drawer's translation axis, a door's hinge side and axis, the grasp.

Seed 002 finds a door's rotation axis with a U-Net and keeps it when it lies near the middle of
the front edge farther from the handle (Section 2.3); 88 % of its axes survive. Here the
hinge edge is chosen among the front rectangle's four edges (left and right for doors,
bottom and top for flaps) by a score of cues a person reads the same way:

- distance: the handle sits away from the hinge (the paper's rule), measured as the handle's
  distance from the edge over the front's extent across it;
- orientation: a bar handle is mounted parallel to the hinge (a vertical bar on a door, a
  horizontal one on a flap); this tells doors from flaps, which the distance alone does not
  when the handle is centered;
- shape: doors are taller than wide and flaps wider than tall (a weak prior, for knobs);
- gap: an ajar front stands out of its surround most at its free edge, so the surround just
  outside each edge is measured behind the front's plane (depth) and compared with the
  opposite edge's, the hinge edge having the smaller step. This is the cue that survives a
  handle near the hinge, the paper's failure case, whenever the door is not shut tight; it
  is left out where either edge borders the background (a step beyond ``gap_max_m``) or
  something in front of the plane (the floor below a base unit's door).

The axis is that edge in 3-D (it lies in the front's plane and is parallel to the front's
edge there), set behind the front's outer face by the panel's thickness, where a hinge's
pivot sits.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

import numpy as np

from manipercept.core.camera import CameraIntrinsics
from manipercept.core.config import Range
from manipercept.estimate.front_plane import FrontPlane, FrontRectangle, HandleEstimate, cross3

HingeSide = Literal["left", "right", "bottom", "top"]
"""The hinge edge as the camera sees the front (left = the image's left)."""

SIDES: tuple[HingeSide, ...] = ("left", "right", "bottom", "top")

OPPOSITE: dict[HingeSide, HingeSide] = {"left": "right", "right": "left", "bottom": "top", "top": "bottom"}

DRAWER_MAX_HEIGHT_M = 0.45
"""The tallest drawer front the strong bar cue accepts (``kind_from_cues``)."""

GAP_FLUSH_TOLERANCE_M = 0.01
"""A surround up to this far in front of the front's plane still counts as flush (depth noise)."""


@dataclass(frozen=True)
class HingeConfig:
    """Attributes:
    allow_flaps: horizontal hinges (bottom or top edge) are candidates too.
    orientation_weight: score for an edge parallel to a bar handle (``bar_elongation`` and up).
    bar_elongation: a handle longer than this many times its width is a bar.
    shape_weight: score for an edge along the front's longer side.
    gap_weight: score for an edge with ``gap_scale_m`` less step than the opposite edge (half
        of it added here, half taken from the other).
    gap_scale_m: step difference that earns the full gap score.
    gap_max_m: a step beyond this is the background, not the front's surround: no gap cue.
    gap_band_m: the surround is measured this far (and twice this far) outside each edge.
    gap_agree_m: the two bands' steps must agree this closely (one surface beside the edge:
        an ajar door's neighbour differs by 2 band tan(angle), 1.1 cm at 30 deg) or the edge
        gives no gap cue (past a row's end the carcass's side and the room behind it).
    panel_thickness_m: the hinge pivot's depth behind the front's outer face.
    max_angle_rad: the revolute limits guess is (0, this).
    drawer_travel_m: the prismatic limits guess is (0, this).
    """

    allow_flaps: bool = True
    orientation_weight: Annotated[float, Range(0.0, 10.0)] = 0.6
    bar_elongation: Annotated[float, Range(1.0, 100.0)] = 2.0
    shape_weight: Annotated[float, Range(0.0, 10.0)] = 0.1
    gap_weight: Annotated[float, Range(0.0, 10.0)] = 1.0
    gap_scale_m: Annotated[float, Range(0.001, 1.0)] = 0.03
    gap_max_m: Annotated[float, Range(0.001, 10.0)] = 0.12
    gap_band_m: Annotated[float, Range(0.002, 0.2)] = 0.02
    gap_agree_m: Annotated[float, Range(0.0, 1.0)] = 0.015
    panel_thickness_m: Annotated[float, Range(0.0, 0.1)] = 0.018
    max_angle_rad: Annotated[float, Range(0.0, 3.1416)] = float(np.radians(90.0))
    drawer_travel_m: Annotated[float, Range(0.0, 2.0)] = 0.3


@dataclass(frozen=True)
class JointEstimate:
    """A front's joint in the camera frame.

    Attributes:
        kind: "prismatic" or "revolute".
        axis_point: (3,) a point on the axis (a drawer's front center; a door's hinge midpoint).
        axis_direction: (3,) unit; a drawer's opening direction (out of the front), a door's axis
            signed so that a positive angle swings the front toward the camera.
        hinge_side: the hinge edge of a revolute front, None for a drawer.
        limits: (lower, upper) guess in metres or radians.
        scores: each candidate edge's score (revolute), for reports.
    """

    kind: str
    axis_point: np.ndarray
    axis_direction: np.ndarray
    hinge_side: HingeSide | None
    limits: tuple[float, float]
    scores: dict[str, float]


def _edge(rectangle: FrontRectangle, side: HingeSide) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(midpoint, direction along it, outward in-plane direction, length) of one rectangle edge."""
    half_w, half_h = rectangle.width / 2, rectangle.height / 2
    if side in ("left", "right"):
        outward = rectangle.right if side == "right" else -rectangle.right
        return rectangle.center + half_w * outward, rectangle.up, outward, rectangle.height
    outward = rectangle.up if side == "top" else -rectangle.up
    return rectangle.center + half_h * outward, rectangle.right, outward, rectangle.width


def surround_steps(point_map: np.ndarray, intrinsics: CameraIntrinsics, plane: FrontPlane,
                   rectangle: FrontRectangle, band_m: float, agree_m: float = np.inf) -> dict[str, float]:
    """How far behind the front's plane the surround lies just outside each edge (median, metres).

    Points on the plane at ``band_m`` and ``2 band_m`` outside each edge, along its middle
    80 %, are projected into the image and their depth read; NaN where none has depth, or
    where the two bands' medians differ by more than ``agree_m`` (no one surface there).
    """
    height, width = point_map.shape[:2]
    along = np.linspace(-0.4, 0.4, 24)
    edges = [_edge(rectangle, side) for side in SIDES]
    samples = np.stack([(middle + np.outer(along * length, direction))[None]
                        + np.multiply.outer([band_m, 2 * band_m], outward)[:, None]
                        for middle, direction, outward, length in edges]).reshape(-1, 3)
    pixels = np.rint(intrinsics.project(samples)).astype(int)
    inside = (pixels[:, 0] >= 0) & (pixels[:, 0] < width) & (pixels[:, 1] >= 0) & (pixels[:, 1] < height)
    seen = np.full((len(samples), 3), np.nan)
    seen[inside] = point_map[pixels[inside, 1], pixels[inside, 0]]
    behind = -plane.distance(seen).reshape(len(SIDES), 2, -1)
    medians = _finite_medians(behind.reshape(len(SIDES), -1))
    near, far = _finite_medians(behind[:, 0]), _finite_medians(behind[:, 1])
    medians[np.abs(far - near) > agree_m] = np.nan
    return {side: float(value) for side, value in zip(SIDES, medians)}  # NaN where no depth


def _finite_medians(values: np.ndarray) -> np.ndarray:
    """Each row's median of its finite values (NaN for none), in one sort (NaN sorts last):
    np.median per row, or np.nanmedian, cost 3-10x as much."""
    ordered = np.sort(values, axis=1)
    count = np.isfinite(ordered).sum(axis=1)
    rows = np.arange(len(values))
    return (ordered[rows, np.maximum(count - 1, 0) // 2] + ordered[rows, count // 2]) / 2


def edge_at_border(rectangle: FrontRectangle, side: HingeSide, intrinsics: CameraIntrinsics,
                   margin_px: float = 2.0) -> bool:
    """True when the edge's middle projects within ``margin_px`` of the image border (or
    outside it): the front is cut there, and the edge seen is the image's, not the front's."""
    middle = intrinsics.project(_edge(rectangle, side)[0][None])[0]
    return not (margin_px - 0.5 <= middle[0] <= intrinsics.width - 0.5 - margin_px
                and margin_px - 0.5 <= middle[1] <= intrinsics.height - 0.5 - margin_px)


def hinge_scores(rectangle: FrontRectangle, handle: HandleEstimate | None, steps: dict[str, float],
                 config: HingeConfig) -> dict[str, float]:
    """Each candidate edge's score (higher: more likely the hinge); see the module docstring."""
    sides = SIDES if config.allow_flaps else SIDES[:2]
    scores: dict[str, float] = {}
    for side in sides:
        middle, direction, outward, length = _edge(rectangle, side)
        across = rectangle.height if side in ("bottom", "top") else rectangle.width
        score = 0.0
        if handle is not None:
            score += float(np.clip((middle - handle.position) @ outward / across, 0.0, 1.0))
            if handle.elongation >= config.bar_elongation:
                score += config.orientation_weight * abs(float(handle.direction @ direction))
        score += config.shape_weight * float(length >= across)
        step, other = steps.get(side, np.nan), steps.get(OPPOSITE[side], np.nan)
        # A surround in front of the plane (the floor below a base unit, an occluder) is no
        # gap: only steps from flush to gap_max_m behind the front compare.
        if (np.isfinite(step) and np.isfinite(other) and min(step, other) >= -GAP_FLUSH_TOLERANCE_M
                and max(step, other) <= config.gap_max_m):
            score += config.gap_weight * float(np.clip((other - step) / config.gap_scale_m, -1.0, 1.0)) / 2
        scores[side] = score
    return scores


def revolute_joint(plane: FrontPlane, rectangle: FrontRectangle, handle: HandleEstimate | None,
                   steps: dict[str, float], config: HingeConfig) -> JointEstimate:
    """The door's (or flap's) hinge: the best-scored edge, in 3-D, behind the outer face."""
    scores = hinge_scores(rectangle, handle, steps, config)
    return _hinge_joint(plane, rectangle, max((s for s in SIDES if s in scores), key=scores.__getitem__), scores,
                        config)


def other_hinge(joint: JointEstimate, plane: FrontPlane, rectangle: FrontRectangle,
                config: HingeConfig) -> JointEstimate:
    """The same front hinged on the edge opposite ``joint``'s (the next hypothesis to try)."""
    assert joint.hinge_side is not None
    return _hinge_joint(plane, rectangle, OPPOSITE[joint.hinge_side], joint.scores, config)


def _hinge_joint(plane: FrontPlane, rectangle: FrontRectangle, side: HingeSide, scores: dict[str, float],
                 config: HingeConfig) -> JointEstimate:
    middle, direction, outward, _ = _edge(rectangle, side)
    # The free edge lies inward of the hinge; a positive angle moves it toward the camera.
    if cross3(direction, -outward) @ plane.normal < 0:
        direction = -direction
    point = middle - config.panel_thickness_m * plane.normal
    return JointEstimate("revolute", point, direction, side, (0.0, config.max_angle_rad), scores)


def prismatic_joint(plane: FrontPlane, rectangle: FrontRectangle, config: HingeConfig) -> JointEstimate:
    """The drawer's slide: along the front's normal, out of the front, through its center."""
    return JointEstimate("prismatic", rectangle.center.copy(), plane.normal.copy(), None,
                         (0.0, config.drawer_travel_m), {})


def kind_from_cues(rectangle: FrontRectangle, handle: HandleEstimate | None,
                   config: HingeConfig) -> tuple[str, bool]:
    """(joint kind, strong) a front's geometry suggests, as a detector's cues would.

    Strong: a bar (``bar_elongation``) within 30 deg of the vertical is a door's (drawers carry
    horizontal bars); a horizontal bar centred across a front no taller than
    ``DRAWER_MAX_HEIGHT_M`` and wider than tall is a drawer's (a flap's bar sits by its free
    edge on a taller front). Weak otherwise: a handle in the middle third across the front is
    a drawer's, off it a door's; without a handle a front wider than tall is a drawer.
    """
    if handle is None:
        return ("prismatic" if rectangle.width >= rectangle.height else "revolute"), False
    across = float(rectangle.coordinates(handle.position[None])[0, 0])
    centred = abs(across) <= rectangle.width / 6
    if handle.elongation >= config.bar_elongation:
        if abs(float(handle.direction @ rectangle.up)) >= np.cos(np.radians(30.0)):
            return "revolute", True
        if (abs(float(handle.direction @ rectangle.right)) >= np.cos(np.radians(30.0)) and centred
                and rectangle.height <= min(DRAWER_MAX_HEIGHT_M, rectangle.width)):
            return "prismatic", True
    return ("prismatic" if centred else "revolute"), False


def grasp_pose(handle: HandleEstimate, normal: np.ndarray) -> np.ndarray:
    """(4, 4) T_camera_grasp at the handle: z along -normal (the approach), y across the bar
    (the fingers' closing direction, ``sim/grippers.py``'s convention), x = y x z."""
    z = -np.asarray(normal, dtype=np.float64)
    y = cross3(normal, handle.direction)
    y /= np.linalg.norm(y)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = cross3(y, z), y, z, handle.position
    return T
