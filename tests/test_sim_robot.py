"""Arms, IK, timed motions and grippers in the simulator, checked against ground truth."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from manipercept.core.se3 import make_T, pose_error, rotation_angle, rotation_from_axis_angle
from manipercept.sim.grippers import ParallelGripper, SuctionConfig, SuctionGripper
from manipercept.sim.robot import Arm, ArmConfig, UnreachableError
from manipercept.sim.world import World

# Tool z pointing down, x along the world x axis.
DOWN = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
MM, DEG = 1e-3, np.radians(1.0)


@pytest.fixture
def world():
    with World(seed=0) as w:
        w.add_plane()
        yield w


def approach(world: World, arm: Arm, T_flange_tool: np.ndarray, T_world_target: np.ndarray,
             standoff: float = 0.06) -> None:
    """Moves the tool above the target along its axis, then onto it."""
    T_above = T_world_target.copy()
    T_above[:3, 3] -= standoff * T_world_target[:3, 2]
    assert arm.move_to(world, T_above, 1.0, T_flange_tool).reached
    arm.move_to(world, T_world_target, 0.8, T_flange_tool)


# -- arm ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("model", ["panda", "iiwa", "xarm6"])
def test_ik_reaches_reachable_pose_within_1mm_1deg(world, model):
    arm = Arm(world, ArmConfig(model=model), make_T(None, [0.0, 0.0, 0.0]))
    assert arm.dof == (6 if model == "xarm6" else 7)
    T_target = make_T(rotation_from_axis_angle([1, 0, 0], 0.3) @ DOWN, [0.45, 0.15, 0.3])
    q = arm.solve_ik(T_target)
    assert q is not None
    assert np.all(q >= arm.lower - 1e-9) and np.all(q <= arm.upper + 1e-9)
    error_m, error_rad = pose_error(arm.forward_kinematics(q), T_target)
    assert error_m < 1 * MM and error_rad < 1 * DEG
    # Solving must not move the arm.
    np.testing.assert_allclose(arm.joint_positions(), arm.rest_pose, atol=1e-12)


def test_ik_with_tool_offset_and_unreachable_pose(world):
    arm = Arm(world, T_world_base=make_T(None, [0.1, -0.2, 0.05]))
    T_flange_camera = make_T(rotation_from_axis_angle([0, 0, 1], 0.4), [0.05, 0.0, 0.03])
    T_target = make_T(DOWN, [0.5, 0.0, 0.35])
    q = arm.solve_ik(T_target, T_flange_camera)
    assert q is not None
    arm.reset_joints(q)
    error_m, error_rad = pose_error(arm.T_world_tool(T_flange_camera), T_target)
    assert error_m < 1 * MM and error_rad < 1 * DEG
    assert arm.solve_ik(make_T(DOWN, [2.0, 0.0, 0.3])) is None
    with pytest.raises(UnreachableError):
        arm.move_to(world, make_T(DOWN, [2.0, 0.0, 0.3]), 1.0)


def test_flange_is_panda_link8(world):
    arm = Arm(world)
    assert arm.flange_link == 7 and arm.arm_joints == list(range(7))
    T_flange_grasp = arm.T_flange_link("panda_grasptarget")
    # The hand sits on the flange turned -45 deg about z; the grasp point is 0.105 m out.
    np.testing.assert_allclose(T_flange_grasp[:3, 3], [0.0, 0.0, 0.105], atol=1e-6)
    assert abs(rotation_angle(T_flange_grasp[:3, :3]) - np.pi / 4) < 1e-6


def test_move_to_reaches_target_and_calls_back_at_rate(world):
    arm = Arm(world)
    T_a = make_T(DOWN, [0.45, -0.2, 0.35])
    T_b = make_T(rotation_from_axis_angle([0, 1, 0], 0.4) @ DOWN, [0.4, 0.25, 0.25])
    assert arm.move_to(world, T_a, 1.0).reached
    stamps: list[float] = []
    result = arm.move_to(world, T_b, 2.0, callback=stamps.append, callback_hz=15.0)
    assert result.reached
    error_m, error_rad = pose_error(arm.T_world_flange(), T_b)
    assert error_m < 1 * MM and error_rad < 1 * DEG
    # Half-open interval [start, end): 2 s at 15 Hz is 30 calls, 1/15 s apart to within a step.
    assert len(stamps) == 30
    np.testing.assert_allclose(np.diff(stamps), 1 / 15, atol=world.time_step / 2 + 1e-9)
    # Dwelling holds the pose and keeps ticking.
    dwell_stamps: list[float] = []
    arm.dwell(world, 1.0, callback=dwell_stamps.append, callback_hz=15.0)
    assert len(dwell_stamps) == 15 and dwell_stamps[0] >= stamps[-1] + 1 / 15 - world.time_step
    assert pose_error(arm.T_world_flange(), T_b)[0] < 1 * MM


def test_move_joints_follows_min_jerk_path(world):
    arm = Arm(world)
    q_goal = arm.rest_pose + np.array([0.4, 0.2, -0.3, 0.3, 0.2, -0.2, 0.5])
    seen: list[np.ndarray] = []
    arm.move_joints(world, q_goal, 1.0, callback=lambda t: seen.append(arm.joint_positions()))
    np.testing.assert_allclose(arm.joint_positions(), q_goal, atol=2e-3)
    # Min-jerk: halfway in time is halfway in joint space, and it starts and ends slowly.
    halfway = seen[len(seen) // 2]
    np.testing.assert_allclose(halfway, (arm.rest_pose + q_goal) / 2, atol=0.02)


def test_solve_path_is_continuous_and_refuses_a_gap_or_a_flip(world):
    arm = Arm(world)
    T_flange_tool = make_T(None, [0.0, 0.0, 0.1])
    line = [make_T(DOWN, [0.45, y, 0.3]) for y in np.linspace(-0.1, 0.1, 6)]
    path = arm.solve_path(line, T_flange_tool)
    assert len(path) == len(line)
    for q, T in zip(path, line):
        error_m, error_rad = pose_error(arm.forward_kinematics(q) @ T_flange_tool, T)
        assert error_m < 1 * MM and error_rad < 1 * DEG
    assert max(np.max(np.abs(b - a)) for a, b in zip(path, path[1:])) < 0.6
    np.testing.assert_allclose(arm.joint_positions(), arm.rest_pose, atol=1e-12)  # planning only
    with pytest.raises(UnreachableError):  # a waypoint out of reach
        arm.solve_path([line[0], make_T(DOWN, [2.0, 0.0, 0.3])], T_flange_tool)
    with pytest.raises(UnreachableError):  # 4 cm steps turn some joint more than 0.01 rad
        arm.solve_path(line, T_flange_tool, max_joint_step_rad=0.01)


def test_path_keeps_clear_only_of_bodies_beyond_the_clearance(world):
    arm = Arm(world)
    path = arm.solve_path([make_T(DOWN, [0.45, y, 0.3]) for y in (-0.1, 0.0, 0.1)])
    # A plate 20 cm below the flange's last waypoint (the Panda's hand reaches 10 cm or so).
    T_last = arm.forward_kinematics(path[-1])
    plate = world.add_box([0.05, 0.05, 0.005], make_T(None, T_last[:3, 3] + [0.0, 0.0, -0.2]), mass=0.0)
    q_before = arm.joint_positions()
    arm.reset_joints(path[-1])
    gap = min(c[8] for c in p.getClosestPoints(arm.body_id, plate, 1.0, physicsClientId=world.client))
    arm.reset_joints(q_before)
    assert 0.0 < gap < 0.15
    assert arm.path_keeps_clear(path, [plate], gap - 0.005)
    assert not arm.path_keeps_clear(path, [plate], gap + 0.005)
    np.testing.assert_array_equal(arm.joint_positions(), q_before)  # set back where it was


def test_move_joints_at_speed_takes_the_flange_or_the_joint_time_whichever_is_longer(world):
    arm = Arm(world)
    q_start = arm.joint_positions()
    # A pure turn of the last joint: the flange stays put, the joint speed sets the time.
    q_turn = q_start + np.r_[np.zeros(6), 0.9]
    result = arm.move_joints_at_speed(world, q_turn, speed=0.1, joint_speed=1.5)
    assert result.reached and 0.6 - world.time_step <= result.duration_s <= 0.6 + arm.config.settle_s
    steps: list[float] = []
    arm.move_joints_at_speed(world, q_start, speed=0.1, joint_speed=100.0, callback=steps.append)
    # 0.9 rad at 100 rad/s is 9 ms: the shortest move, 0.15 s, holds (36 steps), settling aside.
    assert 36 <= len(steps) <= 36 + arm.config.settle_s / world.time_step
    # A long reach: the flange speed sets the time.
    q_far = arm.solve_ik(make_T(DOWN, [0.45, 0.3, 0.3]))
    distance = np.linalg.norm(arm.forward_kinematics(q_far)[:3, 3] - arm.T_world_flange()[:3, 3])
    assert distance > 0.2
    t0 = world.time
    arm.follow_path(world, [q_far], speed=0.1, joint_speed=100.0)
    assert distance / 0.1 - world.time_step <= world.time - t0 <= distance / 0.1 + arm.config.settle_s
    np.testing.assert_allclose(arm.joint_positions(), q_far, atol=2e-3)


def test_follow_path_stops_where_a_callback_finds_the_arm_touching(world):
    arm, cup = suction_setup(world)
    table = world.add_box([0.1, 0.1, 0.02], make_T(None, [0.5, 0.0, 0.02]), mass=0.0)
    down = arm.solve_path([make_T(DOWN, [0.5, 0.0, z]) for z in (0.3, 0.15, 0.0)], cup.T_flange_tcp)
    assert not arm.touches([table], carried=(cup.body_id,))

    class Touch(Exception):
        pass

    def stop_on_touch(_time: float) -> None:
        if arm.touches([table], carried=(cup.body_id,)):
            raise Touch

    with pytest.raises(Touch):
        arm.follow_path(world, down, speed=0.2, joint_speed=1.5, callback=stop_on_touch)
    # The cup, not the arm, met the table top, on the way to the last waypoint.
    assert arm.touches([table], carried=(cup.body_id,)) and not arm.touches([table])
    assert abs(cup.T_world_tcp()[2, 3] - 0.04) < 5 * MM


# -- suction --------------------------------------------------------------------------------------
def suction_setup(world: World, config: SuctionConfig | None = None):
    arm = Arm(world)
    cup = SuctionGripper(world, arm, config)
    return arm, cup


def test_suction_lifts_a_flat_box_top_approached_straight(world):
    arm, cup = suction_setup(world)
    box = world.add_box([0.04, 0.04, 0.03], make_T(None, [0.5, 0.0, 0.03]), mass=0.3)
    world.settle(0.2)
    approach(world, arm, cup.T_flange_tcp, make_T(DOWN, [0.5, 0.0, 0.06 + 0.002]))
    result = cup.activate(world)
    assert result.success and result.cause == "ok" and result.body_id == box
    assert result.tilt_rad < np.radians(2) and result.seal_error_m < 1e-4
    T_lift = make_T(DOWN, [0.5, 0.1, 0.26])
    T_tcp_box_before = np.linalg.inv(cup.T_world_tcp()) @ world.pose(box)
    arm.move_to(world, T_lift, 1.5, cup.T_flange_tcp)
    arm.dwell(world, 0.3)
    assert not cup.lost
    # The box rose with the cup and kept its pose in the cup frame.
    assert world.pose(box)[2, 3] > 0.2
    T_tcp_box_after = np.linalg.inv(cup.T_world_tcp()) @ world.pose(box)
    assert np.linalg.norm(T_tcp_box_after[:3, 3] - T_tcp_box_before[:3, 3]) < 2 * MM
    assert cup.release() == box
    arm.dwell(world, 1.0)
    assert world.pose(box)[2, 3] < 0.05  # dropped back onto the floor


def test_suction_fails_on_tilt(world):
    arm, cup = suction_setup(world)
    world.add_box([0.04, 0.04, 0.03], make_T(None, [0.5, 0.0, 0.03]), mass=0.3)
    world.settle(0.2)
    R = rotation_from_axis_angle([0, 1, 0], np.radians(30)) @ DOWN
    approach(world, arm, cup.T_flange_tcp, make_T(R, [0.5, 0.0, 0.062]))
    result = cup.activate(world)
    assert not result.success and result.cause == "tilt"
    assert abs(result.tilt_rad - np.radians(30)) < np.radians(2)
    assert cup.held is None


def test_suction_fails_seal_over_an_edge(world):
    arm, cup = suction_setup(world)
    world.add_box([0.04, 0.04, 0.03], make_T(None, [0.5, 0.0, 0.03]), mass=0.3)
    world.settle(0.2)
    # Cup center 4 mm inside the box's +x edge: a good part of the rim hangs in the air.
    approach(world, arm, cup.T_flange_tcp, make_T(DOWN, [0.536, 0.0, 0.062]))
    result = cup.activate(world)
    assert not result.success and result.cause == "seal"


def test_suction_fails_seal_on_a_strongly_curved_sphere(world):
    arm, cup = suction_setup(world)
    world.add_sphere(0.012, make_T(None, [0.5, 0.0, 0.012]), mass=0.05)
    world.settle(0.2)
    approach(world, arm, cup.T_flange_tcp, make_T(DOWN, [0.5, 0.0, 0.024 + 0.001]))
    result = cup.activate(world)
    assert not result.success and result.cause == "seal"
    assert result.seal_error_m > cup.config.seal_tolerance


def cup_on_box_beside(world: World, low: float, high: float, inset: float) -> tuple[SuctionGripper, int]:
    """A cup resting 2.5 mm above a box top and a fixed plate beside its +x rim ray, spanning
    ``low`` to ``high`` along the cup axis from the face (negative: behind the face), its near
    face ``inset`` inside the rim radius; the plate does not push the cup (as a pellet the
    solver lets overlap the wall)."""
    arm, cup = suction_setup(world)
    world.add_box([0.04, 0.04, 0.03], make_T(None, [0.5, 0.0, 0.03]), mass=0.3)
    world.settle(0.2)
    approach(world, arm, cup.T_flange_tcp, make_T(DOWN, [0.5, 0.0, 0.0625]))
    T = cup.T_world_tcp()
    face_z, rim_x = T[2, 3], T[0, 3] + cup.config.cup_radius
    plate = world.add_box([0.005, 0.003, (high - low) / 2],
                          make_T(None, [rim_x - inset + 0.005, T[1, 3], face_z - (low + high) / 2]), mass=0.0)
    p.setCollisionFilterPair(plate, cup.body_id, -1, -1, 0, physicsClientId=world.client)
    return cup, plate


def test_suction_seals_with_a_body_leaning_on_the_cup_wall_above_the_face(world):
    cup, _ = cup_on_box_beside(world, low=-0.015, high=-0.001, inset=0.0002)
    result = cup.activate(world)
    assert result.success, result


def test_suction_fails_seal_with_a_body_under_the_rim(world):
    cup, _ = cup_on_box_beside(world, low=0.0005, high=0.0015, inset=0.002)
    result = cup.activate(world)
    assert not result.success and result.cause == "seal"


def test_suction_fails_load_when_too_heavy_and_no_contact_in_the_air(world):
    arm, cup = suction_setup(world, SuctionConfig(vacuum_force_N=15.0))
    world.add_box([0.04, 0.04, 0.03], make_T(None, [0.5, 0.0, 0.03]), mass=2.0)
    world.settle(0.2)
    approach(world, arm, cup.T_flange_tcp, make_T(DOWN, [0.5, 0.0, 0.062]), standoff=0.05)
    assert cup.activate(world).cause == "load"
    arm.move_to(world, make_T(DOWN, [0.5, 0.0, 0.12]), 0.5, cup.T_flange_tcp)
    assert cup.activate(world).cause == "no_contact"


def test_suction_loses_a_load_it_cannot_accelerate(world):
    arm, cup = suction_setup(world, SuctionConfig(vacuum_force_N=15.0))
    box = world.add_box([0.04, 0.04, 0.03], make_T(None, [0.5, 0.0, 0.03]), mass=1.3)  # 12.8 N: holds at rest
    world.settle(0.2)
    approach(world, arm, cup.T_flange_tcp, make_T(DOWN, [0.5, 0.0, 0.062]))
    assert cup.activate(world).success
    arm.move_to(world, make_T(DOWN, [0.5, 0.0, 0.30]), 0.25, cup.T_flange_tcp)  # jerked up
    arm.dwell(world, 0.5)
    assert cup.lost and cup.held is None
    assert world.pose(box)[2, 3] < 0.05


# -- parallel gripper -----------------------------------------------------------------------------
def grasp_and_lift(world: World, offset: np.ndarray, mass: float = 0.1) -> tuple[float, bool]:
    """Grasps a 5 cm cube at ``offset`` from its center (grasp frame y = closing direction)."""
    arm = Arm(world)
    gripper = ParallelGripper(world, arm)
    cube = world.add_box([0.025] * 3, make_T(None, [0.5, 0.0, 0.025]), mass=mass)
    world.settle(0.2)
    T_grasp = make_T(DOWN, np.array([0.5, 0.0, 0.03]) + offset)
    approach(world, arm, gripper.T_flange_tcp, T_grasp, standoff=0.1)
    gripper.close(world)
    arm.move_to(world, make_T(DOWN, T_grasp[:3, 3] + [0.0, 0.0, 0.15]), 1.0, gripper.T_flange_tcp)
    arm.dwell(world, 0.5)
    return world.pose(cube)[2, 3], gripper.is_holding(cube)


def test_parallel_gripper_lifts_a_centrally_grasped_cube(world):
    height, holding = grasp_and_lift(world, np.zeros(3))
    assert holding and height > 0.16


def test_parallel_gripper_misses_a_cube_grasped_3cm_off_its_side(world):
    # 3 cm along the closing direction (world -y is grasp +y): one finger lands on the cube.
    height, holding = grasp_and_lift(world, np.array([0.0, 0.03, 0.0]))
    assert not holding and height < 0.03


def test_parallel_gripper_holds_by_friction_only(world):
    # 2.5 kg needs 24.5 N of friction; 2 fingers x 20 N x (1.0 x 0.5) give 20 N: it slips.
    height, holding = grasp_and_lift(world, np.zeros(3), mass=2.5)
    assert height < 0.05
