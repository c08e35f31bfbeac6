"""rail-block end to end on a short simulated episode, and `manipercept centroids` on recorded frames."""

import json

import cv2
import numpy as np
import pytest

from manipercept.cli import main
from manipercept.core.se3 import angle_between
from manipercept.detect.oracle import OracleConfig, OracleDetector
from manipercept.io import write_frame_folder
from manipercept.pipelines.rail_block import RailBlockPipeline, RailBlockPipelineConfig
from manipercept.sim.noise import DepthNoiseConfig, ImageNoiseConfig
from manipercept.sim.scenarios.rail_block import RailBlockSceneConfig, simulate_rail_block

SHORT = RailBlockSceneConfig(dwell_s=0.6, move_s=1.0)


@pytest.fixture(scope="module")
def episode():
    records = list(simulate_rail_block(SHORT, DepthNoiseConfig(), ImageNoiseConfig(), seed=21))
    oracle_rng = np.random.default_rng(5)
    detections = [OracleDetector(lambda f, r=r: (r.part_mask, r.part_labels), oracle_rng,
                                 OracleConfig()).detect(r.frame) for r in records]
    return records, detections


def run(config, records, detections):
    pipeline = RailBlockPipeline(config)
    return [pipeline.process(r.frame, d) for r, d in zip(records, detections)]


@pytest.mark.slow
def test_default_pipeline_finds_the_block_and_the_rail(episode):
    records, detections = episode
    results = run(RailBlockPipelineConfig(), records, detections)
    truth = records[-1].centroids_world[records[-1].assemblies[0].block_ids[0]]
    rail = records[-1].assemblies[0].rail_direction_world
    final = results[-1]
    block = min((t for t in final.tracks if t.label == "block"), key=lambda t: np.linalg.norm(t.centroid - truth))
    # Measured on this episode: block 6.9 mm off, direction 7.7e-4 rad (1.4e-3 with rod_axis=moments,
    # 1.1e-3 with rod_axis=surface).
    assert np.linalg.norm(block.centroid - truth) < 0.008
    motion = next(m for m in final.motions if m.model.block_id == block.track_id)
    assert angle_between(motion.model.direction, rail, undirected=True) < 0.001
    # The push plan runs along the rail, starting outside the block.
    push = motion.push_goal - motion.push_start
    assert angle_between(push, rail, undirected=True) < 0.002
    assert np.linalg.norm(motion.push_start - block.centroid) > 0.03


@pytest.mark.slow
def test_the_papers_method_is_measurably_worse_on_the_same_frames(episode):
    records, detections = episode
    truth = records[-1].centroids_world[records[-1].assemblies[0].block_ids[0]]

    def block_error(config):
        tracks = [t for t in run(config, records, detections)[-1].tracks if t.label == "block"]
        return min(np.linalg.norm(t.centroid - truth) for t in tracks)

    assert block_error(RailBlockPipelineConfig.paper()) > 2 * block_error(RailBlockPipelineConfig())


@pytest.mark.slow
def test_centroids_command_on_a_recorded_folder(tmp_path, episode, capsys):
    records, detections = episode
    chosen = records[::8]
    frames = [r.frame for r in chosen]
    folder = tmp_path / "frames"
    write_frame_folder(folder, [type(f)(f.color, f.depth, f.intrinsics, f.stamp, f.name) for f in frames])
    dets = {}
    for record, items in zip(chosen, detections[::8]):
        entries = []
        for k, d in enumerate(items):
            mask_name = f"{record.frame.name}_{k}.png"
            cv2.imwrite(str(tmp_path / mask_name), d.mask.astype(np.uint8) * 255)
            entries.append({"label": {"block": "carriage"}.get(d.label, d.label), "box": d.box.tolist(),
                            "score": d.score, "mask": mask_name})
        entries += [{"label": "carriage", "box": [700, 10, 800, 50]},  # outside the image
                    {"label": "rod", "box": [10, 10, 10, 40]},  # empty
                    {"label": "lamp", "box": [0, 0, 50, 50]}]  # unknown label
        dets[record.frame.name] = entries
    (tmp_path / "dets.json").write_text(json.dumps(dets))
    out = tmp_path / "out.json"
    assert main(["centroids", "--frames", str(folder), "--detections", str(tmp_path / "dets.json"),
                 "--out", str(out), "--labels", "block=carriage,bearing=bearing,rod=rod"]) == 0
    result = json.loads(out.read_text())
    assert [f["frame"] for f in result["frames"]] == [f.name for f in frames]
    last = result["frames"][-1]
    reasons = sorted(s["reason"] for s in last["skipped"])
    assert "box outside the image" in reasons and "empty box" in reasons and "unknown label 'lamp'" in reasons
    blocks = [o for o in last["objects"] if o["label"] == "block"]
    assert blocks and set(blocks[0]) == {"label", "track_id", "centroid", "centroid_filtered", "obb", "num_points"}
    # Without camera poses the tracks live in the camera frame; the block is where it is.
    truth_camera = np.linalg.inv(chosen[-1].frame.T_world_camera) @ np.append(
        chosen[-1].centroids_world[chosen[-1].assemblies[0].block_ids[0]], 1)
    assert np.linalg.norm(np.array(blocks[0]["centroid"]) - truth_camera[:3]) < 0.03


def test_centroids_rejects_bad_label_mapping(tmp_path, capsys):
    (tmp_path / "d.json").write_text("{}")
    assert main(["centroids", "--frames", str(tmp_path), "--detections", str(tmp_path / "d.json"),
                 "--out", str(tmp_path / "o.json"), "--labels", "wheel=w"]) == 2
    assert "--labels" in capsys.readouterr().err
