import dataclasses
import json

import numpy as np
import pytest

from manipercept.core import CameraIntrinsics, RGBDFrame
from manipercept.detect import OracleConfig, OracleDetector, detections_from_json
from manipercept.errors import InputError

NO_ERRORS = OracleConfig(box_jitter_frac=0, box_jitter_px=0, miss_probability=0, false_positives_per_frame=0,
                         label_confusion_probability=0, mask_edge_px=0, occlusion_miss_pixels=0,
                         thin_miss_probability=0)


def scene():
    mask = np.full((120, 160), -1, dtype=np.int32)
    mask[10:40, 20:60] = 3  # 1200 px
    mask[70:110, 90:150] = 5  # 2400 px
    mask[0:4, 0:5] = 7  # 20 px: too small to detect
    labels = {3: "block", 5: "rod", 7: "bearing"}
    frame = RGBDFrame(np.zeros((120, 160, 3), np.uint8), np.ones((120, 160), np.float32),
                      CameraIntrinsics.from_fov(160, 120, 0.8), name="0")
    return frame, mask, labels


def test_without_errors_boxes_and_masks_are_exact():
    frame, mask, labels = scene()
    detections = OracleDetector(lambda f: (mask, labels), np.random.default_rng(0), NO_ERRORS).detect(frame)
    by_label = {d.label: d for d in detections}
    assert set(by_label) == {"block", "rod"}
    np.testing.assert_array_equal(by_label["block"].box, [20, 10, 60, 40])
    np.testing.assert_array_equal(by_label["rod"].mask, mask == 5)


def test_default_errors_jitter_miss_confuse_and_invent():
    frame, mask, labels = scene()
    config = OracleConfig(miss_probability=0.1, false_positives_per_frame=0.5, label_confusion_probability=0.1)
    oracle = OracleDetector(lambda f: (mask, labels), np.random.default_rng(1), config)
    runs = [oracle.detect(frame) for _ in range(400)]
    true_boxes = {"block": np.array([20, 10, 60, 40]), "rod": np.array([90, 70, 150, 110])}
    near = lambda d, name: np.abs(d.box - true_boxes[name]).max() < 15  # noqa: E731
    blocks = [d for run in runs for d in run if near(d, "block")]
    assert 0.8 * 400 < len(blocks) < 0.97 * 400  # misses at about the configured rate
    offsets = np.array([d.box - true_boxes["block"] for d in blocks])
    assert 0.5 < offsets.std() < 4  # jittered, not exact
    confused = sum(d.label != "block" for d in blocks)
    assert 0.03 * len(blocks) < confused < 0.2 * len(blocks)
    spurious = [d for run in runs for d in run if not near(d, "block") and not near(d, "rod")]
    assert 0.35 * 400 < len(spurious) < 0.65 * 400
    assert np.mean([d.score for d in spurious]) < np.mean([d.score for d in blocks])


def test_partly_hidden_objects_are_missed_more_often():
    frame, mask, labels = scene()
    config = OracleConfig(occlusion_miss_pixels=2400, false_positives_per_frame=0)
    oracle = OracleDetector(lambda f: (mask, labels), np.random.default_rng(2), config)
    found = {"block": 0, "rod": 0}
    for _ in range(300):
        for d in oracle.detect(frame):
            found["block" if d.box[0] < 80 else "rod"] += 1
    # block: 1200 of 2400 px visible -> missed half the time; rod: fully visible.
    assert 0.35 * 300 < found["block"] < 0.65 * 300 and found["rod"] > 0.9 * 300


def test_detections_json_round_trip_and_errors(tmp_path):
    path = tmp_path / "dets.json"
    path.write_text(json.dumps({"0001": [{"label": "block", "box": [1, 2, 30, 40], "score": 0.9}]}))
    detections = detections_from_json(path)
    assert detections["0001"][0].label == "block" and detections["0001"][0].box.tolist() == [1, 2, 30, 40]
    path.write_text(json.dumps({"0001": [{"label": "block", "box": [1, 2]}]}))
    with pytest.raises(InputError, match="box"):
        detections_from_json(path)
    path.write_text("{not json")
    with pytest.raises(InputError, match="JSON"):
        detections_from_json(path)


def test_thin_objects_are_missed_more_often():
    frame, mask, labels = scene()
    mask[60:64, 0:150] = 9  # a rod seen edge-on: 4 px wide, 600 px
    labels = {**labels, 9: "rod"}
    config = OracleConfig(miss_probability=0.0, false_positives_per_frame=0, thin_miss_probability=0.3)
    oracle = OracleDetector(lambda f: (mask, labels), np.random.default_rng(4), config)
    thin = sum(any(d.box[3] - d.box[1] < 10 for d in oracle.detect(frame)) for _ in range(300))
    assert 0.6 * 300 < thin < 0.8 * 300


def test_box_only_mode_gives_the_same_boxes_without_masks():
    frame, mask, labels = scene()
    config = OracleConfig(false_positives_per_frame=2.0, label_confusion_probability=0.3)
    with_masks = OracleDetector(lambda f: (mask, labels), np.random.default_rng(5), config)
    boxes_only = OracleDetector(lambda f: (mask, labels), np.random.default_rng(5),
                                dataclasses.replace(config, masks=False))
    runs = [(with_masks.detect(frame), boxes_only.detect(frame)) for _ in range(20)]
    assert sum(len(b) for _, b in runs) > 40  # true and false detections alike
    for a, b in runs:
        assert all(d.mask is None for d in b) and all(d.mask is not None for d in a)
        assert [(d.label, d.score) for d in a] == [(d.label, d.score) for d in b]
        np.testing.assert_array_equal([d.box for d in a], [d.box for d in b])
