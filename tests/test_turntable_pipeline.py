"""The turntable-occlusion pipeline, experiment and ``reconstruct`` command (seed 001)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from manipercept.commands.reconstruct import add_parser
from manipercept.errors import InputError
from manipercept.experiments.turntable_occlusion import TurntableOcclusionConfig, TurntableOcclusionExperiment
from manipercept.sim.scenarios.turntable_occlusion import TurntableSceneConfig, simulate_turntable
from manipercept.viz.recording import Recorder

# Low resolution; a 4-frame "turn" (90 degrees a frame) renders fast, the re-acquisitions turn
# 5 degrees a frame, as the default turn does.
SMALL = TurntableSceneConfig(width=480, height=300, frames=4, reacquire_frames=6, reacquire_turn_deg=30.0)


def run_cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    add_parser(parser.add_subparsers())
    args = parser.parse_args(argv)
    return args.command(args)


@pytest.fixture(scope="module")
def sequence(tmp_path_factory) -> Path:
    """The T1 re-acquisition of a small episode written as L*.png, R*.png and calib.json."""
    folder = tmp_path_factory.mktemp("sequence")
    episode = simulate_turntable(SMALL, seed=1)
    episode.stereo_calibration.to_json(folder / "calib.json")
    for j, index in enumerate(i for i, phase in enumerate(episode.phases) if phase == "T1"):
        cv2.imwrite(str(folder / f"L{j:03d}.png"), episode.frames[index].left)
        cv2.imwrite(str(folder / f"R{j:03d}.png"), episode.frames[index].right)
    return folder


@pytest.mark.slow
def test_reconstruct_command_writes_models_and_poses(sequence, tmp_path, capsys):
    out = tmp_path / "out"
    assert run_cli(["reconstruct", "--left", str(sequence / "L*.png"), "--right", str(sequence / "R*.png"),
                    "--calib", str(sequence / "calib.json"), "--out", str(out)]) == 0
    poses = json.loads((out / "poses.json").read_text())
    assert len(poses["frames"]) == 6 and poses["frames"][1]["segmented"]
    assert len(poses["bodies"]) >= 2  # the workpiece and the tool
    for body_id, body in poses["bodies"].items():
        assert (out / f"model_{body_id}.ply").stat().st_size > 0 and body["model_points"] > 20
        first = np.array(next(iter(body["T_camera_object"].values())))
        np.testing.assert_allclose(first, np.eye(4), atol=1e-6)  # the body frame: its first frame's camera
    assert (out / "recording.rrd").stat().st_size > 0
    assert f"{len(poses['bodies'])} bodies found" in capsys.readouterr().out


def _calibration(path: Path, size: int = 64) -> Path:
    """An ideal rectified pair's CALIB.json (identity rectification, 0.1 m baseline)."""
    K = np.array([[100.0, 0, size / 2], [0, 100.0, size / 2], [0, 0, 1]])
    data = {"K_left": K, "dist_left": np.zeros(5), "K_right": K, "dist_right": np.zeros(5), "R": np.eye(3),
            "T": [-0.1, 0, 0], "R1": np.eye(3), "R2": np.eye(3), "P1": np.column_stack([K, np.zeros(3)]),
            "P2": np.column_stack([K, [-10.0, 0, 0]]),
            "Q": np.array([[1, 0, 0, -size / 2], [0, 1, 0, -size / 2], [0, 0, 0, 100.0], [0, 0, 10.0, 0]]),
            "image_size": [size, size], "rms_px": 0.0, "mean_reprojection_px": 0.0, "per_view_px": [],
            "used_views": [], "rejected_views": []}
    path.write_text(json.dumps({k: np.asarray(v).tolist() if k[0] in "KdRTPQ" else v for k, v in data.items()}))
    return path


@pytest.fixture
def bad_inputs(tmp_path):
    image = np.zeros((64, 64), np.uint8)
    for name in ("L0.png", "L1.png", "R0.png", "R1.png"):
        cv2.imwrite(str(tmp_path / name), image)
    cv2.imwrite(str(tmp_path / "S0.png"), np.zeros((32, 32), np.uint8))
    (tmp_path / "B0.png").write_bytes(b"not a png")
    (tmp_path / "corrupt.json").write_text("{")
    return tmp_path, _calibration(tmp_path / "calib.json")


@pytest.mark.parametrize("left, right, calib, problem", [
    ("X*.png", "R*.png", "calib.json", "matches no file"),
    ("L*.png", "R0.png", "calib.json", "2 left and 1 right images"),
    ("L0.png", "B0.png", "calib.json", "B0.png"),
    ("L*.png", "R*.png", "missing.json", "missing.json"),
    ("L*.png", "R*.png", "corrupt.json", "corrupt.json"),
    ("S0.png", "S0.png", "calib.json", "32x32"),
])
def test_reconstruct_bad_input(bad_inputs, left, right, calib, problem):
    folder, _ = bad_inputs
    with pytest.raises(InputError, match=problem):
        run_cli(["reconstruct", "--left", str(folder / left), "--right", str(folder / right),
                 "--calib", str(folder / calib), "--out", str(folder / "out")])
    assert not (folder / "out").exists()  # nothing written


def test_reconstruct_checks_the_output_first(bad_inputs):
    folder, calib = bad_inputs
    (folder / "file").write_text("")
    with pytest.raises(InputError, match="is a file"):
        run_cli(["reconstruct", "--left", str(folder / "X*.png"), "--right", str(folder / "R*.png"),
                 "--calib", str(calib), "--out", str(folder / "file")])


@pytest.mark.slow
def test_small_episode_has_the_metrics():
    experiment = TurntableOcclusionExperiment()
    config = TurntableOcclusionConfig(scene=SMALL)
    row = experiment.run_episode(config, 1, Recorder(None), lambda line: None)
    assert set(row["acquisitions"]) == {"turn", "T1", "T2", "T3"}
    metrics = experiment.metrics([row])
    keys = {"registration_rmse_mm", *(f"registration_rmse_mm_{b}" for b in ("open_loop", "icp", "gicp",
                                                                          "icp_unsegmented")),
            "segmentation_f1", "clusters_correct_fraction", "pose_rotation_error_deg_mean",
            "pose_translation_error_mm_mean", "pose_centroid_error_mm_mean", "frame_time_ms_median",
            "loop_closure_ms"}
    assert keys <= set(metrics)
    assert 0.5 < metrics["segmentation_f1"] <= 1.0
    assert 0 < metrics["frame_time_ms_median"] < 5000
    # The re-acquisitions turn 5 degrees a frame: the workpiece is found and modelled there (the
    # 4-frame turn, 90 degrees a frame, is too coarse to track).
    assert np.mean(row["acquisitions"]["T1"]["f1_workpiece"]) > 0.9
    for phase in ("T1", "T2", "T3"):
        acquisition = row["acquisitions"][phase]
        assert acquisition["model_points"] > 50
        assert acquisition["rmse_mm"]["ours"] < 1.0  # a third of the surface, to the mesh
