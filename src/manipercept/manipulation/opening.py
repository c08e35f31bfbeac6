"""Opening an articulated front from its estimated motion (seed 002, "closing the loop").

Given what the estimation found for one front (a prismatic or revolute joint: axis point and
direction, the handle, the front's outward normal and a grasp pose), the plan is the gripper
poses a robot follows: a pre-grasp in front of the handle, the grasp, and the pull. A drawer is
pulled along a straight line on the axis; a door or flap is swung on an arc about the estimated
axis, the gripper turning with it so that the grasp stays rigid. The sense of the motion is
chosen so that the handle first moves out of the front (towards its normal side).

During the pull the motion follows the front, not the plan (Jain & Kemp, "Pulling open doors
and drawers: coordinating an omni-directional base and a compliant arm with equilibrium point
control", ICRA 2010): :class:`EquilibriumPointPull` fits the handle's sensed trajectory online
with a circle (a door or flap; least squares) or a line (a drawer) and sets the next equilibrium
point of the compliant grasp ahead of the sensed handle along the fitted motion, its lead capped
so that the wrist's spring never pulls harder than the lead allows. The estimated axis only
starts the pull (until the handle has moved ``fit_min_travel``); the fit is also an axis
estimate of its own, after the opening.

Grasp pose convention: ``T_world_grasp`` is the gripper's tool frame at the grasp, its origin at
the handle, z the approach direction (into the front) and y the direction the jaws close in.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

import numpy as np

from manipercept.core.config import Range
from manipercept.core.se3 import make_T, rotation_from_axis_angle
from manipercept.errors import InputError

JointKind = Literal["prismatic", "revolute"]


@dataclass(frozen=True)
class OpeningConfig:
    """How far and how a front is pulled open, and what counts as success.

    Attributes:
        open_fraction: success when the joint has moved by this fraction of its range.
        pull_distance: metres a drawer is pulled along its axis (beyond what the fraction
            needs, so the compliant grasp's lag does not fall short).
        pull_angle_rad: radians a door or flap is swung about its axis.
        steps: number of poses on the pull path.
        approach_offset: metres the pre-grasp stands off the handle along the front normal.
        force_limit_n: largest force in newtons the gripper may pull the handle with; a pull
            that needs more stops and fails.
        pull_speed: metres per second of the grasp point along the pull path.
        pull_angular_speed: radians per second a door or flap swings at most: its joint's
            friction and damping act through the handle's lever, so a handle near the hinge
            (a 5 cm lever at 0.1 m/s: 2 rad/s, over 40 N) is pulled slower; a handle 0.33 m
            or more from the hinge keeps ``pull_speed``.
        control_period_s: seconds between equilibrium points (the sensed pose read, the fit
            and the next point set).
        max_lead: metres the equilibrium point may run ahead of the sensed handle along the
            fitted motion: with the wrist's stiffness it bounds the pulling force (0.015 m at
            2000 N/m: 30 N, enough for a 1 N m hinge friction at a 5 cm lever).
        fit_min_travel: metres the handle moves from the grasp before its trajectory is fitted
            (until then the estimated axis leads the pull).
        max_duration_s: the pull stops after this long when it has not swung or slid its full
            angle or distance: the front stalled under the force limit (the capped lead holds
            the force there), which the robot feels as it does the limit.
    """

    open_fraction: Annotated[float, Range(0.01, 1.0)] = 0.3
    pull_distance: Annotated[float, Range(0.001, 2.0)] = 0.12
    pull_angle_rad: Annotated[float, Range(0.01, 3.1416)] = float(np.radians(45.0))
    steps: Annotated[int, Range(1, 1000)] = 24
    approach_offset: Annotated[float, Range(0.0, 1.0)] = 0.08
    force_limit_n: Annotated[float, Range(0.1, 10000.0)] = 40.0
    pull_speed: Annotated[float, Range(0.001, 2.0)] = 0.1
    pull_angular_speed: Annotated[float, Range(0.001, 10.0)] = 0.3
    control_period_s: Annotated[float, Range(0.001, 1.0)] = 0.05
    max_lead: Annotated[float, Range(0.0001, 0.5)] = 0.015
    fit_min_travel: Annotated[float, Range(0.001, 1.0)] = 0.03
    max_duration_s: Annotated[float, Range(0.1, 120.0)] = 5.0


@dataclass(frozen=True)
class OpeningPlan:
    """Gripper poses that open one front.

    Attributes:
        kind: "prismatic" (straight pull) or "revolute" (arc).
        axis_point: (3,) world point on the estimated axis.
        axis_direction: (3,) unit world direction, signed so that positive motion opens.
        front_normal: (3,) unit outward normal of the front, world.
        T_world_pregrasp: (4, 4) tool pose ``approach_offset`` out of the grasp along the normal.
        T_world_grasp: (4, 4) tool pose at the grasp.
        T_world_path: (steps, 4, 4) tool poses of the pull after the grasp, in order.
    """

    kind: JointKind
    axis_point: np.ndarray
    axis_direction: np.ndarray
    front_normal: np.ndarray
    T_world_pregrasp: np.ndarray
    T_world_grasp: np.ndarray
    T_world_path: np.ndarray


def _unit(vector: np.ndarray, name: str) -> np.ndarray:
    vector = np.asarray(vector, dtype=np.float64).reshape(-1)
    norm = float(np.linalg.norm(vector)) if vector.shape == (3,) else 0.0
    if not np.isfinite(norm) or norm < 1e-9:
        raise InputError("opening plan", f"{name} must be a finite non-zero 3-vector")
    return vector / norm


def plan_opening(kind: JointKind, axis_point: np.ndarray, axis_direction: np.ndarray, handle_position: np.ndarray,
                 front_normal: np.ndarray, grasp_pose: np.ndarray, config: OpeningConfig | None = None) -> OpeningPlan:
    """The pre-grasp, grasp and pull path that open a front along its estimated motion.

    Args:
        kind: "prismatic" or "revolute".
        axis_point: (3,) world point on the axis (for a drawer any point; unused by the line).
        axis_direction: (3,) world direction of the axis, either sign.
        handle_position: (3,) world position of the handle.
        front_normal: (3,) outward normal of the front, world.
        grasp_pose: (4, 4) ``T_world_grasp``, the tool at the handle (module docstring).
        config: distances, angle and number of steps.

    Returns:
        The plan; the pull starts one step after the grasp.

    Raises:
        InputError: an unknown kind, a zero or non-finite vector, a grasp pose that is not a
            rigid transform, or a revolute axis through the handle (no arc to pull along).
    """
    cfg = config or OpeningConfig()
    if kind not in ("prismatic", "revolute"):
        raise InputError("opening plan", f"kind must be 'prismatic' or 'revolute', got {kind!r}")
    direction, normal = _unit(axis_direction, "axis_direction"), _unit(front_normal, "front_normal")
    point = np.asarray(axis_point, dtype=np.float64).reshape(3)
    handle = np.asarray(handle_position, dtype=np.float64).reshape(3)
    T_grasp = np.asarray(grasp_pose, dtype=np.float64)
    if T_grasp.shape != (4, 4) or not np.allclose(T_grasp[:3, :3] @ T_grasp[:3, :3].T, np.eye(3), atol=1e-6):
        raise InputError("opening plan", "grasp_pose must be a 4x4 rigid transform")
    fractions = np.arange(1, cfg.steps + 1) / cfg.steps
    if kind == "prismatic":
        # Pull out of the front; the sign of an estimated direction is arbitrary.
        direction = direction if direction @ normal >= 0.0 else -direction
        path = [make_T(None, s * cfg.pull_distance * direction) @ T_grasp for s in fractions]
    else:
        # Positive rotation about the axis moves the handle with velocity direction x lever.
        outward = np.cross(direction, handle - point) @ normal
        if abs(outward) < 1e-6:
            raise InputError("opening plan", "the handle lies on the rotation axis (or moves along the front)")
        direction = direction if outward > 0.0 else -direction
        path = [_rotation_about(point, direction, s * cfg.pull_angle_rad) @ T_grasp for s in fractions]
    T_pregrasp = make_T(None, cfg.approach_offset * normal) @ T_grasp
    return OpeningPlan(kind, point, direction, normal, T_pregrasp, T_grasp, np.array(path))


def _rotation_about(point: np.ndarray, direction: np.ndarray, angle: float) -> np.ndarray:
    """(4, 4) rotation by ``angle`` about the line through ``point`` along ``direction``."""
    R = rotation_from_axis_angle(direction, angle)
    return make_T(R, point - R @ point)


@dataclass(frozen=True)
class MechanismFit:
    """A joint fitted to the handle's trajectory: a circle about an axis or a line.

    Attributes:
        kind: "revolute" (circle) or "prismatic" (line).
        axis_point: (3,) the circle's centre, or the trajectory's mean for a line.
        axis_direction: (3,) unit: the circle's normal, signed so that positive rotation
            continues the trajectory, or the line's direction along it.
        radius: metres from the axis to the trajectory (inf for a line).
        rms_m: root mean square distance of the positions from the fitted circle or line.
    """

    kind: JointKind
    axis_point: np.ndarray
    axis_direction: np.ndarray
    radius: float
    rms_m: float


def fit_line(positions: np.ndarray) -> MechanismFit:
    """Least-squares line through (n, 3) positions in trajectory order (principal direction).

    Raises:
        InputError: fewer than 2 positions, or all in one place.
    """
    points = _trajectory(positions, 2)
    mean = points.mean(axis=0)
    _, _, Vt = np.linalg.svd(points - mean)
    direction = Vt[0] if Vt[0] @ (points[-1] - points[0]) >= 0.0 else -Vt[0]
    offsets = points - mean
    across = offsets - np.outer(offsets @ direction, direction)
    return MechanismFit("prismatic", mean, direction, float("inf"), float(np.sqrt(np.mean(np.sum(across**2, 1)))))


def fit_circle(positions: np.ndarray) -> MechanismFit:
    """Least-squares circle through (n, 3) positions in trajectory order: the plane by SVD, then
    the algebraic (Kasa) circle in it, one linear solve; numpy, as no library here fits a
    circle in 3-D.

    Raises:
        InputError: fewer than 3 positions, or collinear ones (no circle).
    """
    points = _trajectory(positions, 3)
    mean = points.mean(axis=0)
    _, singular, Vt = np.linalg.svd(points - mean)
    if singular[1] < 1e-9:
        raise InputError("circle fit", "the positions are collinear: no circle")
    u, v, normal = Vt
    xy = (points - mean) @ np.column_stack([u, v])
    # x^2 + y^2 = 2 a x + 2 b y + c, linear in (a, b, c).
    A = np.column_stack([2.0 * xy, np.ones(len(xy))])
    (a, b, c), *_ = np.linalg.lstsq(A, np.sum(xy**2, axis=1), rcond=None)
    radius = float(np.sqrt(max(c + a * a + b * b, 0.0)))
    centre = mean + a * u + b * v
    if np.cross(normal, points[0] - centre) @ (points[-1] - points[0]) < 0.0:
        normal = -normal
    distances = np.hypot(*(xy - [a, b]).T) - radius
    off_plane = (points - mean) @ normal
    return MechanismFit("revolute", centre, normal, radius, float(np.sqrt(np.mean(distances**2 + off_plane**2))))


def _trajectory(positions: np.ndarray, least: int) -> np.ndarray:
    points = np.asarray(positions, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) < least or not np.all(np.isfinite(points)):
        raise InputError("trajectory fit", f"need at least {least} finite 3-D positions, got shape {points.shape}")
    if np.ptp(points, axis=0).max() < 1e-9:
        raise InputError("trajectory fit", "the positions are all in one place")
    return points


class EquilibriumPointPull:
    """Equilibrium point control of one pull (Jain & Kemp 2010): the next setpoint of the
    compliant grasp from the handle's sensed trajectory.

    Each call of :meth:`setpoint` adds the sensed grasp pose to the trajectory, refits the
    mechanism (a circle for a revolute plan, a line for a prismatic one) once the handle has
    moved ``fit_min_travel`` from the grasp, and returns the sensed pose moved along the fitted
    motion by the lead: the previous setpoint's lead over the sensed handle plus one period's
    advance (``pull_speed``, a door at most ``pull_angular_speed``), capped at ``max_lead``.
    Before the fit (or where it fails: a radius under 1 cm or over 5 m) the plan's estimated
    axis stands in. A pull is done once the sensed handle has swung ``pull_angle_rad`` or slid
    ``pull_distance`` about the current axis.

    Attributes:
        plan: the plan the pull starts from (its kind, grasp and estimated axis).
        positions: the sensed handle positions so far, the grasp first.
        fit: the latest fit, None before the first.
    """

    def __init__(self, plan: OpeningPlan, config: OpeningConfig) -> None:
        self.plan, self.config = plan, config
        self.positions: list[np.ndarray] = [plan.T_world_grasp[:3, 3].copy()]
        self.fit: MechanismFit | None = None

    @property
    def axis(self) -> tuple[np.ndarray, np.ndarray]:
        """(point, unit direction) the pull follows now: the fit's, else the estimate's."""
        if self.fit is not None:
            return self.fit.axis_point, self.fit.axis_direction
        return self.plan.axis_point, self.plan.axis_direction

    def travel(self) -> float:
        """Radians (door) or metres (drawer) the sensed handle has moved from the grasp about the
        current axis."""
        return self._offset(self.positions[0], self.positions[-1])

    def done(self) -> bool:
        """Whether the handle has moved the plan's full angle or distance."""
        full = self.config.pull_angle_rad if self.plan.kind == "revolute" else self.config.pull_distance
        return self.travel() >= full

    def setpoint(self, T_world_sensed: np.ndarray, T_world_setpoint: np.ndarray) -> np.ndarray:
        """The next equilibrium point.

        Args:
            T_world_sensed: (4, 4) the grasp's sensed pose (the arm's forward kinematics through
                the compliant wrist's deflection): where the handle is.
            T_world_setpoint: (4, 4) the setpoint commanded last (the grasp pose at the start).

        Returns:
            (4, 4) the tool pose to command for the next ``control_period_s``.
        """
        cfg = self.config
        sensed = np.asarray(T_world_sensed, dtype=np.float64)
        position = sensed[:3, 3]
        if np.linalg.norm(position - self.positions[-1]) > 1e-5:
            self.positions.append(position.copy())
        if np.linalg.norm(position - self.positions[0]) >= cfg.fit_min_travel:
            self._refit()
        lead = self._offset(position, np.asarray(T_world_setpoint, dtype=np.float64)[:3, 3])
        if self.plan.kind == "revolute":
            lever = max(self._lever(position), 1e-3)
            advance = min(cfg.pull_speed / lever, cfg.pull_angular_speed) * cfg.control_period_s
            lead = float(np.clip(lead + advance, 0.0, cfg.max_lead / lever))
            point, direction = self.axis
            R = rotation_from_axis_angle(direction, lead)
            return make_T(R, point - R @ point) @ sensed
        lead = float(np.clip(lead + cfg.pull_speed * cfg.control_period_s, 0.0, cfg.max_lead))
        return make_T(None, lead * self.axis[1]) @ sensed

    def _refit(self) -> None:
        fitter = fit_circle if self.plan.kind == "revolute" else fit_line
        try:
            fit = fitter(np.array(self.positions))
        except InputError:
            return
        if fit.kind == "prismatic" or 0.01 <= fit.radius <= 5.0:
            self.fit = fit

    def _lever(self, position: np.ndarray) -> float:
        point, direction = self.axis
        offset = position - point
        return float(np.linalg.norm(offset - (offset @ direction) * direction))

    def _offset(self, start: np.ndarray, end: np.ndarray) -> float:
        """Signed motion from ``start`` to ``end``: the angle about the current axis (door) or the
        distance along it (drawer)."""
        point, direction = self.axis
        if self.plan.kind == "prismatic":
            return float((end - start) @ direction)
        a, b = start - point, end - point
        return float(np.arctan2(np.cross(a, b) @ direction, a @ b - (a @ direction) * (b @ direction)))
