"""Simulated arms from pybullet_data: forward kinematics, verified IK, joint paths through tool
poses with clearance and contact checks, and timed joint motions.

An :class:`Arm` is a fixed-base serial arm (Franka Panda by default, KUKA iiwa 7-DoF or the
UFactory xArm6 6-DoF) at ``T_world_base``. Tools and cameras ride on the flange at a fixed
``T_flange_tool``; this module only does their poses, the tools live in ``grippers.py`` and the
sensors in ``camera.py``.
"""

from __future__ import annotations

import contextlib
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
import pybullet as p
import pybullet_data

from manipercept.core.config import Range
from manipercept.core.se3 import invert, pose_error
from manipercept.sim.world import T_to_pose, World, pose_to_T

TickCallback = Callable[[float], None]
"""Called with the world time in seconds at the requested rate while an arm moves or dwells."""


@dataclass(frozen=True)
class ArmModel:
    """What the code needs to know about one arm's URDF.

    Attributes:
        urdf: path relative to pybullet_data.
        flange_link: name of the end-effector (flange) link; tools are mounted on its frame.
        rest_pose: arm joint angles in radians the IK's null space pulls towards (flange down).
        finger_joints: names of gripper finger joints in the URDF (not arm joints).
        grasp_link: name of a link marking the fingers' grasp center, or "" if none.
        tool_clearance_m: how far along the flange z the arm's own hardware (the Panda's hand
            and fingers) reaches; a tool mounted on the flange z axis must start beyond it.
        edit_urdf: rewrites the URDF's text before loading (adds a gripper), or None.
    """

    urdf: str
    flange_link: str
    rest_pose: tuple[float, ...]
    finger_joints: tuple[str, ...] = ()
    grasp_link: str = ""
    tool_clearance_m: float = 0.0
    edit_urdf: Callable[[str], str] | None = None


def _with_parallel_jaws(urdf: str, flange_link: str = "link6", finger_length: float = 0.06,
                        max_half_gap: float = 0.045) -> str:
    """Adds a two-finger parallel-jaw gripper (prismatic fingers along the flange's y) to an URDF.

    pybullet_data's xArm6 comes either bare or with the xArm gripper, whose fingers are a
    four-bar linkage that an URDF tree (and PyBullet) cannot close. These fingers are sliding
    pads, like a Robotiq Hand-E's; the finger joint value is the pad's distance from the center.
    The grasp link sits between the pads, 12 mm above their tips.
    """
    mesh_root = Path(pybullet_data.getDataPath()) / "xarm"
    urdf = urdf.replace("package://", f"{mesh_root}/")  # the text is loaded from another folder

    def box_link(name: str, size: tuple[float, float, float], xyz: tuple[float, float, float], mass: float) -> str:
        dims, origin = " ".join(map(str, size)), f'<origin xyz="{" ".join(map(str, xyz))}" rpy="0 0 0"/>'
        inertia = mass * (sum(v * v for v in size) / 12)
        return (f'<link name="{name}"><visual>{origin}<geometry><box size="{dims}"/></geometry>'
                f'<material name="grey"><color rgba="0.3 0.3 0.32 1"/></material></visual>'
                f'<collision>{origin}<geometry><box size="{dims}"/></geometry></collision>'
                f'<inertial>{origin}<mass value="{mass}"/><inertia ixx="{inertia}" iyy="{inertia}" izz="{inertia}" '
                f'ixy="0" ixz="0" iyz="0"/></inertial></link>')

    palm_depth = 0.03
    pad = (0.02, 0.01, finger_length)
    parts = [
        box_link("jaw_palm", (0.05, 0.11, palm_depth), (0, 0, palm_depth / 2), 0.3),
        f'<joint name="jaw_palm_joint" type="fixed"><parent link="{flange_link}"/><child link="jaw_palm"/>'
        f'<origin xyz="0 0 0" rpy="0 0 0"/></joint>',
    ]
    for side, sign in (("left", 1), ("right", -1)):
        parts.append(box_link(f"jaw_{side}", pad, (0, sign * pad[1] / 2, palm_depth + finger_length / 2), 0.05))
        parts.append(f'<joint name="jaw_{side}_joint" type="prismatic"><parent link="jaw_palm"/>'
                     f'<child link="jaw_{side}"/><origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 {sign} 0"/>'
                     f'<limit lower="0" upper="{max_half_gap}" effort="40" velocity="0.2"/></joint>')
    parts.append('<link name="jaw_grasp"><inertial><mass value="0.001"/>'
                 '<inertia ixx="1e-8" iyy="1e-8" izz="1e-8" ixy="0" ixz="0" iyz="0"/></inertial></link>')
    parts.append(f'<joint name="jaw_grasp_joint" type="fixed"><parent link="jaw_palm"/><child link="jaw_grasp"/>'
                 f'<origin xyz="0 0 {palm_depth + finger_length - 0.012}" rpy="0 0 0"/></joint>')
    return urdf.replace("</robot>", "\n".join(parts) + "\n</robot>")


ArmModelName = Literal["panda", "iiwa", "xarm6", "xarm6_jaws"]
ARM_MODELS: dict[str, ArmModel] = {
    # panda_link8 is the flange; panda_hand sits on it turned -45 deg about z, and
    # panda_grasptarget marks the point between the fingertips.
    "panda": ArmModel("franka_panda/panda.urdf", "panda_link8", (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785),
                      ("panda_finger_joint1", "panda_finger_joint2"), "panda_grasptarget", 0.12),
    # Tool clearances: how far the collision geometry reaches past the flange frame (measured).
    "iiwa": ArmModel("kuka_iiwa/model.urdf", "lbr_iiwa_link_7", (0.0, 0.5, 0.0, -1.3, 0.0, 1.35, 0.0),
                     tool_clearance_m=0.05),
    # The 6-DoF arm for the conveyor system; link6 carries the flange.
    "xarm6": ArmModel("xarm/xarm6_robot.urdf", "link6", (0.0, -0.3, -1.0, 0.0, 1.3, 0.0), tool_clearance_m=0.005),
    "xarm6_jaws": ArmModel("xarm/xarm6_robot.urdf", "link6", (0.0, -0.3, -1.0, 0.0, 1.3, 0.0),
                           ("jaw_left_joint", "jaw_right_joint"), "jaw_grasp", 0.1, edit_urdf=_with_parallel_jaws),
}


@dataclass
class ArmConfig:
    """Arm model, IK tolerances and motor settings.

    Attributes:
        model: key of :data:`ARM_MODELS` ("panda", "iiwa", "xarm6" or "xarm6_jaws").
        ik_position_tolerance_m: IK succeeds when the flange is this close to its target.
        ik_orientation_tolerance_rad: ... and its rotation this close.
        ik_rounds: IK refinement rounds checked against the true forward kinematics.
        motor_force_scale: multiplies the URDF joint efforts used as motor force limits.
        position_gain: PyBullet position-control gain (0-1) while tracking a trajectory.
        velocity_gain: PyBullet velocity-control gain (0-1) while tracking a trajectory.
        settle_s: longest time a motion keeps holding its goal after the trajectory ends,
            waiting for the tool to come within the IK tolerances.
    """

    model: ArmModelName = "panda"
    ik_position_tolerance_m: Annotated[float, Range(0.00001, 0.1)] = 1e-3
    ik_orientation_tolerance_rad: Annotated[float, Range(0.00001, 3.1416)] = float(np.radians(1.0))
    ik_rounds: Annotated[int, Range(1, 1000)] = 40
    motor_force_scale: Annotated[float, Range(0.01, 100.0)] = 1.0
    position_gain: Annotated[float, Range(0.0, 1.0)] = 0.3
    velocity_gain: Annotated[float, Range(0.0, 1.0)] = 1.0
    settle_s: Annotated[float, Range(0.0, 60.0)] = 1.0


@dataclass(frozen=True)
class MotionResult:
    """How a timed motion ended.

    Attributes:
        reached: the flange came within the IK tolerances of its goal.
        position_error_m: flange position error at the end.
        orientation_error_rad: flange rotation error at the end.
        duration_s: simulated time the motion took, settling included.
    """

    reached: bool
    position_error_m: float
    orientation_error_rad: float
    duration_s: float


class UnreachableError(ValueError):
    """The arm has no joint solution for a requested tool pose."""


def min_jerk(s: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    """Minimum-jerk profile and its derivative at normalised time ``s`` in [0, 1].

    Returns:
        (progress, d progress / d s), both 0 at the ends except progress(1) = 1.
    """
    s = np.clip(s, 0.0, 1.0)
    return 10 * s**3 - 15 * s**4 + 6 * s**5, 30 * s**2 - 60 * s**3 + 30 * s**4


class Arm:
    """A fixed-base arm loaded into a world.

    Args:
        world: the world to load into.
        config: model and control settings.
        T_world_base: pose of the arm's base link.

    Attributes:
        body_id: PyBullet body id.
        arm_joints: joint indices of the arm (7 or 6), base to tip.
        flange_link: link index of the flange.
        lower, upper: (n,) arm joint limits in radians.
    """

    def __init__(self, world: World, config: ArmConfig | None = None, T_world_base: np.ndarray | None = None) -> None:
        self.config = config or ArmConfig()
        if self.config.model not in ARM_MODELS:
            raise ValueError(f"unknown arm model {self.config.model!r}; choose from {', '.join(ARM_MODELS)}")
        self.model = ARM_MODELS[self.config.model]
        self._c = world.client
        position, quat = T_to_pose(np.eye(4) if T_world_base is None else T_world_base)
        self.body_id = self._load(position, quat)

        self._link_by_name: dict[str, int] = {}
        self._joint_by_name: dict[str, int] = {}
        # PyBullet's IK works on every movable joint (DoF) in index order, fingers included.
        self._dof_joints: list[int] = []
        efforts = {}
        for j in range(p.getNumJoints(self.body_id, physicsClientId=self._c)):
            info = p.getJointInfo(self.body_id, j, physicsClientId=self._c)
            self._joint_by_name[info[1].decode()] = j
            self._link_by_name[info[12].decode()] = j
            if info[2] != p.JOINT_FIXED:
                self._dof_joints.append(j)
                efforts[j] = info[10]
        fingers = {self._joint_by_name[name] for name in self.model.finger_joints}
        self.arm_joints = [j for j in self._dof_joints if j not in fingers]
        self.flange_link = self.link_index(self.model.flange_link)
        self._dof_lower, self._dof_upper = (np.array([p.getJointInfo(self.body_id, j, physicsClientId=self._c)[k]
                                                      for j in self._dof_joints]) for k in (8, 9))
        self._arm_in_dof = np.array([self._dof_joints.index(j) for j in self.arm_joints])
        self.lower = self._dof_lower[self._arm_in_dof]
        self.upper = self._dof_upper[self._arm_in_dof]
        self.rest_pose = np.array(self.model.rest_pose, dtype=np.float64)
        self._forces = np.array([efforts[j] for j in self.arm_joints]) * self.config.motor_force_scale
        self.reset_joints(self.rest_pose)

    def _load(self, position: list[float], quat: list[float]) -> int:
        kwargs = {"useFixedBase": True, "physicsClientId": self._c}
        if self.model.edit_urdf is None:
            return p.loadURDF(self.model.urdf, position, quat, **kwargs)
        text = (Path(pybullet_data.getDataPath()) / self.model.urdf).read_text()
        with tempfile.TemporaryDirectory(prefix="manipercept-arm-") as folder:
            path = Path(folder) / Path(self.model.urdf).name
            path.write_text(self.model.edit_urdf(text))
            return p.loadURDF(str(path), position, quat, **kwargs)

    # -- kinematics ---------------------------------------------------------------------------
    @property
    def dof(self) -> int:
        return len(self.arm_joints)

    def link_index(self, name: str) -> int:
        """Index of a link by its URDF name (-1 for the base link)."""
        if name not in self._link_by_name:
            base = p.getBodyInfo(self.body_id, physicsClientId=self._c)[0].decode()
            if name == base:
                return -1
            raise KeyError(f"{self.model.urdf} has no link {name!r}")
        return self._link_by_name[name]

    def joint_index(self, name: str) -> int:
        """Index of a joint by its URDF name."""
        return self._joint_by_name[name]

    def T_world_link(self, link_index: int) -> np.ndarray:
        """Pose of a link's URDF frame (not its center of mass); -1 is the base."""
        if link_index == -1:
            # The base's reported pose is its inertial frame; undo the inertial offset.
            position, quat = p.getBasePositionAndOrientation(self.body_id, physicsClientId=self._c)
            dyn = p.getDynamicsInfo(self.body_id, -1, physicsClientId=self._c)
            return pose_to_T(position, quat) @ invert(pose_to_T(dyn[3], dyn[4]))
        state = p.getLinkState(self.body_id, link_index, computeForwardKinematics=True, physicsClientId=self._c)
        return pose_to_T(state[4], state[5])

    def T_world_flange(self) -> np.ndarray:
        """Pose of the flange frame, the frame tools are mounted on."""
        return self.T_world_link(self.flange_link)

    def T_world_tool(self, T_flange_tool: np.ndarray) -> np.ndarray:
        """Pose of a tool or camera mounted rigidly on the flange at ``T_flange_tool``."""
        return self.T_world_flange() @ T_flange_tool

    def T_flange_link(self, link_name: str) -> np.ndarray:
        """Fixed offset of a link rigidly attached behind the flange (e.g. the Panda's grasp target)."""
        return invert(self.T_world_flange()) @ self.T_world_link(self.link_index(link_name))

    def joint_positions(self) -> np.ndarray:
        """(n,) current arm joint angles in radians."""
        states = p.getJointStates(self.body_id, self.arm_joints, physicsClientId=self._c)
        return np.array([s[0] for s in states])

    def reset_joints(self, q: np.ndarray) -> None:
        """Teleports the arm to ``q`` (no dynamics) and holds it there with the motors."""
        q = np.asarray(q, dtype=np.float64)
        for j, value in zip(self.arm_joints, q):
            p.resetJointState(self.body_id, j, float(value), 0.0, physicsClientId=self._c)
        self._command(q, np.zeros_like(q))

    def forward_kinematics(self, q: np.ndarray) -> np.ndarray:
        """T_world_flange at joint angles ``q``, leaving the arm's state untouched."""
        with self._joints_set_to(q):
            return self.T_world_flange()

    def solve_ik(self, T_world_tool: np.ndarray, T_flange_tool: np.ndarray | None = None,
                 q_seed: np.ndarray | None = None) -> np.ndarray | None:
        """Joint angles that put the tool at ``T_world_tool``, or None if none is found.

        PyBullet's null-space IK (pulled to the rest pose, within joint limits) gives a first
        solution; plain IK rounds from there remove the residual the null-space term leaves,
        each round checked against the true forward kinematics. Tried from ``q_seed`` (default:
        the current joints) and then from the rest pose.

        Args:
            T_world_tool: target pose of the tool.
            T_flange_tool: the tool's fixed offset on the flange (identity: the flange itself).
            q_seed: (n,) joint angles to start from.

        Returns:
            (n,) joint angles within the limits whose flange pose is within the configured
            position and orientation tolerances, or None.
        """
        T_flange_tool = np.eye(4) if T_flange_tool is None else T_flange_tool
        T_world_flange = T_world_tool @ invert(T_flange_tool)
        position, quat = T_to_pose(T_world_flange)
        seeds = [self.joint_positions() if q_seed is None else np.asarray(q_seed, dtype=np.float64), self.rest_pose]
        dof_rest = self._dof_positions()
        dof_rest[self._arm_in_dof] = self.rest_pose
        best_q, best_error = None, np.inf
        for seed in seeds:
            with self._joints_set_to(seed):
                solution = p.calculateInverseKinematics(
                    self.body_id, self.flange_link, position, quat, lowerLimits=self._dof_lower.tolist(),
                    upperLimits=self._dof_upper.tolist(), jointRanges=(self._dof_upper - self._dof_lower).tolist(),
                    restPoses=dof_rest.tolist(), maxNumIterations=100, residualThreshold=1e-6,
                    physicsClientId=self._c)
                for _ in range(self.config.ik_rounds):
                    q = np.clip(np.asarray(solution)[self._arm_in_dof], self.lower, self.upper)
                    self._set_joint_states(q)
                    error_m, error_rad = pose_error(self.T_world_flange(), T_world_flange)
                    # Error in units of the tolerances; aim well inside them, accept just inside.
                    error = max(error_m / self.config.ik_position_tolerance_m,
                                error_rad / self.config.ik_orientation_tolerance_rad)
                    if error < best_error:
                        best_q, best_error = q, error
                    if error < 0.05:
                        return q
                    solution = p.calculateInverseKinematics(self.body_id, self.flange_link, position, quat,
                                                            maxNumIterations=20, residualThreshold=1e-7,
                                                            physicsClientId=self._c)
            if best_error < 1.0:
                return best_q
        return None

    # -- planning -----------------------------------------------------------------------------
    def solve_path(self, T_world_tool_path: list[np.ndarray], T_flange_tool: np.ndarray | None = None,
                   q_seed: np.ndarray | None = None, max_joint_step_rad: float = 0.6) -> list[np.ndarray]:
        """Joint angles through tool poses in order, each IK solution seeded by the one before.

        Args:
            T_world_tool_path: (4, 4) tool poses, the waypoints.
            T_flange_tool: the tool's offset on the flange (identity: the flange).
            q_seed: (n,) joint angles the first solution starts from (default: the current joints).
            max_joint_step_rad: the most any joint may turn between consecutive waypoints.

        Returns:
            (n,) joint angles per waypoint; the arm does not move.

        Raises:
            UnreachableError: a pose has no IK solution, or consecutive ones are more than
                ``max_joint_step_rad`` apart in some joint (the wrist would flip between them).
        """
        path: list[np.ndarray] = []
        for T in T_world_tool_path:
            q = self.solve_ik(T, T_flange_tool, q_seed=q_seed)
            if q is None or (path and np.max(np.abs(q - path[-1])) > max_joint_step_rad):
                raise UnreachableError(f"no continuous joint path through tool position {np.round(T[:3, 3], 3)}")
            path.append(q)
            q_seed = q
        return path

    def path_keeps_clear(self, path: list[np.ndarray], body_ids: list[int], clearance: float) -> bool:
        """Whether the arm's links keep more than ``clearance`` metres from every body in
        ``body_ids`` at each waypoint of ``path``: a planner's check before moving.

        The arm is set kinematically to each waypoint (no physics step), then reset to where it
        was (:meth:`reset_joints`: at rest there). Bodies mounted on the flange by a constraint
        (a suction cup) stay where they are and are not checked.
        """
        q_now = self.joint_positions()
        try:
            for q in path:
                self.reset_joints(q)
                if any(p.getClosestPoints(self.body_id, b, clearance, physicsClientId=self._c) for b in body_ids):
                    return False
            return True
        finally:
            self.reset_joints(q_now)

    def touches(self, body_ids: list[int], carried: tuple[int, ...] = ()) -> bool:
        """Whether the arm, or a body it carries (a tool's), touches any of ``body_ids`` in the
        last physics step's contacts (at zero distance or deeper, not just near)."""
        for body in (self.body_id, *carried):
            for contact in p.getContactPoints(bodyA=body, physicsClientId=self._c):
                if contact[2] in body_ids and contact[8] <= 0.0:
                    return True
        return False

    # -- timed motion -------------------------------------------------------------------------
    def move_to(self, world: World, T_world_tool: np.ndarray, duration_s: float,
                T_flange_tool: np.ndarray | None = None, callback: TickCallback | None = None,
                callback_hz: float | None = None) -> MotionResult:
        """Moves the tool to ``T_world_tool`` along a minimum-jerk joint-space path.

        Args:
            world: the world to step (its before-step hooks run too).
            T_world_tool: goal pose of the tool.
            duration_s: time of the trajectory (settling may add up to ``config.settle_s``).
            T_flange_tool: the tool's offset on the flange (identity: the flange).
            callback: called with the world time at ``callback_hz`` (every physics step if
                None) over the half-open interval [start, end), so a move followed by a
                dwell ticks without a duplicate; e.g. to capture camera frames while moving.
            callback_hz: callback rate in Hz.

        Raises:
            UnreachableError: IK found no solution; the arm does not move.
        """
        q_goal = self.solve_ik(T_world_tool, T_flange_tool)
        if q_goal is None:
            raise UnreachableError(f"no IK solution for tool position {np.round(T_world_tool[:3, 3], 4).tolist()}")
        T_goal = T_world_tool @ invert(np.eye(4) if T_flange_tool is None else T_flange_tool)
        return self._track(world, q_goal, T_goal, duration_s, callback, callback_hz)

    def move_joints(self, world: World, q_goal: np.ndarray, duration_s: float, callback: TickCallback | None = None,
                    callback_hz: float | None = None) -> MotionResult:
        """Moves to joint angles ``q_goal`` along a minimum-jerk path under position control.

        The same arguments as :meth:`move_to`; the goal is given in joint space.
        """
        q_goal = np.clip(np.asarray(q_goal, dtype=np.float64), self.lower, self.upper)
        return self._track(world, q_goal, self.forward_kinematics(q_goal), duration_s, callback, callback_hz)

    def move_joints_at_speed(self, world: World, q_goal: np.ndarray, speed: float, joint_speed: float,
                             min_duration_s: float = 0.15, callback: TickCallback | None = None,
                             callback_hz: float | None = None) -> MotionResult:
        """:meth:`move_joints` to ``q_goal``, taking as long as the flange at ``speed`` m/s
        (straight from where it is) or the joints at ``joint_speed`` rad/s need, at least
        ``min_duration_s``; the callback as in :meth:`move_to`."""
        distance = np.linalg.norm(self.forward_kinematics(q_goal)[:3, 3] - self.T_world_flange()[:3, 3])
        turn = np.max(np.abs(q_goal - self.joint_positions()))
        duration = max(min_duration_s, distance / speed, turn / joint_speed)
        return self.move_joints(world, q_goal, duration, callback=callback, callback_hz=callback_hz)

    def follow_path(self, world: World, path: list[np.ndarray], speed: float, joint_speed: float,
                    callback: TickCallback | None = None, callback_hz: float | None = None) -> None:
        """Moves through joint waypoints (e.g. from :meth:`solve_path`), one
        :meth:`move_joints_at_speed` each, stopping at every waypoint."""
        for q in path:
            self.move_joints_at_speed(world, q, speed, joint_speed, callback=callback, callback_hz=callback_hz)

    def servo(self, world: World, q_from: np.ndarray, q_to: np.ndarray, duration_s: float,
              stop: Callable[[], bool] | None = None) -> bool:
        """One period of a servo loop: from joint targets ``q_from`` to ``q_to`` at constant joint
        velocity, so that consecutive periods join without stopping.

        Args:
            world: the world to step.
            q_from: (n,) the joint targets the period starts from (the last period's ``q_to``).
            q_to: (n,) the joint targets it ends at.
            duration_s: the period.
            stop: checked after every physics step; the arm holds where it is once it says True.

        Returns:
            False if ``stop`` ended the motion early, else True.
        """
        q_from, q_to = np.asarray(q_from, dtype=np.float64), np.asarray(q_to, dtype=np.float64)
        n_steps = max(1, int(round(duration_s / world.time_step)))
        for i in range(1, n_steps + 1):
            self._command(q_from + i / n_steps * (q_to - q_from), (q_to - q_from) / (n_steps * world.time_step))
            world.step()
            if stop is not None and stop():
                self._command(self.joint_positions(), np.zeros(self.dof))
                return False
        return True

    def _track(self, world: World, q_goal: np.ndarray, T_goal: np.ndarray, duration_s: float,
               callback: TickCallback | None, callback_hz: float | None) -> MotionResult:
        """Follows a minimum-jerk path to ``q_goal``; errors are measured to flange pose ``T_goal``."""
        q_start = self.joint_positions()
        t_start = world.time
        ticks = _Ticker(world, callback, callback_hz)
        n_steps = max(1, int(round(duration_s / world.time_step)))
        for i in range(n_steps):
            ticks.maybe_call()
            progress, rate = min_jerk(i / n_steps)
            self._command(q_start + progress * (q_goal - q_start), rate / duration_s * (q_goal - q_start))
            world.step()
        self._command(q_goal, np.zeros_like(q_goal))
        for _ in range(int(round(self.config.settle_s / world.time_step))):
            if self._within_tolerance(T_goal):
                break
            ticks.maybe_call()
            world.step()
        error_m, error_rad = pose_error(self.T_world_flange(), T_goal)
        return MotionResult(self._within_tolerance(T_goal), error_m, error_rad, world.time - t_start)

    def dwell(self, world: World, duration_s: float, callback: TickCallback | None = None,
              callback_hz: float | None = None) -> None:
        """Holds the current joint targets for ``duration_s``, calling ``callback`` as in :meth:`move_to`."""
        ticks = _Ticker(world, callback, callback_hz)
        for _ in range(int(round(duration_s / world.time_step))):
            ticks.maybe_call()
            world.step()

    # -- internals ----------------------------------------------------------------------------
    def _command(self, q: np.ndarray, qd: np.ndarray) -> None:
        n = self.dof
        p.setJointMotorControlArray(self.body_id, self.arm_joints, p.POSITION_CONTROL, targetPositions=q.tolist(),
                                    targetVelocities=qd.tolist(), forces=self._forces.tolist(),
                                    positionGains=[self.config.position_gain] * n,
                                    velocityGains=[self.config.velocity_gain] * n, physicsClientId=self._c)

    def _within_tolerance(self, T_world_flange_goal: np.ndarray) -> bool:
        error_m, error_rad = pose_error(self.T_world_flange(), T_world_flange_goal)
        return error_m < self.config.ik_position_tolerance_m and error_rad < self.config.ik_orientation_tolerance_rad

    def _dof_positions(self) -> np.ndarray:
        return np.array([s[0] for s in p.getJointStates(self.body_id, self._dof_joints, physicsClientId=self._c)])

    def _set_joint_states(self, q: np.ndarray) -> None:
        for j, value in zip(self.arm_joints, q):
            p.resetJointState(self.body_id, j, float(value), physicsClientId=self._c)

    @contextlib.contextmanager
    def _joints_set_to(self, q: np.ndarray) -> Iterator[None]:
        """Temporarily teleports the arm joints (no physics step happens in between)."""
        saved = p.getJointStates(self.body_id, self.arm_joints, physicsClientId=self._c)
        self._set_joint_states(q)
        try:
            yield
        finally:
            for j, state in zip(self.arm_joints, saved):
                p.resetJointState(self.body_id, j, state[0], state[1], physicsClientId=self._c)


class _Ticker:
    """Calls a callback at a fixed rate of world time (every step when no rate is given)."""

    def __init__(self, world: World, callback: TickCallback | None, hz: float | None) -> None:
        self.world = world
        self.callback = callback
        self.period = world.time_step if hz is None else 1.0 / hz
        self.next_time = world.time

    def maybe_call(self) -> None:
        # Half a step of slack so a period that is a whole number of steps never skips a tick.
        if self.callback is not None and self.world.time >= self.next_time - 0.5 * self.world.time_step:
            self.callback(self.world.time)
            self.next_time += self.period
