"""Grippers that can fail the way real ones do.

:class:`SuctionGripper` is a cup body on the flange that holds an object only when its rim
seals on one gently curved surface, approached within its tilt limit, with a load the vacuum
can carry; it lets go when the load pulls harder than the vacuum. :class:`ParallelGripper`
closes the Panda's own fingers under a force limit and holds by friction alone, so an
off-center grasp slips or misses.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated

import numpy as np
import pybullet as p

from manipercept.core.config import Range
from manipercept.core.se3 import apply, invert, make_T
from manipercept.sim.robot import Arm
from manipercept.sim.world import T_to_pose, World, pose_to_T

GRAVITY = 9.81
_CUP_GROUP = 4  # collision group bit of cups, so their own rays can skip them

RayTest = Callable[[np.ndarray, np.ndarray, int], list[tuple]]
"""``ray_test(starts (n, 3), ends (n, 3), collision_filter_mask)`` -> per ray PyBullet's
``rayTestBatch`` tuple (body, link, fraction, position, normal), body -1 for a miss."""


@dataclass
class SuctionConfig:
    """A bellows suction cup.

    Attributes:
        cup_radius: rim radius in metres.
        cup_length: length of the cup body along its axis in metres.
        max_tilt_rad: largest angle between the cup axis and the surface normal that seals.
        seal_tolerance: largest deviation in metres of the rim (and center) from a plane that
            the bellows absorb; rough, edged or strongly curved surfaces exceed it.
        contact_distance: a ray hit this close to the cup face (metres) counts as touching.
        vacuum_force_N: holding force; heavier objects fail with "load", and a held object is
            lost when the cup must pull harder than this.
        rim_rays: number of rays cast along the axis from the rim.
        mass: mass of the cup body in kg.
        mount_offset: (x, y, z) of the cup's face center in the flange frame, cup axis along
            the flange z; None puts it on the flange z axis just past the arm's own clearance
            (the Panda's fingers).
    """

    cup_radius: Annotated[float, Range(0.0005, 0.1)] = 0.01
    cup_length: Annotated[float, Range(0.001, 1.0)] = 0.03
    max_tilt_rad: Annotated[float, Range(0.0, 1.5708)] = float(np.radians(20.0))
    seal_tolerance: Annotated[float, Range(0.0, 0.1)] = 0.002
    contact_distance: Annotated[float, Range(0.0, 0.1)] = 0.004
    vacuum_force_N: Annotated[float, Range(0.0, 10000.0)] = 15.0
    rim_rays: Annotated[int, Range(3, 360)] = 12
    mass: Annotated[float, Range(0.001, 100.0)] = 0.05
    mount_offset: Annotated[tuple[float, float, float] | None, Range(-1.0, 1.0)] = None


@dataclass(frozen=True)
class SuctionResult:
    """Outcome of :meth:`SuctionGripper.activate`.

    Attributes:
        success: the cup now holds ``body_id``.
        cause: "ok", "no_contact" (nothing within ``contact_distance``), "tilt", "seal" (rim
            not on one surface within ``seal_tolerance``, or the center ray missed), "static"
            (a fixed body such as the table), "load" (weight above the vacuum force) or
            "busy" (already holding).
        body_id, link_index: the surface hit at the cup center (None, -1 if none).
        tilt_rad: angle between the cup axis and the surface normal at the center (NaN if none).
        seal_error_m: largest deviation of rim and center hits from their fitted plane (NaN if none).
        load_N: weight of the hit link in newtons (NaN if not reached).
    """

    success: bool
    cause: str
    body_id: int | None = None
    link_index: int = -1
    tilt_rad: float = float("nan")
    seal_error_m: float = float("nan")
    load_N: float = float("nan")


class SuctionGripper:
    """A cylindrical cup body fixed to the arm's flange, colliding with the world but not the arm.

    Args:
        world: the world the arm is in.
        arm: the arm to mount on.
        config: cup geometry and limits.
        ray_test: casts the cup's probe rays; default PyBullet's ``rayTestBatch``, whose hits on
            curved convex shapes stop up to 1 mm short of the surface (GJK's termination
            distance), too coarse for a small cup on a small cylinder.

    Attributes:
        T_flange_tcp: the cup face center (tool center point) on the flange, z along the cup
            axis out of the face; pass it to ``Arm.move_to`` as ``T_flange_tool``.
        body_id: the cup's body.
        held: (body_id, link_index) of the held object, or None.
        lost: True when a held object was pulled off by a load above the vacuum force.
    """

    def __init__(self, world: World, arm: Arm, config: SuctionConfig | None = None,
                 ray_test: RayTest | None = None) -> None:
        self.config = cfg = config or SuctionConfig()
        self.arm = arm
        self._c = world.client
        self._ray_test = ray_test or self._pybullet_ray_test
        offset = cfg.mount_offset or (0.0, 0.0, arm.model.tool_clearance_m + cfg.cup_length)
        self.T_flange_tcp = make_T(None, offset)
        T_flange_cup = self.T_flange_tcp @ make_T(None, [0.0, 0.0, -cfg.cup_length / 2])
        kwargs = {"physicsClientId": self._c}
        col = p.createCollisionShape(p.GEOM_CYLINDER, radius=cfg.cup_radius, height=cfg.cup_length, **kwargs)
        vis = p.createVisualShape(p.GEOM_CYLINDER, radius=cfg.cup_radius, length=cfg.cup_length,
                                  rgbaColor=(0.15, 0.15, 0.15, 1.0), **kwargs)
        position, quat = T_to_pose(arm.T_world_flange() @ T_flange_cup)
        self.body_id = p.createMultiBody(cfg.mass, col, vis, position, quat, **kwargs)
        p.setCollisionFilterGroupMask(self.body_id, -1, _CUP_GROUP, -1, **kwargs)
        for link in range(-1, p.getNumJoints(arm.body_id, **kwargs)):
            p.setCollisionFilterPair(self.body_id, arm.body_id, -1, link, 0, **kwargs)
        # Constraint frames are given relative to the parent link's center of mass.
        T_com_cup = invert(_T_world_com(arm.body_id, arm.flange_link, self._c)) @ arm.T_world_flange() @ T_flange_cup
        mount_position, mount_quat = T_to_pose(T_com_cup)
        self._mount = p.createConstraint(arm.body_id, arm.flange_link, self.body_id, -1, p.JOINT_FIXED, [0, 0, 0],
                                         mount_position, [0, 0, 0], mount_quat, **kwargs)
        p.changeConstraint(self._mount, maxForce=1000.0, **kwargs)
        self.held: tuple[int, int] | None = None
        self.lost = False
        self._grip: int | None = None
        self._world: World | None = None

    def T_world_tcp(self) -> np.ndarray:
        """Pose of the cup face center, z along the cup axis out of the face."""
        return self.arm.T_world_flange() @ self.T_flange_tcp

    def reset_to_mount(self) -> None:
        """Teleports the cup onto its mount after the arm was teleported (``Arm.reset_joints``).

        Without it the mount constraint drags the cup from where it was across the scene on the
        next step. Not while holding: the held object would stay behind.
        """
        if self.held is not None:
            raise RuntimeError("release the held object before teleporting the cup")
        T_world_cup = self.T_world_tcp() @ make_T(None, [0.0, 0.0, -self.config.cup_length / 2])
        position, quat = T_to_pose(T_world_cup)
        p.resetBasePositionAndOrientation(self.body_id, position, quat, physicsClientId=self._c)
        p.resetBaseVelocity(self.body_id, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], physicsClientId=self._c)

    def activate(self, world: World) -> SuctionResult:
        """Switches the vacuum on: holds the surface under the cup if it seals, else reports why not."""
        cfg = self.config
        if self.held is not None:
            return SuctionResult(False, "busy", *self.held)
        T_world_tcp = self.T_world_tcp()
        hits = self._cast_rays(T_world_tcp)
        center, rim = hits[0], hits[1:]
        touching = [h for h in hits if h is not None and h[2] <= cfg.contact_distance]
        if not touching:
            return SuctionResult(False, "no_contact")
        if center is None:
            return SuctionResult(False, "seal")
        body_id, link_index, _, normal_world = center
        tilt = float(np.arccos(np.clip(-normal_world @ T_world_tcp[:3, 2], -1.0, 1.0)))
        if tilt > cfg.max_tilt_rad:
            return SuctionResult(False, "tilt", body_id, link_index, tilt)
        if any(h is None or (h[0], h[1]) != (body_id, link_index) for h in rim):
            return SuctionResult(False, "seal", body_id, link_index, tilt)
        seal_error = self._seal_error([h for h in hits if h is not None])  # the rim check above: none is None
        if seal_error > cfg.seal_tolerance:
            return SuctionResult(False, "seal", body_id, link_index, tilt, seal_error)
        mass = p.getDynamicsInfo(body_id, link_index, physicsClientId=self._c)[0]
        if mass <= 0.0:
            return SuctionResult(False, "static", body_id, link_index, tilt, seal_error)
        load = mass * GRAVITY
        if load > cfg.vacuum_force_N:
            return SuctionResult(False, "load", body_id, link_index, tilt, seal_error, load)
        self._attach(world, body_id, link_index)
        return SuctionResult(True, "ok", body_id, link_index, tilt, seal_error, load)

    def release(self) -> int | None:
        """Switches the vacuum off; returns the body that was held (or None)."""
        if self.held is None:
            return None
        body_id, link_index = self.held
        p.removeConstraint(self._grip, physicsClientId=self._c)
        p.setCollisionFilterPair(self.body_id, body_id, -1, link_index, 1, physicsClientId=self._c)
        if self._world is not None:
            self._world.remove_before_step(self._watch_load)
        self.held, self._grip, self._world = None, None, None
        return body_id

    # -- internals ----------------------------------------------------------------------------
    def _ray_grid(self) -> np.ndarray:
        """(1 + rim_rays, 2) ray positions in the cup face: the center, then the rim."""
        angles = np.linspace(0.0, 2 * np.pi, self.config.rim_rays, endpoint=False)
        rim = self.config.cup_radius * np.column_stack([np.cos(angles), np.sin(angles)])
        return np.vstack([[0.0, 0.0], rim])

    def _probe_length(self) -> float:
        cfg = self.config
        # Far enough to see the far rim of a surface tilted by the limit, plus the seal slack.
        return cfg.contact_distance + 2 * cfg.cup_radius * np.tan(cfg.max_tilt_rad) + 2 * cfg.seal_tolerance

    def _cast_rays(self, T_world_tcp: np.ndarray) -> list[tuple[int, int, float, np.ndarray] | None]:
        """Per ray: (body, link, distance beyond the cup face, normal_world) or None for a miss.

        The rays start inside the cup so a face pressed slightly into the surface still sees it.
        A rim ray runs along the cup's wall, so its first hit can also be a body resting against
        the wall above the face (the solver lets it overlap the wall by a hair): a rim ray whose
        first hit is another body than the center's, behind the face plane, is cast again from
        the face, where the rim meets the surface. A body reaching past the face under the rim
        is still hit and still breaks the seal.
        """
        grid = self._ray_grid()
        hits = self._cast_from(T_world_tcp, grid, -self.config.cup_length / 2)
        center = hits[0]
        beside = [] if center is None else [i for i, hit in enumerate(hits) if i > 0 and hit is not None
                                            and hit[:2] != center[:2] and hit[2] < 0.0]
        if beside:
            for i, hit in zip(beside, self._cast_from(T_world_tcp, grid[beside], 0.0)):
                hits[i] = hit
        return hits

    def _cast_from(self, T_world_tcp: np.ndarray, grid: np.ndarray,
                   start: float) -> list[tuple[int, int, float, np.ndarray] | None]:
        """The rays at ``grid`` (cup face coordinates) from ``start`` along the axis to the probe's end."""
        end = self._probe_length()
        starts = apply(T_world_tcp, np.column_stack([grid, np.full(len(grid), start)]))
        ends = apply(T_world_tcp, np.column_stack([grid, np.full(len(grid), end)]))
        return [None if body_id < 0 else (body_id, link_index, start + fraction * (end - start), np.asarray(normal))
                for body_id, link_index, fraction, _, normal in self._ray_test(starts, ends, ~_CUP_GROUP)]

    def _pybullet_ray_test(self, starts: np.ndarray, ends: np.ndarray, mask: int) -> list[tuple]:
        return p.rayTestBatch(starts.tolist(), ends.tolist(), collisionFilterMask=mask, physicsClientId=self._c)

    def _seal_error(self, hits: list[tuple[int, int, float, np.ndarray]]) -> float:
        """Largest deviation of the hit distances from a plane fitted over the cup face.

        The plane absorbs the tilt, so what is left is curvature, steps and roughness.
        """
        grid = self._ray_grid()
        distances = np.array([h[2] for h in hits])
        design = np.column_stack([np.ones(len(grid)), grid])
        coefficients, *_ = np.linalg.lstsq(design, distances, rcond=None)
        return float(np.max(np.abs(design @ coefficients - distances)))

    def _attach(self, world: World, body_id: int, link_index: int) -> None:
        # Hold the object where it is now: a fixed constraint at the current relative pose.
        T_cup_object = invert(_T_world_com(self.body_id, -1, self._c)) @ _T_world_com(body_id, link_index, self._c)
        position, quat = T_to_pose(T_cup_object)
        self._grip = p.createConstraint(self.body_id, -1, body_id, link_index, p.JOINT_FIXED, [0, 0, 0], position,
                                        [0, 0, 0], quat, physicsClientId=self._c)
        # Stiffer than the vacuum so the load check, not the solver, decides when it lets go.
        p.changeConstraint(self._grip, maxForce=10.0 * self.config.vacuum_force_N, physicsClientId=self._c)
        p.setCollisionFilterPair(self.body_id, body_id, -1, link_index, 0, physicsClientId=self._c)
        self.held, self.lost, self._world = (body_id, link_index), False, world
        self._overload_steps = 0
        world.add_before_step(self._watch_load)

    def _watch_load(self, world: World) -> None:
        """Drops the object once it has pulled on the cup harder than the vacuum for a few steps.

        The pull is the force along the cup axis away from the face (pressing does not count)
        plus the shear across it, so a tilted or swung load comes off sooner.
        """
        force_world = np.asarray(p.getConstraintState(self._grip, physicsClientId=self._c)[:3])
        axis_world = self.T_world_tcp()[:3, 2]
        tension = float(force_world @ axis_world)  # PyBullet reports the object's weight along +axis
        shear = float(np.linalg.norm(force_world - tension * axis_world))
        pull = max(tension, 0.0) + shear
        self._overload_steps = self._overload_steps + 1 if pull > self.config.vacuum_force_N else 0
        if self._overload_steps >= 3:  # a one-step spike (a bump) does not break the seal
            self.release()
            self.lost = True


@dataclass
class ParallelGripperConfig:
    """The Panda's two fingers, force controlled.

    Attributes:
        force_N: squeezing force limit of each finger motor.
        finger_friction: lateral friction coefficient of the finger pads (PyBullet multiplies
            it with the object's, 0.5 by default).
        spinning_friction: torsional friction of the pads.
        open_width: finger gap when open, metres (the Panda opens to 0.08).
        max_motion_s: longest a close or open waits for the fingers to stop.
    """

    force_N: Annotated[float, Range(0.0, 1000.0)] = 20.0
    finger_friction: Annotated[float, Range(0.0, 10.0)] = 1.0
    spinning_friction: Annotated[float, Range(0.0, 10.0)] = 0.1
    open_width: Annotated[float, Range(0.0, 0.5)] = 0.08
    max_motion_s: Annotated[float, Range(0.01, 60.0)] = 1.0


class ParallelGripper:
    """The arm's own two prismatic fingers, holding by friction only (no constraint).

    Args:
        world: the world the arm is in.
        arm: an arm whose model has two finger joints and a grasp link (the Panda).
        config: force and friction.

    Attributes:
        T_flange_tcp: the grasp center between the fingertips on the flange, fingers closing
            along its y axis, z along the approach; pass it to ``Arm.move_to``.
        finger_joints: the two finger joint indices (9, 10 on the Panda).
    """

    def __init__(self, world: World, arm: Arm, config: ParallelGripperConfig | None = None) -> None:
        if len(arm.model.finger_joints) != 2 or not arm.model.grasp_link:
            raise ValueError(f"arm model {arm.config.model!r} has no parallel fingers")
        self.config = cfg = config or ParallelGripperConfig()
        self.arm = arm
        self._c = world.client
        self.finger_joints = [arm.joint_index(name) for name in arm.model.finger_joints]
        self.T_flange_tcp = arm.T_flange_link(arm.model.grasp_link)
        for j in self.finger_joints:
            p.changeDynamics(arm.body_id, j, lateralFriction=cfg.finger_friction,
                             spinningFriction=cfg.spinning_friction, physicsClientId=self._c)
            p.resetJointState(arm.body_id, j, cfg.open_width / 2, physicsClientId=self._c)
        self._drive(cfg.open_width / 2, cfg.force_N)

    def T_world_tcp(self) -> np.ndarray:
        """Pose of the grasp center between the fingertips."""
        return self.arm.T_world_flange() @ self.T_flange_tcp

    def width(self) -> float:
        """Current gap between the fingers in metres."""
        return float(sum(p.getJointState(self.arm.body_id, j, physicsClientId=self._c)[0] for j in self.finger_joints))

    def open(self, world: World) -> float:
        """Opens the fingers and waits until they stop; returns the gap."""
        self._drive(self.config.open_width / 2, self.config.force_N)
        return self._wait(world)

    def close(self, world: World, force_N: float | None = None) -> float:
        """Squeezes with ``force_N`` per finger (config default) until the fingers stop.

        Returns:
            The finger gap in metres; near 0 means the fingers closed on nothing.
        """
        self._drive(0.0, self.config.force_N if force_N is None else force_N)
        return self._wait(world)

    def is_holding(self, body_id: int) -> bool:
        """Both fingers touch ``body_id``."""
        return all(p.getContactPoints(self.arm.body_id, body_id, j, physicsClientId=self._c)
                   for j in self.finger_joints)

    def _drive(self, target: float, force_N: float) -> None:
        for j in self.finger_joints:
            p.setJointMotorControl2(self.arm.body_id, j, p.POSITION_CONTROL, targetPosition=target, force=force_N,
                                    physicsClientId=self._c)

    def _wait(self, world: World) -> float:
        still_steps = 0
        for _ in range(int(round(self.config.max_motion_s / world.time_step))):
            world.step()
            speeds = [abs(p.getJointState(self.arm.body_id, j, physicsClientId=self._c)[1]) for j in self.finger_joints]
            still_steps = still_steps + 1 if max(speeds) < 1e-3 else 0
            if still_steps >= 10:
                break
        return self.width()


def _T_world_com(body_id: int, link_index: int, client: int) -> np.ndarray:
    """Pose of a link's (or the base's, -1) center-of-mass frame, the frame constraints use."""
    if link_index == -1:
        return pose_to_T(*p.getBasePositionAndOrientation(body_id, physicsClientId=client))
    state = p.getLinkState(body_id, link_index, computeForwardKinematics=True, physicsClientId=client)
    return pose_to_T(state[0], state[1])
