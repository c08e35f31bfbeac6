"""The tabletop chain against simulation truth: estimates near the true centroids, honest errors."""

import json

import numpy as np
import pytest

from manipercept.cli import main
from manipercept.core.config import apply_overrides
from manipercept.experiments import base
from manipercept.experiments.tabletop import TabletopExperiment, _errors

# The primitives-only scene these tests measured (before the background, touching and mesh
# cases of issue 12, which docs/tabletop.md measures).
PRIMITIVES_ONLY = ["scene.table_half_extents=0.6,0.45", "scene.background_walls=false", "scene.touching_fraction=0",
                   "scene.mesh_fraction=0"]
PERFECT_SENSING = [
    *PRIMITIVES_ONLY, "depth_noise.enabled=false", "image_noise.enabled=false", "oracle.box_jitter_frac=0",
    "oracle.box_jitter_px=0", "oracle.miss_probability=0", "oracle.false_positives_per_frame=0",
    "oracle.label_confusion_probability=0", "oracle.mask_edge_px=0", "scene.views=3",
]


def run_episodes(overrides, seeds=(1, 2)):
    experiment = TabletopExperiment()
    config = apply_overrides(experiment.default_config(), overrides)
    return [experiment.run_episode(config, seed, base.Recorder(None), lambda text: None) for seed in seeds]


@pytest.mark.slow
def test_perfect_sensing_shows_the_surface_bias_and_nothing_else():
    episodes = run_episodes(PERFECT_SENSING)
    estimates, truths = _errors(episodes, "mean")
    assert len(estimates) >= 6
    errors = estimates - truths
    # The visible surface is nearer the camera than the centroid: z error < 0 for every object.
    assert np.all(errors[:, 2] < -0.005)
    # Across the optical axis the mean is unbiased to a few millimetres.
    assert np.abs(errors[:, :2].mean(axis=0)).max() < 0.004
    obb_estimates, obb_truths = _errors(episodes, "obb")
    obb_error = np.linalg.norm(obb_estimates - obb_truths, axis=1)
    # Measured: the box center's mean error 0.40 of the point mean's, at most 30 mm.
    assert obb_error.mean() < 0.45 * np.linalg.norm(errors, axis=1).mean()
    assert obb_error.max() < 0.035


@pytest.mark.slow
def test_realistic_noise_and_detector_errors_stay_bounded():
    experiment = TabletopExperiment()
    episodes = run_episodes(["scene.views=3", *PRIMITIVES_ONLY], seeds=(3, 4))
    metrics = experiment.metrics(episodes)
    assert metrics["frames"] == 6
    # Measured: 17.6 mm (the box center) against 34.1 mm for the point mean; recall 1.0.
    assert 5.0 < metrics["centroid_error_3d_mm_mean"] < 20.0  # noisy, so never zero
    assert metrics["centroid_error_3d_mm_mean_obb"] < 0.6 * metrics["centroid_error_3d_mm_mean_mean"]
    assert metrics["detection_recall"] >= 0.9


@pytest.mark.slow
def test_eval_command_writes_the_run_folder(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["eval", "tabletop", "--episodes", "2", "--seed", "3", "--out", str(out),
                 "--set", "scene.views=2"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    for key in ("centroid_error_3d_mm_mean", "centroid_error_3d_mm_max", "frames", "frame_time_ms_median",
                "box_only_recall", "box_only_centroid_error_3d_mm_median"):
        assert np.isfinite(metrics[key])
    assert metrics["frames"] == 4 and metrics["episodes"] == 2
    config = json.loads((out / "config.json").read_text())
    assert config["scene"]["views"] == 2 and config["seed"] == 3
    report = (out / "report.md").read_text()
    assert "| boxes only |" in report and "| masks |" in report
    assert "| obb | z |" in report and (out / "plots" / "centroid_error_by_shape.png").stat().st_size > 1000
    assert (out / "recording.rrd").stat().st_size > 10_000
    assert len((out / "episodes.jsonl").read_text().splitlines()) == 2
    assert "centroid_error_3d_mm_mean" in capsys.readouterr().out


def test_interrupted_eval_keeps_finished_episodes(tmp_path, monkeypatch):
    calls = []

    def run_episode(self, config, seed, recorder, progress):
        calls.append(seed)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return {"rows": [], "frame_ms": {"mean": [1.0], "obb": [2.0]}, "frames": 1, "primary_method": "obb",
                "counts": dict.fromkeys(("visible", "detections", "found", "false_positives", "label_errors",
                                         "skipped"), 0)}

    monkeypatch.setattr(TabletopExperiment, "run_episode", run_episode)
    assert main(["eval", "tabletop", "--episodes", "5", "--out", str(tmp_path), "--no-record"]) == 130
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["episodes"] == 1 and metrics["frame_time_ms_median"] == 2.0
    assert len((tmp_path / "episodes.jsonl").read_text().splitlines()) == 1


def test_unknown_set_key_is_a_one_line_error(tmp_path, capsys):
    assert main(["eval", "tabletop", "--out", str(tmp_path), "--set", "scene.colour=red"]) == 2
    message = capsys.readouterr().err.strip()
    assert "\n" not in message and "scene.colour" in message and "scene.views" in message
    assert not (tmp_path / "metrics.json").exists()


def test_list_and_print_config(capsys):
    assert main(["eval", "--list"]) == 0
    assert "tabletop" in capsys.readouterr().out
    assert main(["eval", "tabletop", "--print-config", "--set", "scene.views=7"]) == 0
    assert json.loads(capsys.readouterr().out)["scene"]["views"] == 7
    assert main(["eval", "nowhere", "--out", "x"]) == 2


@pytest.mark.slow
def test_episodes_in_worker_processes_give_the_same_results(tmp_path):
    results = {}
    for jobs in (1, 2):
        out = tmp_path / f"jobs{jobs}"
        assert main(["eval", "tabletop", "--episodes", "2", "--seed", "5", "--out", str(out), "--no-record",
                     "--set", "scene.views=1", "--jobs", str(jobs)]) == 0
        results[jobs] = json.loads((out / "metrics.json").read_text())
        assert len((out / "episodes.jsonl").read_text().splitlines()) == 2
    for key in ("centroid_error_3d_mm_mean", "detection_recall", "frames"):
        assert results[1][key] == results[2][key]
    assert main(["eval", "tabletop", "--out", str(tmp_path / "x"), "--jobs", "0"]) == 2


def test_box_only_metrics_count_found_objects_within_50_mm():
    def row(error_mm, visible=True, method="obb"):
        return {"view": 0, "method": method, "shape": "box", "estimate": [error_mm / 1e3, 0.0, 1.0],
                "truth": [0.0, 0.0, 1.0], "num_points": 100, "depth": 1.0, "visible": visible}

    counts = dict.fromkeys(("visible", "detections", "false_positives", "label_errors", "skipped"), 0)
    episode = {"rows": [row(e) for e in (4, 6, 8, 30)] + [row(e, method="mean") for e in (90, 90, 90, 90)],
               # 80 mm is too far to count, and an object too little visible never counts.
               "box_only_rows": [row(10), row(20), row(80), row(5, visible=False)],
               "frame_ms": {"mean": [1.0], "obb": [2.0], "box_only": [3.0]}, "frames": 1, "primary_method": "obb",
               "counts": {**counts, "found": 4, "visible": 5, "box_only_skipped": 1}}
    metrics = TabletopExperiment().metrics([episode])
    assert metrics["mask_recall"] == 1.0 and metrics["box_only_recall"] == 0.5
    assert metrics["box_only_centroid_error_3d_mm_median"] == pytest.approx(15.0)
    assert metrics["box_only_centroid_error_3d_mm_max"] == pytest.approx(80.0)
    assert metrics["box_only_estimates"] == 4 and metrics["box_only_skipped_detections"] == 1
    assert metrics["box_only_frame_time_ms_median"] == 3.0 and metrics["frame_time_ms_median"] == 2.0


@pytest.mark.slow
def test_geometric_detector_in_the_tabletop_experiment():
    """``--set detector=geometric``: its recall, precision and mask IoU among the metrics and the
    headline (issue 15's targets); measured 1.0, 1.0, 0.80 on these views (docs/detectors.md)."""
    experiment = TabletopExperiment()
    metrics = experiment.metrics(run_episodes(["detector=geometric", "scene.views=2"], seeds=(0,)))
    assert metrics["detection_recall"] >= 0.95 and metrics["detection_precision"] >= 0.95
    assert 0.7 <= metrics["detection_mask_iou_mean"] <= 1.0
    assert metrics["detector_time_ms_median"] > 0 and np.isnan(metrics["label_error_rate"])
    targets = {key: target for key, target, _ in experiment.headline(metrics) if target is not None}
    assert {"detection_recall", "detection_precision", "detector_time_ms_median"} <= set(targets)
    assert "detection_precision" not in experiment.metrics(run_episodes(["scene.views=1"], seeds=(0,)))
