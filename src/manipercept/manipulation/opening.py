"""Opening an articulated front from its estimated motion (seed 002, "closing the loop").

Given what the estimation found for one front (a prismatic or revolute joint: axis point and
direction, the handle, the front's outward normal and a grasp pose), the plan is the gripper
poses a robot follows: a pre-grasp in front of the handle, the grasp, and the pull. A drawer is
pulled along a straight line on the axis; a door or flap is swung on an arc about the estimated
axis, the gripper turning with it so that the grasp stays rigid. The sense of the motion is
chosen so that the handle first moves out of the front (towards its normal side).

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
    """

    open_fraction: Annotated[float, Range(0.01, 1.0)] = 0.3
    pull_distance: Annotated[float, Range(0.001, 2.0)] = 0.12
    pull_angle_rad: Annotated[float, Range(0.01, 3.1416)] = float(np.radians(45.0))
    steps: Annotated[int, Range(1, 1000)] = 24
    approach_offset: Annotated[float, Range(0.0, 1.0)] = 0.08
    force_limit_n: Annotated[float, Range(0.1, 10000.0)] = 40.0
    pull_speed: Annotated[float, Range(0.001, 2.0)] = 0.1
    pull_angular_speed: Annotated[float, Range(0.001, 10.0)] = 0.3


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
