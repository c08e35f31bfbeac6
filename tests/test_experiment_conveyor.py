"""conveyor-stereo end to end at a reduced resolution: calibration, every method, physical picks."""

import json

import numpy as np
import pytest

from manipercept.cli import main

SMALL = ["--set", "scene.rig.image_size=512"]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("conveyor")
    assert main(["eval", "conveyor-stereo", "--episodes", "3", "--seed", "4", "--out", str(out), "--no-record",
                 *SMALL]) == 0
    return out, json.loads((out / "metrics.json").read_text())


@pytest.mark.slow
def test_every_metric_the_issue_names_is_written(run):
    _, metrics = run
    for key in ("position_rmse_mm", "position_rmse_mm_feature", "position_rmse_mm_block_matching", "estimation_rate",
                "estimate_ms_median", "calibration_reprojection_px", "baseline_error_mm", "pick_success_rate",
                "cycle_time_s_mean"):
        assert np.isfinite(metrics[key]), key


@pytest.mark.slow
def test_the_centroid_method_beats_the_papers_and_the_robot_sorts_every_cube(run):
    out, metrics = run
    # 512 px is a quarter of the paper's resolution. This run measured (docs/results/
    # regression-issue11): RMSE 0.67 mm (feature 16.2, block matching 21.1), every cube
    # located, classified and sorted, reprojection 0.047 px, baseline error 0.019 mm.
    assert metrics["position_rmse_mm"] < 0.8
    assert metrics["position_rmse_mm_feature"] > 10 * metrics["position_rmse_mm"]
    assert metrics["estimation_rate"] == 1.0
    assert metrics["class_accuracy"] == 1.0
    assert metrics["pick_success_rate"] == 1.0
    assert metrics["cycle_time_s_mean"] < 7.0
    assert metrics["calibration_reprojection_px"] < 0.06
    assert metrics["baseline_error_mm"] < 0.05
    report = (out / "report.md").read_text()
    assert "Figure 16" in report and (out / "plots" / "regression.png").exists()


@pytest.mark.slow
def test_positions_are_scored_against_the_true_centroid_not_the_estimate(run):
    out, _ = run
    episodes = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    for episode in episodes:
        truth = np.array(episode["truth_left"])
        dense = np.array(episode["methods"]["dense"]["position"])
        # The truth is the cube's center, half an edge below its top face: ~0.5 m - edge / 2 deep.
        assert truth[2] == pytest.approx(0.5 - episode["edge"] / 2, abs=0.01)
        assert np.linalg.norm(dense - truth) < 0.003
