"""kitchen-fronts experiment: an episode end to end through the CLI, the PartNet-Mobility path,
and the scoring of an axis against the truth."""

import dataclasses
import json

import numpy as np
import pytest
from partnet_model import write_partnet_model

from manipercept.cli import main
from manipercept.experiments.kitchen_fronts import (
    FAILURE_CAUSES,
    KitchenFrontsExperiment,
    axis_position_error_mm,
)
from manipercept.sim.scenarios.kitchen_fronts import FrontTruth, KitchenSceneConfig, simulate_kitchen
from manipercept.viz.recording import Recorder

METRICS = ("fronts_estimated_fraction", "handles_estimated_fraction", "translation_axes_estimated_fraction",
           "rotation_axes_estimated_fraction", "axis_direction_error_deg_median",
           "rotation_axis_position_error_mm_median", "handle_position_error_mm_median", "open_success_rate",
           "object_estimation_ms_median", "open_success_rate_first_attempt",
           "rotation_axes_after_interaction_fraction", "translation_axes_after_opening_fraction",
           "rotation_axes_after_opening_fraction", "axis_after_opening_direction_error_deg_median")


def _door(axis_point=(0.0, -0.3, 0.4), axis=(0.0, 0.0, 1.0)) -> FrontTruth:
    """A 0.6 x 0.8 m door facing +x, hinged on its -y edge."""
    return FrontTruth("door", 0, 0, "j", "revolute", np.array(axis_point, float), np.array(axis, float), (0.0, 1.9),
                      np.array([0.0, 0.0, 0.4]), np.array([1.0, 0.0, 0.0]), (0.6, 0.8), np.array([0.03, 0.25, 0.4]),
                      "bar", "left", "front_rotational", 0, 1, 1, 2, "generated")


def test_axis_position_error_is_the_mean_distance_over_the_front_height():
    door = _door()
    assert axis_position_error_mm(door, np.array([0.0, -0.3, 2.0]), np.array([0.0, 0.0, -1.0])) == pytest.approx(0.0)
    # Shifted 10 mm across: 10 mm everywhere, whatever point of the line is given.
    assert axis_position_error_mm(door, np.array([0.01, -0.3, -5.0]), np.array([0.0, 0.0, 1.0])) == pytest.approx(10.0)
    # Tilted about the front's mid height by 0.05 rad: 0 at the middle, growing to the ends; the
    # estimated line's point nearest to the truth's at s from the middle lies s sin cos off it.
    tilted = np.array([np.sin(0.05), 0.0, np.cos(0.05)])
    error = axis_position_error_mm(door, np.array([0.0, -0.3, 0.4]), tilted)
    ends = 0.4 * np.sin(0.05) * np.cos(0.05) * 1e3
    assert error == pytest.approx(ends * np.mean(np.abs(np.linspace(-1, 1, 11))), rel=1e-3)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("kitchen")
    assert main(["eval", "kitchen-fronts", "--episodes", "1", "--seed", "0", "--out", str(out)]) == 0
    return out, json.loads((out / "metrics.json").read_text())


@pytest.mark.slow
def test_an_episode_writes_every_metric_with_sane_values(run):
    out, metrics = run
    for key in METRICS:
        assert key in metrics, key
    for key in METRICS[:4] + METRICS[-5:-1] + ("open_success_rate",):
        assert metrics[key] is None or 0.0 <= metrics[key] <= 1.0, key
    # The retry can only add successes; the interaction only corrects axes.
    assert metrics["open_success_rate"] >= metrics["open_success_rate_first_attempt"]
    assert metrics["rotation_axes_after_interaction_fraction"] >= metrics["rotation_axes_estimated_fraction"]
    assert metrics["fronts_in_view"] >= 1 and metrics["open_attempts"] >= 1
    assert 0.0 < metrics["object_estimation_ms_median"] < 1000.0
    assert metrics["axis_direction_error_deg_median"] < 10.0  # most axes are right
    rows = [row for line in (out / "episodes.jsonl").read_text().splitlines() for row in json.loads(line)["fronts"]]
    assert len(rows) == metrics["fronts_in_view"]
    for row in rows:
        assert row["cause"] is None or row["cause"] in FAILURE_CAUSES
        assert (row["cause"] is None) == bool(row["opened"])
    report = (out / "report.md").read_text()
    for title in ("Table 6", "Table 7", "Table 8", "Failures by cause"):
        assert title in report
    assert (out / "recording.rrd").stat().st_size > 10_000  # the view, detections and estimates


@pytest.mark.slow
@pytest.mark.parametrize("drawer_handle", [True, False])  # False: the limitation case, a flat drawer front
def test_a_partnet_model_in_the_scene_is_estimated_and_opened(tmp_path, drawer_handle):
    folder = write_partnet_model(tmp_path / "cabinet_7128", drawer_handle=drawer_handle)
    experiment = KitchenFrontsExperiment()
    config = experiment.default_config()
    config = experiment.resolve_config(dataclasses.replace(config, scene=dataclasses.replace(
        config.scene, extra_models=(str(folder),), extra_model_height=0.8, units_min=1, units_max=1)))
    result = experiment.run_episode(config, 4, Recorder(None), lambda text: None)  # seed 4: the model fills the view
    rows = {row["name"].split(":")[1]: row for row in result["fronts"] if row["source"] == str(folder)}
    door, drawer = rows["joint_0"], rows["joint_1"]
    assert door["kind"] == "revolute" and drawer["kind"] == "prismatic"
    assert drawer["has_handle"] == drawer_handle
    for row in (door, drawer):
        assert row["detected"] and row["estimated_kind"] == row["kind"]
        assert row["axis_direction_error_deg"] < 2.0
        assert row["opened"] is not None  # the arm tried every matched front
    assert door["axis_position_error_mm"] < 10.0 and door["opened"]
    # The circle fitted to the pull's trajectory is an axis estimate of its own, after opening.
    assert door["axis_ok_after_opening"] and door["axis_after_opening_direction_error_deg"] < 1.0
    if drawer_handle:
        assert drawer["handle_ok"] and drawer["opened"]
    else:
        assert drawer["cause"] == "no handle"  # nothing to grasp on a flat drawer front
    assert json.dumps(result)  # an episodes.jsonl line


def test_a_grasp_holds_along_a_handle_but_not_beside_it(tmp_path):
    folder = write_partnet_model(tmp_path / "cabinet")
    config = KitchenSceneConfig(extra_models=(str(folder),), extra_model_height=0.8, units_min=1, units_max=1)
    world, scene, _ = simulate_kitchen(config, 4)
    try:
        fronts = {front.name: front for front in scene.fronts}
        door = fronts["cabinet:joint_0"]  # a vertical visual-only handle, 13 cm long at this scale
        along, beside = door.handle_center_world + [0, 0, 0.05], door.handle_center_world + [0, 0.05, 0]
        assert scene.distance_to_handle(world, door, along) < 1e-6
        assert scene.distance_to_handle(world, door, beside) > 0.03
        drawer = next(front for front in scene.fronts if front.source == "generated" and front.kind == "prismatic"
                      and front.handle_kind == "bar")  # a horizontal bar on a collision link
        center = drawer.handle_center_world
        assert scene.distance_to_handle(world, drawer, center + [0, 0.04, 0]) < 1e-6
        assert scene.distance_to_handle(world, drawer, center + [0, 0, 0.05]) > 0.03
    finally:
        world.close()
