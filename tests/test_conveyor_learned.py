"""conveyor-stereo with the built-in conveyor model instead of the oracle."""

import json

import numpy as np
import pytest

from manipercept.cli import main
from manipercept.detect.choice import CONVEYOR_MODEL
from manipercept.detect.learned import LearnedDetector


def test_the_conveyor_model_is_shipped_and_finds_cubes():
    detector = LearnedDetector(CONVEYOR_MODEL)
    assert detector.names == ["cube"]
    assert detector.recipe["data"]


@pytest.mark.slow
def test_an_episode_with_the_learned_detector_locates_and_sorts_its_cube(tmp_path):
    assert main(["eval", "conveyor-stereo", "--episodes", "1", "--seed", "4", "--out", str(tmp_path), "--no-record",
                 "--set", "scene.rig.image_size=512", "--set", "detector=learned"]) == 0
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    episode = json.loads((tmp_path / "episodes.jsonl").read_text().splitlines()[0])
    assert episode["detector"] == "learned" and episode["detector_ms"]
    assert metrics["estimation_rate"] == 1.0
    # The oracle's run of these seeds at 512 px: every cube within 0.8 mm (test_experiment_conveyor).
    assert metrics["position_rmse_mm"] < 3.0
    assert metrics["pick_success_rate"] == 1.0
    assert np.isfinite(metrics["detector_time_ms_median"])
