"""Opening fronts with the simulated arm: the pull follows the handle (equilibrium point control
on the trajectory fitted online), so the true axis and axes 10-20 deg off open the drawer and
both doors; a hinge on the wrong side or a stuck front fails by force."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from manipercept.core.se3 import make_T, rotation_from_axis_angle
from manipercept.errors import InputError
from manipercept.manipulation.opening import EquilibriumPointPull, OpeningConfig, fit_circle, fit_line, plan_opening
from manipercept.sim.models.cabinets import CabinetConfig, door, drawer
from manipercept.sim.opening import OpeningResult, WristConfig, arm_base_pose, execute_opening
from manipercept.sim.robot import Arm, ArmConfig
from manipercept.sim.world import World

CONFIG = OpeningConfig()
FLOOR = WristConfig(placements=((-10.0, 0.55),))
"""The arm on the floor 0.55 m from the pull, where the tables of docs/kitchen-fronts.md were measured."""


def _estimate(world: World, model, joint: str, tilt_deg: float, shift_m: float, rng: np.random.Generator,
              other_side: bool = False, tilt_across_front: bool = False):
    """The true axis, handle, normal and grasp of the front, the axis tilted by ``tilt_deg``
    about a random perpendicular through the axis point (or about the horizontal across the
    front) and shifted ``shift_m`` across itself in a random direction; ``other_side`` moves a
    door's axis to the opposite edge of the front."""
    axis = model.joint_axis_world(world, joint)
    parts = {truth.name: truth for truth in model.parts_world(world)}
    T_handle = next(t.T_world_part for name, t in parts.items() if name.endswith("_handle"))
    T_front = next(t.T_world_part for name, t in parts.items() if name in ("drawer_front", "door_panel"))
    normal, bar = T_front[:3, 0], T_handle[:3, 2]  # the panel's x is out of the front; the bar is the cylinder's z
    jaws = np.cross(-normal, bar) / np.linalg.norm(np.cross(-normal, bar))
    grasp = make_T(np.column_stack([np.cross(jaws, -normal), jaws, -normal]), T_handle[:3, 3])

    def across(direction: np.ndarray) -> np.ndarray:
        v = np.cross(direction, rng.normal(size=3))
        return v / np.linalg.norm(v)

    tilt_axis = T_front[:3, 1] if tilt_across_front else across(axis.direction_world)
    direction = rotation_from_axis_angle(tilt_axis, np.radians(tilt_deg)) @ axis.direction_world
    point = axis.point_world + shift_m * across(axis.direction_world)
    if other_side:
        point = point + 2.0 * (T_front[:3, 3] - axis.point_world) @ T_front[:3, 1] * T_front[:3, 1]
    return axis.kind, point, direction, T_handle[:3, 3], normal, grasp


def open_front(kind: str, tilt_deg: float = 0.0, shift_m: float = 0.0, seed: int = 0, other_side: bool = False,
               tilt_across_front: bool = False, friction: float = 2.0, own_arm: bool = False,
               wrist: WristConfig = FLOOR) -> OpeningResult:
    """Loads a drawer or a door ("door-left", "door-right") and opens it from a perturbed
    estimate; ``own_arm`` passes an arm loaded here instead of letting the execution load one."""
    with World(seed) as world:
        world.add_plane()
        if kind == "drawer":
            model, joint = drawer(world, CabinetConfig(friction=friction)), "drawer_slide"
        else:
            model, joint = door(world, CabinetConfig(hinge_side=kind.split("-")[1], friction=friction)), "hinge"
        estimate = _estimate(world, model, joint, tilt_deg, shift_m, world.rng, other_side, tilt_across_front)
        plan = plan_opening(*estimate, CONFIG)
        arm = Arm(world, ArmConfig(model="xarm6_jaws", settle_s=0.05), arm_base_pose(plan, wrist.placements[0])) \
            if own_arm else None
        result = execute_opening(world, model.body_id, model.joint_index[joint], plan, CONFIG, arm, wrist)
        if arm is not None:  # the arm stays, and its jaws around the handle collide with it again
            world.step()
            assert p.getContactPoints(arm.body_id, model.body_id, physicsClientId=world.client)
        return result


@pytest.mark.parametrize("kind", ["drawer", "door-left", "door-right"])
def test_true_axis_opens_the_front_with_little_force(kind):
    result = open_front(kind)
    assert result.success and result.reason == "opened"
    assert result.opened_fraction >= CONFIG.open_fraction
    # Measured 3.1 N (drawer) and 5.3 N (doors): friction and inertia, far below the limit.
    assert 0.5 < result.max_force_n < 0.25 * CONFIG.force_limit_n


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["drawer", "door-left", "door-right"])
def test_an_axis_10_deg_wrong_opens_and_the_pull_finds_the_true_axis(kind):
    # Open loop along the estimated arc or line this failed by force (docs/kitchen-fronts.md).
    result = open_front(kind, tilt_deg=10.0, tilt_across_front=True)
    assert result.success, result
    assert result.max_force_n < 0.5 * CONFIG.force_limit_n
    with World(0) as world:  # the truth, to score the fit against
        model = drawer(world, CabinetConfig()) if kind == "drawer" else door(world, CabinetConfig(
            hinge_side=kind.split("-")[1]))
        axis = model.joint_axis_world(world, "drawer_slide" if kind == "drawer" else "hinge")
    assert result.fit is not None and result.fit.kind == axis.kind
    assert abs(result.fit.axis_direction @ axis.direction_world) > np.cos(np.radians(1.0))
    if kind != "drawer":
        offset = result.fit.axis_point - axis.point_world
        assert np.linalg.norm(offset - (offset @ axis.direction_world) * axis.direction_world) < 0.005


@pytest.mark.slow
def test_a_plan_reached_only_halfway_is_still_pulled_and_opens():
    # Seed 0's 20 deg tilt puts the planned arc's second half beyond the floor arm's reach; the
    # followed pull stays on the door's own arc, which it reaches.
    result = open_front("door-left", tilt_deg=20.0, seed=0)
    assert result.success, result


@pytest.mark.parametrize("kind", ["door-left", "door-right"])
def test_hinge_on_the_wrong_side_fails_by_force(kind):
    result = open_front(kind, other_side=True)
    assert result.reason == "force limit" and result.opened_fraction < 0.05
    assert result.max_force_n > CONFIG.force_limit_n


def _arc(rng: np.random.Generator, noise_m: float, degrees: float = 45.0):
    """Positions on ``degrees`` of a 0.35 m circle about a tilted axis, with noise; (points, centre, axis)."""
    axis = np.array([0.1, -0.2, 1.0]) / np.linalg.norm([0.1, -0.2, 1.0])
    centre = np.array([0.4, -0.1, 0.9])
    start = np.cross(axis, [1.0, 0.0, 0.0])
    start = 0.35 * start / np.linalg.norm(start)
    points = [centre + rotation_from_axis_angle(axis, a) @ start for a in np.radians(np.linspace(0.0, degrees, 30))]
    return np.array(points) + rng.normal(scale=noise_m, size=(30, 3)), centre, axis


def test_the_circle_fit_recovers_a_noisy_arc_and_signs_its_axis_along_the_motion():
    points, centre, axis = _arc(np.random.default_rng(0), 0.0005)
    fit = fit_circle(points)
    assert fit.kind == "revolute" and fit.radius == pytest.approx(0.35, abs=0.01)
    assert fit.axis_direction @ axis > np.cos(np.radians(2.0))  # positive rotation continues the arc
    assert np.linalg.norm(np.cross(fit.axis_point - centre, axis)) < 0.01
    assert 0.0002 < fit.rms_m < 0.002
    assert fit_circle(points[::-1]).axis_direction @ axis < -0.99  # the other way round: the other sign
    with pytest.raises(InputError, match="collinear"):
        fit_circle(np.outer(np.linspace(0.0, 0.1, 5), [1.0, 2.0, 0.0]))


def test_the_line_fit_recovers_a_noisy_slide():
    direction = np.array([-0.6, 0.8, 0.0])
    points = np.array([0.2, 0.1, 0.5]) + np.outer(np.linspace(0.0, 0.1, 20), direction)
    fit = fit_line(points + np.random.default_rng(1).normal(scale=0.0005, size=points.shape))
    assert fit.kind == "prismatic" and fit.axis_direction @ direction > np.cos(np.radians(1.0))
    assert fit.rms_m < 0.001 and fit.radius == np.inf
    with pytest.raises(InputError, match="one place"):
        fit_line(np.zeros((4, 3)))


def test_the_setpoint_follows_the_sensed_arc_not_the_estimated_axis():
    points, centre, axis = _arc(np.random.default_rng(2), 0.0, 25.0)
    wrong = rotation_from_axis_angle([1.0, 0.0, 0.0], np.radians(10.0)) @ axis  # the estimate, 10 deg off
    normal = np.cross(axis, points[0] - centre)  # a front whose handle starts moving out of it
    grasp = make_T(None, points[0])
    plan = plan_opening("revolute", centre, wrong, points[0], normal / np.linalg.norm(normal), grasp, CONFIG)
    pull = EquilibriumPointPull(plan, CONFIG)
    early = pull.setpoint(grasp, grasp)  # nothing fitted yet: the estimate leads
    assert pull.fit is None and np.linalg.norm(early[:3, 3] - points[0]) > 0.0
    for point in points[1:]:
        setpoint = pull.setpoint(make_T(None, point), make_T(None, point))
    assert pull.fit is not None and pull.fit.axis_direction @ axis > np.cos(np.radians(0.5))
    # One period's advance ahead of the last sensed handle, on the true circle.
    assert np.linalg.norm(setpoint[:3, 3] - centre - (setpoint[:3, 3] - centre) @ axis * axis) == \
        pytest.approx(0.35, abs=1e-4)
    ahead = np.linalg.norm(setpoint[:3, 3] - points[-1])
    assert ahead == pytest.approx(CONFIG.pull_speed * CONFIG.control_period_s, rel=0.05)
    assert pull.travel() == pytest.approx(np.radians(25.0), abs=1e-3) and not pull.done()


@pytest.mark.parametrize("kind", ["drawer", "door-left", "door-right"])
def test_small_error_still_opens(kind):
    result = open_front(kind, tilt_deg=2.0, shift_m=0.010)
    assert result.success, result
    assert result.max_force_n < CONFIG.force_limit_n


def test_a_given_arm_opens_the_door_and_stays():
    assert open_front("door-left", own_arm=True).success


def test_force_is_the_fronts_resistance_and_a_stuck_front_fails():
    stiff = open_front("drawer", friction=25.0)
    assert stiff.success and 25.0 <= stiff.max_force_n < 32.0  # joint friction plus inertia, measured
    stuck = open_front("drawer", friction=60.0)
    # The equilibrium point's capped lead keeps the pull under the limit: it stalls, not drags.
    assert stuck.reason == "stalled" and stuck.opened_fraction < 0.05
    assert stuck.max_force_n < CONFIG.force_limit_n


def _plan(kind: str, direction, handle=(0.5, 0.2, 0.3)):
    grasp = make_T(np.column_stack([[0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]]), handle)
    return plan_opening(kind, np.array([0.5, -0.2, 0.3]), np.asarray(direction), np.asarray(handle),
                        np.array([-1.0, 0.0, 0.0]), grasp, CONFIG)


def test_drawer_pull_runs_out_of_the_front_whatever_the_axis_sign():
    for sign in (1.0, -1.0):
        plan = _plan("prismatic", [sign, 0.0, 0.0])
        moved = plan.T_world_path[-1, :3, 3] - plan.T_world_grasp[:3, 3]
        np.testing.assert_allclose(moved, [-CONFIG.pull_distance, 0.0, 0.0], atol=1e-12)
        np.testing.assert_allclose(plan.T_world_path[-1, :3, :3], plan.T_world_grasp[:3, :3])
    assert plan.T_world_pregrasp[0, 3] == pytest.approx(0.5 - CONFIG.approach_offset)


def test_door_arc_opens_outwards_and_turns_the_gripper_with_the_door():
    for sign in (1.0, -1.0):
        plan = _plan("revolute", [0.0, 0.0, sign])
        first, last = plan.T_world_path[0, :3, 3], plan.T_world_path[-1, :3, 3]
        assert first[0] < 0.5  # the handle's first step is out of the front (-x)
        # The gripper keeps its distance to the axis and turns by the pull angle.
        radius = np.linalg.norm(plan.T_world_path[:, :2, 3] - [0.5, -0.2], axis=1)
        np.testing.assert_allclose(radius, 0.4, atol=1e-12)
        turn = np.arccos((np.trace(plan.T_world_grasp[:3, :3].T @ plan.T_world_path[-1, :3, :3]) - 1) / 2)
        assert turn == pytest.approx(CONFIG.pull_angle_rad)
        assert last[1] < 0.2 and last[0] < first[0]


def test_bad_plans_are_input_errors():
    with pytest.raises(InputError, match="kind"):
        _plan("ball", [0.0, 0.0, 1.0])
    with pytest.raises(InputError, match="rotation axis"):
        _plan("revolute", [0.0, 0.0, 1.0], handle=(0.5, -0.2, 0.3))
    with pytest.raises(InputError, match="axis_direction"):
        _plan("prismatic", [0.0, 0.0, 0.0])


TILTS_DEG = (0.0, 2.0, 5.0, 10.0, 20.0)
SHIFTS_M = (0.0, 0.010, 0.025, 0.050)


def success_sweep(trials: int = 4) -> dict[tuple[str, str, float], list[OpeningResult]]:
    """Outcomes per (front, "tilt_deg" | "shift_m", error) over ``trials`` random error directions;
    the table in docs/kitchen-fronts.md (opening section)."""
    outcomes = {}
    for kind in ("drawer", "door-left", "door-right"):
        for tilt in TILTS_DEG:
            outcomes[(kind, "tilt_deg", tilt)] = [open_front(kind, tilt_deg=tilt, seed=s) for s in range(trials)]
        for shift in SHIFTS_M[1:]:
            outcomes[(kind, "shift_m", shift)] = [open_front(kind, shift_m=shift, seed=s) for s in range(trials)]
    return outcomes


@pytest.mark.slow
def test_the_followed_pull_tolerates_the_axis_error():
    outcomes = success_sweep()
    for key, results in outcomes.items():
        print(key, [(r.reason, round(r.max_force_n, 1)) for r in results])
    rate = {key: np.mean([r.success for r in results]) for key, results in outcomes.items()}
    for key, value in rate.items():
        assert value == 1.0, key  # open loop: 0.0-0.3 at 10 deg, 0.0-0.2 at 20 deg
    assert all(r.max_force_n < 0.5 * CONFIG.force_limit_n for results in outcomes.values() for r in results
               if r.success)


def test_the_arm_stands_at_the_first_placement_that_reaches_the_plan():
    far = (-10.0, 1.0)  # on the floor 1 m from the pull: beyond the xArm6's reach
    assert open_front("drawer", wrist=WristConfig(placements=(far,))).reason == "unreachable"
    assert open_front("drawer", wrist=WristConfig(placements=(far, (-0.3, 0.55)))).success
