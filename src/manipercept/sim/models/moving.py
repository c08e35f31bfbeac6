"""Bodies that move on a prescribed path and carry what rests on them: paths, turntable, conveyor."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated

import numpy as np
import pybullet as p
from scipy.spatial.transform import Rotation, Slerp

from manipercept.core.config import Range
from manipercept.core.se3 import apply, make_T, rotation_from_axis_angle
from manipercept.sim.models.articulated import table_pose
from manipercept.sim.world import T_to_pose, World, pose_to_T

PathFunction = Callable[[float], tuple[np.ndarray, np.ndarray, np.ndarray]]
"""t -> (T_world_body, v_world of the body origin (3,), omega_world (3,))."""


@dataclass(frozen=True)
class LinearPath:
    """Constant velocity along a line from ``T_world_start`` at time ``t0``."""

    T_world_start: np.ndarray
    velocity: np.ndarray
    t0: float = 0.0

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        velocity = np.asarray(self.velocity, dtype=np.float64)
        T = self.T_world_start.copy()
        T[:3, 3] += velocity * (t - self.t0)
        return T, velocity, np.zeros(3)


@dataclass(frozen=True)
class RotationPath:
    """Rotation at ``angular_speed`` (rad/s) about the axis through ``axis_point`` along ``axis``."""

    T_world_start: np.ndarray
    axis_point: np.ndarray
    axis: np.ndarray
    angular_speed: float
    t0: float = 0.0

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        axis = np.asarray(self.axis, dtype=np.float64) / np.linalg.norm(self.axis)
        center = np.asarray(self.axis_point, dtype=np.float64)
        R = rotation_from_axis_angle(axis, self.angular_speed * (t - self.t0))
        T_rotation = make_T(R, center - R @ center)  # rotation about the axis line
        T = T_rotation @ self.T_world_start
        omega = self.angular_speed * axis
        return T, np.cross(omega, T[:3, 3] - center), omega


@dataclass(frozen=True)
class WaypointPath:
    """Piecewise-linear positions and slerped rotations through timed poses; holds at the ends.

    Attributes:
        times: (n,) increasing times in seconds.
        poses: (n, 4, 4) T_world_body at those times.
    """

    times: np.ndarray
    poses: np.ndarray

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        times, poses = np.asarray(self.times, dtype=np.float64), np.asarray(self.poses, dtype=np.float64)
        if t <= times[0] or t >= times[-1]:
            return (poses[0] if t <= times[0] else poses[-1]).copy(), np.zeros(3), np.zeros(3)
        i = int(np.searchsorted(times, t, side="right")) - 1
        dt = times[i + 1] - times[i]
        s = (t - times[i]) / dt
        rotations = Rotation.from_matrix(poses[i:i + 2, :3, :3])
        R = Slerp([0.0, 1.0], rotations)([s]).as_matrix()[0]
        velocity = (poses[i + 1, :3, 3] - poses[i, :3, 3]) / dt
        omega = (rotations[1] * rotations[0].inv()).as_rotvec() / dt
        return make_T(R, poses[i, :3, 3] + s * dt * velocity), velocity, omega


class KinematicBody:
    """A body whose pose follows ``path(t)`` and that carries what rests on it.

    PyBullet ignores the velocity of static (mass 0) bodies, so the body is dynamic: before
    every step it is put on its path, given the path's velocity (which the contact solver
    passes on to objects on it through friction) and held up against gravity. It does not
    collide with static bodies (floor, tables, fixed bases), so it may overlap them.

    Args:
        world: the world; :meth:`update` runs before each of its steps when ``auto_update``.
        body_id: a body with mass > 0 (heavy, so objects on it do not push it during a step).
        path: the body's pose and velocity as a function of world time.
        auto_update: register :meth:`update` as a before-step hook of ``world``.
    """

    def __init__(self, world: World, body_id: int, path: PathFunction, auto_update: bool = True) -> None:
        self.body_id = body_id
        self.path = path
        self._c = world.client
        dynamics = p.getDynamicsInfo(body_id, -1, physicsClientId=self._c)
        self._mass = dynamics[0]
        if self._mass <= 0.0:
            raise ValueError(f"body {body_id} has mass 0; PyBullet ignores a static body's velocity, give it a mass")
        gravity = p.getPhysicsEngineParameters(physicsClientId=self._c)
        self._gravity = np.array([gravity[f"gravityAcceleration{axis}"] for axis in "XYZ"])
        self._seen_bodies: set[int] = {body_id}
        # The path moves the link frame; PyBullet places and moves the center of mass.
        self._T_body_com = pose_to_T(dynamics[3], dynamics[4])
        if auto_update:
            world.add_before_step(self.update)
        self.update(world)

    def T_world_body(self, t: float) -> np.ndarray:
        return self.path(t)[0]

    def update(self, world: World) -> None:
        """Puts the body where its path is at ``world.time``, moving with the path's velocity."""
        self._ignore_static_bodies()
        T_world_body, velocity, omega = self.path(world.time)
        T_world_com = T_world_body @ self._T_body_com
        velocity_com = velocity + np.cross(omega, T_world_com[:3, 3] - T_world_body[:3, 3])
        position, quat = T_to_pose(T_world_com)
        p.resetBasePositionAndOrientation(self.body_id, position, quat, physicsClientId=self._c)
        p.resetBaseVelocity(self.body_id, velocity_com.tolist(), omega.tolist(), physicsClientId=self._c)
        p.applyExternalForce(self.body_id, -1, (-self._mass * self._gravity).tolist(), position, p.WORLD_FRAME,
                             physicsClientId=self._c)

    def _ignore_static_bodies(self) -> None:
        """Turns off contacts with fixed bases (mass 0: floor, tables, robot bases), new ones too.

        PyBullet's group/mask filter lets a pair collide if either side accepts the other, and
        static bodies accept everything, so pairs are filtered one by one.
        """
        count = p.getNumBodies(physicsClientId=self._c)
        if count == len(self._seen_bodies):
            return
        for i in range(count):
            other = p.getBodyUniqueId(i, physicsClientId=self._c)
            if other in self._seen_bodies:
                continue
            self._seen_bodies.add(other)
            if p.getDynamicsInfo(other, -1, physicsClientId=self._c)[0] == 0.0:
                p.setCollisionFilterPair(self.body_id, other, -1, -1, 0, physicsClientId=self._c)


@dataclass
class TurntableConfig:
    """A disc rotating about its vertical axis.

    Attributes:
        position: center of the disc's top face in the world.
        radius, thickness: disc size in metres.
        angular_speed: rad/s, positive counter-clockwise seen from above.
        mass: kg (heavy, so objects on it do not disturb it).
        rgba: colour.
    """

    position: tuple[float, float, float] = (0.6, 0.0, 0.05)
    radius: Annotated[float, Range(0.01, 10.0)] = 0.15
    thickness: Annotated[float, Range(0.001, 1.0)] = 0.02
    angular_speed: float = 0.5
    mass: Annotated[float, Range(0.001, 100000.0)] = 50.0
    rgba: Annotated[tuple[float, float, float, float], Range(0.0, 1.0)] = (0.3, 0.3, 0.35, 1.0)


def turntable(world: World, config: TurntableConfig | None = None) -> KinematicBody:
    """Creates a turntable that carries objects placed on it round its axis."""
    cfg = config or TurntableConfig()
    center = np.asarray(cfg.position, dtype=np.float64) - [0.0, 0.0, cfg.thickness / 2]
    body_id = _dynamic_primitive(world, p.GEOM_CYLINDER, {"radius": cfg.radius, "height": cfg.thickness}, cfg.mass,
                                 cfg.rgba, make_T(None, center))
    path = RotationPath(make_T(None, center), center, np.array([0.0, 0.0, 1.0]), cfg.angular_speed, world.time)
    return KinematicBody(world, body_id, path)


@dataclass
class ConveyorConfig:
    """A belt conveyor: a fixed slab whose top surface moves.

    Attributes:
        position: center of the belt's top surface in the world.
        yaw_rad: running direction in the table plane, from the world x axis.
        length, width, thickness: slab size in metres.
        speed: belt speed in m/s along the running direction (may be negative or 0).
        friction: lateral friction coefficient of the belt surface.
        mass: kg (heavy, so objects on it do not disturb it).
        rgba: colour.
    """

    position: tuple[float, float, float] = (0.5, 0.0, 0.1)
    yaw_rad: float = 0.0
    length: Annotated[float, Range(0.01, 100.0)] = 1.5
    width: Annotated[float, Range(0.01, 10.0)] = 0.3
    thickness: Annotated[float, Range(0.001, 1.0)] = 0.05
    speed: float = 0.1
    friction: Annotated[float, Range(0.0, 10.0)] = 1.0
    mass: Annotated[float, Range(0.001, 100000.0)] = 100.0
    rgba: Annotated[tuple[float, float, float, float], Range(0.0, 1.0)] = (0.15, 0.15, 0.15, 1.0)


class _BeltPath:
    """A pose that stays put while reporting the belt's surface velocity."""

    def __init__(self, T_world_belt: np.ndarray, speed: float) -> None:
        self.T_world_belt = T_world_belt
        self.speed = speed

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.T_world_belt, self.speed * self.T_world_belt[:3, 0], np.zeros(3)


class Conveyor:
    """A belt that carries objects resting on it at its speed, by friction.

    The slab stays where it is; each step it is given the belt velocity, so the contact solver
    drags objects along (objects accelerate and stop through friction, as on a real belt).

    Attributes:
        body_id: the slab.
        T_world_belt: belt frame: origin at the top surface center, x the running direction, z up.
    """

    def __init__(self, world: World, config: ConveyorConfig | None = None) -> None:
        cfg = self.config = config or ConveyorConfig()
        self.T_world_belt = table_pose(cfg.position, cfg.yaw_rad)
        T_world_slab = self.T_world_belt @ make_T(None, [0.0, 0.0, -cfg.thickness / 2])
        half_extents = [cfg.length / 2, cfg.width / 2, cfg.thickness / 2]
        self.body_id = _dynamic_primitive(world, p.GEOM_BOX, {"halfExtents": half_extents}, cfg.mass, cfg.rgba,
                                          T_world_slab)
        p.changeDynamics(self.body_id, -1, lateralFriction=cfg.friction, physicsClientId=world.client)
        self._path = _BeltPath(T_world_slab, cfg.speed)
        self._body = KinematicBody(world, self.body_id, self._path)

    @property
    def speed(self) -> float:
        return self._path.speed

    def set_speed(self, speed: float) -> None:
        """Belt speed in m/s from the next step on (0 stops it)."""
        self._path.speed = float(speed)

    @property
    def direction_world(self) -> np.ndarray:
        """(3,) unit running direction."""
        return self.T_world_belt[:3, 0].copy()

    def surface_point(self, along: float, across: float = 0.0) -> np.ndarray:
        """(3,) point on the belt surface, ``along`` the running direction and ``across`` it."""
        return apply(self.T_world_belt, np.array([along, across, 0.0]))


def _dynamic_primitive(world: World, geometry: int, size: dict, mass: float, rgba: tuple,
                       T_world_body: np.ndarray) -> int:
    kwargs = {"physicsClientId": world.client}
    col = p.createCollisionShape(geometry, **size, **kwargs)
    visual_size = dict(size)
    if "height" in visual_size:  # visual cylinders call their height "length"
        visual_size["length"] = visual_size.pop("height")
    vis = p.createVisualShape(geometry, **visual_size, rgbaColor=rgba, **kwargs)
    position, quat = T_to_pose(T_world_body)
    return p.createMultiBody(mass, col, vis, position, quat, **kwargs)
