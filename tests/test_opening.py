"""Opening fronts with the simulated arm: plans from the true axis open the drawer and both
doors; an axis 20 deg off or a hinge on the wrong side fails by force; small errors still open."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from manipercept.core.se3 import make_T, rotation_from_axis_angle
from manipercept.errors import InputError
from manipercept.manipulation.opening import OpeningConfig, plan_opening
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


@pytest.mark.parametrize("kind", ["drawer", "door-left", "door-right"])
def test_axis_20_deg_wrong_fails_by_force(kind):
    result = open_front(kind, tilt_deg=20.0, tilt_across_front=True)
    assert not result.success and result.reason == "force limit"
    assert result.max_force_n > CONFIG.force_limit_n
    assert result.opened_fraction < CONFIG.open_fraction  # stopped, the front was not dragged open


@pytest.mark.parametrize("kind", ["door-left", "door-right"])
def test_hinge_on_the_wrong_side_fails_by_force(kind):
    result = open_front(kind, other_side=True)
    assert result.reason == "force limit" and result.opened_fraction < 0.05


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
    assert stuck.reason == "force limit" and stuck.opened_fraction < 0.05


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
def test_success_falls_with_the_axis_error():
    outcomes = success_sweep()
    for key, results in outcomes.items():
        print(key, [(r.reason, round(r.max_force_n, 1)) for r in results])
    rate = {key: np.mean([r.success for r in results]) for key, results in outcomes.items()}
    for kind in ("drawer", "door-left", "door-right"):
        assert rate[(kind, "tilt_deg", 0.0)] == rate[(kind, "tilt_deg", 2.0)] == rate[(kind, "shift_m", 0.010)] == 1.0
        assert rate[(kind, "tilt_deg", 20.0)] <= 0.25
    assert rate[("drawer", "shift_m", 0.050)] == 1.0  # a line's position does not matter
    assert rate[("door-left", "shift_m", 0.050)] < 1.0


def test_the_arm_stands_at_the_first_placement_that_reaches_the_plan():
    far = (-10.0, 1.0)  # on the floor 1 m from the pull: beyond the xArm6's reach
    assert open_front("drawer", wrist=WristConfig(placements=(far,))).reason == "unreachable"
    assert open_front("drawer", wrist=WristConfig(placements=(far, (-0.3, 0.55)))).success
