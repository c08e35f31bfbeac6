"""A simulated arm opens a front along a planned pull (seed 002, "closing the loop").

The model. The xArm6 with parallel jaws follows the plan's tool poses (verified IK, timed joint
motion under position control). Its grasp is a compliant wrist: the handle is held by a small
coupler body, fixed to the handle link by a PyBullet constraint (the grip), and the coupler is
pulled towards the arm's grasp frame by a 6-D spring-damper (the wrist's compliance, as an
impedance controller would give), the reaction acting back on the arm. A position-controlled
arm rigidly coupled to a joint would press any misalignment with its full motor force; the
compliance is what lets a pull along a slightly wrong axis still open the front, while a badly
wrong one stretches the spring and builds force. The force measured is the grip constraint's
reaction (``getConstraintState``), its largest norm over the pull; the pull stops as soon as it
passes ``force_limit_n``. The jaws themselves do not collide with the front's link (the
constraint stands in for their contact with the handle); nor do links fixed to it (a handle
link of its own).

The pull is equilibrium point control (``manipulation/opening.EquilibriumPointPull``): every
``control_period_s`` the grasp's sensed pose is read, the handle's trajectory refitted and the
arm sent (IK, seeded by its last solution) to the next equilibrium point. The sensed pose is the
coupler's: the jaws' pose as the arm's forward kinematics composed with the wrist's deflection
gives it (a robot reads both, encoders and wrist sensor); the force is the grip's reaction, the
wrist sensor's reading. Neither the joint's angle nor its axis enters the pull.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

import numpy as np
import pybullet as p
from scipy.spatial.transform import Rotation

from manipercept.core.config import ConfigRule, Range
from manipercept.core.se3 import invert, make_T
from manipercept.manipulation.opening import EquilibriumPointPull, MechanismFit, OpeningConfig, OpeningPlan
from manipercept.sim.robot import Arm, ArmConfig, UnreachableError
from manipercept.sim.world import T_to_pose, World, pose_to_T

_COUPLER_MASS = 0.05  # kg: light, so its reaction equals the spring's pull to within its inertia

ARM_PLACEMENTS = ((-0.3, 0.55), (-0.5, 0.55), (-0.1, 0.55), (-0.3, 0.45), (-0.3, 0.65), (-0.5, 0.45))
"""(base height relative to the grasp, reach) of the arm, tried in order until one has a joint
path through the whole plan: a mobile manipulator with a lift stands where its arm reaches the
handle (the base never below the floor; from the floor the xArm6 reaches neither a kitchen's
wall units nor its low drawers). Chosen from the plan alone."""


@dataclass(frozen=True)
class WristConfig:
    """The compliant grasp and where the arm stands.

    Attributes:
        stiffness_n_per_m: translational stiffness of the wrist.
        rotational_stiffness: N m per radian of wrist twist.
        damping_n_s_per_m: translational damping on the relative velocity.
        rotational_damping: N m s per radian.
        grip_force_n: strongest force the grip constraint holds the handle with.
        placements: where the arm loaded by :func:`execute_opening` stands, tried in order until
            one reaches the whole plan: (base height relative to the grasp, clipped at the floor
            z = 0; reach, metres from the base to the middle of the pull path, horizontally).
            :data:`ARM_PLACEMENTS` by default; ``((-10.0, 0.55),)`` stands it on the floor.
        approach_s: seconds from the pre-grasp to the grasp.
        dwell_s: seconds held at the end of the pull before the joint is read.
    """

    stiffness_n_per_m: Annotated[float, Range(1.0, 1e6)] = 2000.0
    rotational_stiffness: Annotated[float, Range(0.01, 1e4)] = 20.0
    damping_n_s_per_m: Annotated[float, Range(0.0, 1e4)] = 60.0
    rotational_damping: Annotated[float, Range(0.0, 1e3)] = 0.5
    grip_force_n: Annotated[float, Range(1.0, 1e5)] = 500.0
    placements: Annotated[tuple[tuple[float, float], ...], Range(-10.0, 10.0)] = ARM_PLACEMENTS
    approach_s: Annotated[float, Range(0.05, 10.0)] = 0.4
    dwell_s: Annotated[float, Range(0.0, 10.0)] = 0.3

    def __post_init__(self) -> None:
        if not self.placements or any(not 0.1 <= reach <= 1.0 for _, reach in self.placements):
            raise ConfigRule(("placements",), f"placements needs at least one, each reach in [0.1, 1.0] m, "
                                              f"got {self.placements}")


@dataclass(frozen=True)
class OpeningResult:
    """Outcome of :func:`execute_opening`.

    Attributes:
        success: the joint moved by at least ``open_fraction`` of its range without the pull
            force passing the limit.
        opened_fraction: joint travel over the joint's range.
        joint_travel: metres or radians the joint moved, positive away from the nearer limit
            it started at (opening).
        max_force_n: largest grip force measured during the pull.
        reason: "opened", "force limit", "stalled" (the pull ran ``max_duration_s`` without its
            full angle or distance: the front resisted under the limit), "short" (stopped below
            the fraction: the followed motion left the arm's reach, or the full pull fell short)
            or "unreachable" (no placement reaches the plan).
        fit: the mechanism fitted to the handle's sensed trajectory at the end of the pull (the
            axis after opening), None when the handle moved too little to fit.
    """

    success: bool
    opened_fraction: float
    joint_travel: float
    max_force_n: float
    reason: str
    fit: MechanismFit | None = None


def arm_base_pose(plan: OpeningPlan, placement: tuple[float, float]) -> np.ndarray:
    """T_world_base of an arm standing at ``placement`` (see ``WristConfig.placements``): ``reach``
    in front of the middle of the pull path, facing it, its base ``height`` from the grasp's."""
    height, reach = placement
    normal = plan.front_normal.copy()
    normal[2] = 0.0
    normal /= np.linalg.norm(normal)
    middle = np.mean(np.concatenate([[plan.T_world_grasp], plan.T_world_path])[:, :3, 3], axis=0)
    x = -normal  # the base's x axis points at the front
    R = np.column_stack([x, np.cross([0.0, 0.0, 1.0], x), [0.0, 0.0, 1.0]])
    position = middle + reach * normal
    position[2] = max(float(plan.T_world_grasp[2, 3]) + height, 0.0)
    return make_T(R, position)


def execute_opening(world: World, body_id: int, joint_index: int, plan: OpeningPlan, config: OpeningConfig,
                    arm: Arm | None = None, wrist: WristConfig | None = None) -> OpeningResult:
    """Grasps the handle on the link of ``joint_index`` and pulls along ``plan``.

    Args:
        world: the world holding the articulated body.
        body_id: the articulated body.
        joint_index: its joint to open, away from the nearer of its limits.
        plan: from :func:`manipercept.manipulation.opening.plan_opening`.
        config: the force limit, pull speed and success fraction.
        arm: an "xarm6_jaws" arm (or any with a "jaw_grasp" link); None: one is loaded at the
            first of ``wrist.placements`` (:func:`arm_base_pose`) that has a joint path through
            the whole plan, and removed afterwards ("unreachable" when none has).
        wrist: compliance, grip and arm placements.

    Returns:
        The outcome; the front stays where the pull left it.
    """
    wrist = wrist or WristConfig()
    c = world.client
    info = p.getJointInfo(body_id, joint_index, physicsClientId=c)
    lower, upper = float(info[8]), float(info[9])
    q_start = float(p.getJointState(body_id, joint_index, physicsClientId=c)[0])
    # A front opens away from the limit it is closed at (the lower one in sim/models/cabinets.py).
    opens = 1.0 if q_start - lower <= upper - q_start else -1.0

    pull = EquilibriumPointPull(plan, config)

    def result(reason: str, max_force: float = 0.0) -> OpeningResult:
        travel = opens * (float(p.getJointState(body_id, joint_index, physicsClientId=c)[0]) - q_start)
        fraction = travel / (upper - lower) if upper > lower else 0.0
        if reason == "stalled" and fraction >= config.open_fraction:
            reason = "opened"  # the success rule alone: the fraction within the force limit
        if reason == "opened" and fraction < config.open_fraction:
            reason = "short"
        return OpeningResult(reason == "opened", fraction, travel, max_force, reason, pull.fit)

    own_arm = arm is None
    if arm is None:
        reaching = _reaching_arm(world, plan, wrist)
        if reaching is None:
            return result("unreachable")
        arm, q_path = reaching
    else:
        try:
            q_path = _joint_path(arm, plan)
        except UnreachableError:
            return result("unreachable")
    T_flange_tool = arm.T_flange_link("jaw_grasp")
    try:
        held = _rigidly_attached(world, body_id, joint_index)
        for link in range(-1, p.getNumJoints(arm.body_id, physicsClientId=c)):
            for front_link in held:
                p.setCollisionFilterPair(arm.body_id, body_id, link, front_link, 0, physicsClientId=c)
        arm.reset_joints(q_path[0])
        arm.move_joints(world, q_path[1], wrist.approach_s)
        with _CompliantGrasp(world, arm, T_flange_tool, body_id, joint_index, wrist) as grasp:

            def over_limit() -> bool:
                return grasp.max_force_n > config.force_limit_n

            q, T_setpoint, start = q_path[1], plan.T_world_grasp, world.time
            while not pull.done() and world.time - start < config.max_duration_s:
                T_setpoint = pull.setpoint(grasp.T_world_jaws(), T_setpoint)
                q_next = arm.solve_ik(T_setpoint, T_flange_tool, q_seed=q)
                if q_next is None or np.max(np.abs(q_next - q)) > 0.3:  # no IK, or the wrist would flip
                    break  # the pull ends where the arm's reach does
                if not arm.servo(world, q, q_next, config.control_period_s, over_limit):
                    return result("force limit", grasp.max_force_n)
                q = q_next
            stalled = world.time - start >= config.max_duration_s
            arm.dwell(world, wrist.dwell_s)
            if over_limit():
                return result("force limit", grasp.max_force_n)
            return result("stalled" if stalled else "opened", grasp.max_force_n)
    finally:
        if own_arm:
            p.removeBody(arm.body_id, physicsClientId=c)
        else:
            for link in range(-1, p.getNumJoints(arm.body_id, physicsClientId=c)):
                for front_link in _rigidly_attached(world, body_id, joint_index):
                    p.setCollisionFilterPair(arm.body_id, body_id, link, front_link, 1, physicsClientId=c)


def _joint_path(arm: Arm, plan: OpeningPlan, poses: int | None = None) -> list[np.ndarray]:
    """The arm's joint path through pre-grasp, grasp and the first ``poses`` pull poses (None:
    every one; ``UnreachableError``)."""
    return arm.solve_path([plan.T_world_pregrasp, plan.T_world_grasp, *plan.T_world_path[:poses]],
                          arm.T_flange_link("jaw_grasp"), q_seed=arm.rest_pose)


def _reaching_arm(world: World, plan: OpeningPlan, wrist: WristConfig) -> tuple[Arm, list[np.ndarray]] | None:
    """The arm loaded at the first of ``wrist.placements`` with a joint path through the whole
    plan, and that path; where none has, at the first through its first half (the followed pull
    goes on as far as the arm reaches: the front's own arc, not the estimate's, decides); None
    when none has that either (each unreachable arm is removed: nothing moved)."""
    for poses in (None, max(1, len(plan.T_world_path) // 2)):
        for placement in wrist.placements:
            arm = Arm(world, ArmConfig(model="xarm6_jaws", settle_s=0.05), arm_base_pose(plan, placement))
            try:
                return arm, _joint_path(arm, plan, poses)
            except UnreachableError:
                p.removeBody(arm.body_id, physicsClientId=world.client)
    return None


def _rigidly_attached(world: World, body_id: int, link: int) -> list[int]:
    """``link`` and the links fixed to it (a handle on its own link, as ``sim/models/kitchen.py``
    builds fronts): the jaws hold the handle, so none of them collides with the arm."""
    c = world.client
    infos = [p.getJointInfo(body_id, j, physicsClientId=c) for j in range(p.getNumJoints(body_id, physicsClientId=c))]
    links = [link]
    for joint in infos:  # PyBullet orders links after their parents
        if joint[2] == p.JOINT_FIXED and joint[16] in links:
            links.append(int(joint[0]))
    return links


class _CompliantGrasp:
    """The coupler fixed to the handle link and sprung to the arm's grasp frame, while entered.

    Attributes:
        max_force_n: largest grip constraint reaction read so far.
    """

    def __init__(self, world: World, arm: Arm, T_flange_tool: np.ndarray, body_id: int, link: int,
                 wrist: WristConfig) -> None:
        self.world, self.arm, self.T_flange_tool, self.wrist = world, arm, T_flange_tool, wrist
        self.max_force_n = 0.0
        c = world.client
        position, quat = T_to_pose(arm.T_world_tool(T_flange_tool))
        # A sphere for its inertia (Bullet gives a shapeless body none, so it could not turn),
        # colliding with nothing: the coupler is where the jaws touch the handle, not a body in the way.
        sphere = p.createCollisionShape(p.GEOM_SPHERE, radius=0.01, physicsClientId=c)
        self.coupler = p.createMultiBody(_COUPLER_MASS, sphere, -1, position, quat, physicsClientId=c)
        p.setCollisionFilterGroupMask(self.coupler, -1, 0, 0, physicsClientId=c)
        state = p.getLinkState(body_id, link, computeForwardKinematics=True, physicsClientId=c)
        # Constraint frames are relative to the parent link's center of mass.
        T_com_coupler = invert(pose_to_T(state[0], state[1])) @ pose_to_T(position, quat)
        frame_position, frame_quat = T_to_pose(T_com_coupler)
        self.grip = p.createConstraint(body_id, link, self.coupler, -1, p.JOINT_FIXED, [0, 0, 0], frame_position,
                                       [0, 0, 0], frame_quat, physicsClientId=c)
        p.changeConstraint(self.grip, maxForce=wrist.grip_force_n, physicsClientId=c)
        self._flange_link = arm.flange_link
        self._gravity_z = float(p.getPhysicsEngineParameters(physicsClientId=c)["gravityAccelerationZ"])

    def __enter__(self) -> _CompliantGrasp:
        self.world.add_before_step(self._spring)
        return self

    def __exit__(self, *exc: object) -> None:
        self.world.remove_before_step(self._spring)
        p.removeConstraint(self.grip, physicsClientId=self.world.client)
        p.removeBody(self.coupler, physicsClientId=self.world.client)

    def T_world_jaws(self) -> np.ndarray:
        """(4, 4) the jaws' pose at the handle: the coupler's (module docstring)."""
        position, quat = p.getBasePositionAndOrientation(self.coupler, physicsClientId=self.world.client)
        return pose_to_T(position, quat)

    def _spring(self, world: World) -> None:
        """Reads the grip reaction of the last step and applies the wrist's spring for the next."""
        c, w = world.client, self.wrist
        reaction = p.getConstraintState(self.grip, physicsClientId=c)[:3]  # newtons
        self.max_force_n = max(self.max_force_n, float(np.linalg.norm(reaction)))
        position, quat = p.getBasePositionAndOrientation(self.coupler, physicsClientId=c)
        velocity, spin = p.getBaseVelocity(self.coupler, physicsClientId=c)
        flange = p.getLinkState(self.arm.body_id, self._flange_link, computeLinkVelocity=True,
                                computeForwardKinematics=True, physicsClientId=c)
        T_target = pose_to_T(flange[4], flange[5]) @ self.T_flange_tool
        # The grasp point moves with the flange: v = v_com + omega x lever (velocities are the COM's).
        lever = T_target[:3, 3] - np.asarray(flange[0])
        target_velocity = np.asarray(flange[6]) + np.cross(flange[7], lever)
        twist = Rotation.from_matrix(T_target[:3, :3] @ pose_to_T(position, quat)[:3, :3].T).as_rotvec()
        force = (w.stiffness_n_per_m * (T_target[:3, 3] - position)
                 + w.damping_n_s_per_m * (target_velocity - np.asarray(velocity)))
        torque = w.rotational_stiffness * twist + w.rotational_damping * (np.asarray(flange[7]) - np.asarray(spin))
        # The coupler's own weight is carried by the wrist too, not by the handle.
        lift = np.array([0.0, 0.0, -_COUPLER_MASS * self._gravity_z])
        p.applyExternalForce(self.coupler, -1, (force + lift).tolist(), list(position), p.WORLD_FRAME,
                             physicsClientId=c)
        p.applyExternalTorque(self.coupler, -1, torque.tolist(), p.WORLD_FRAME, physicsClientId=c)
        p.applyExternalForce(self.arm.body_id, self._flange_link, (-force).tolist(), T_target[:3, 3].tolist(),
                             p.WORLD_FRAME, physicsClientId=c)
        p.applyExternalTorque(self.arm.body_id, self._flange_link, (-torque).tolist(), p.WORLD_FRAME,
                              physicsClientId=c)
