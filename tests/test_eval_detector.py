"""``manipercept eval-detector`` and ``eval/detection.py``: COCO mAP of known detections (perfect,
shifted, missing), the geometric detector on rendered tabletop scenes, and the one-line input errors."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from manipercept.cli import main
from manipercept.core.records import Detection
from manipercept.eval.detection import ImageResult, detection_metrics, detection_report

CLASSES = ("box", "cylinder", "sphere")
WIDTH, HEIGHT = 160, 120


def truth_images() -> list[ImageResult]:
    """Three images with one rectangle of each class, at different places and sizes, masks filled."""
    results = []
    for image in range(3):
        truth = []
        for k, name in enumerate(CLASSES):
            x0, y0 = 10 + 45 * k + 3 * image, 20 + 10 * image
            box = np.array([x0, y0, x0 + 30 + 2 * k, y0 + 40 - 5 * k], dtype=np.float64)
            mask = np.zeros((HEIGHT, WIDTH), dtype=bool)
            mask[int(box[1]):int(box[3]), int(box[0]):int(box[2])] = True
            truth.append(Detection(box, name, 1.0, mask))
        results.append(ImageResult(WIDTH, HEIGHT, truth, [], 1.0))
    return results


def detected(results: list[ImageResult], shift_of_width: float, masks: bool = False) -> list[ImageResult]:
    """The truth as detections, each box moved right by ``shift_of_width`` of its width."""
    out = []
    for result in results:
        detections = []
        for item in result.truth:
            dx = shift_of_width * (item.box[2] - item.box[0])
            box = item.box + [dx, 0.0, dx, 0.0]
            detections.append(Detection(box, item.label, 0.9, np.roll(item.mask, int(dx), axis=1) if masks else None))
        out.append(ImageResult(result.width, result.height, result.truth, detections, result.inference_ms))
    return out


def test_truth_boxes_score_one_per_class():
    metrics = detection_metrics(detected(truth_images(), 0.0), CLASSES)
    for name in CLASSES:
        assert metrics[f"map50_{name}"] == pytest.approx(1.0) and metrics[f"map75_{name}"] == pytest.approx(1.0)
    assert metrics["map50"] == pytest.approx(1.0) and metrics["map75"] == pytest.approx(1.0)
    assert metrics["detections_per_image_mean"] == 3 and metrics["images"] == 3
    assert "map50_segm" not in metrics  # boxes without masks: no mask AP


def test_truth_masks_score_one_in_segm():
    metrics = detection_metrics(detected(truth_images(), 0.0, masks=True), CLASSES)
    assert all(metrics[f"map75_segm_{name}"] == pytest.approx(1.0) for name in CLASSES)


def test_boxes_shifted_by_a_fifth_pass_iou_half_but_not_three_quarters():
    metrics = detection_metrics(detected(truth_images(), 0.2), CLASSES)  # IoU 0.8 / 1.2 = 0.67
    for name in CLASSES:
        assert metrics[f"map50_{name}"] == pytest.approx(1.0) and metrics[f"map75_{name}"] == 0.0


def test_boxes_shifted_by_half_their_width_score_lower():
    metrics = detection_metrics(detected(truth_images(), 0.5), CLASSES)  # IoU 0.5 / 1.5 = 0.33
    assert metrics["map75"] == 0.0 and metrics["map50"] < 1.0
    assert metrics["map50"] == 0.0


def test_missing_class_scores_zero_and_absent_class_has_no_ap():
    results = detected(truth_images(), 0.0)
    without_spheres = [ImageResult(r.width, r.height, r.truth, [d for d in r.detections if d.label != "sphere"],
                                   r.inference_ms) for r in results]
    metrics = detection_metrics(without_spheres, (*CLASSES, "irregular"))
    assert metrics["map50_sphere"] == 0.0 and metrics["map50_box"] == pytest.approx(1.0)
    assert metrics["map50_irregular"] is None  # no truth of it: no AP, not in the mean
    assert metrics["map50"] == pytest.approx(2 / 3)
    report = detection_report(metrics, (*CLASSES, "irregular"), "t")
    assert "| sphere | 0.000 | 0.000 |" in report and "| irregular | - | - |" in report


class Recorder:
    """Finds nothing; notes the frames it saw and the thread counts it ran under."""

    def __init__(self):
        self.frames, self.threads = [], []

    def detect(self, frame):
        import cv2
        import numba

        self.frames.append(frame)
        self.threads.append((cv2.getNumThreads(), numba.get_num_threads()))
        return []


def test_rendered_truth_scores_one_per_class_and_detectors_run_on_one_thread():
    import cv2
    import numba

    from manipercept.commands.eval_detector import evaluate_images
    from manipercept.sim.dataset import CLASSES as SCENARIO_CLASSES
    from manipercept.sim.dataset import DatasetConfig

    before = cv2.getNumThreads(), numba.get_num_threads()
    recorder = Recorder()
    results = evaluate_images(recorder, "tabletop", 1000, 4, DatasetConfig(width=WIDTH, height=HEIGHT), None,
                              lambda name: None)
    assert recorder.threads == [(1, 1)] * 4 and (cv2.getNumThreads(), numba.get_num_threads()) == before
    assert [frame.color.shape for frame in recorder.frames] == [(HEIGHT, WIDTH, 3)] * 4
    assert all(result.truth and not result.detections for result in results)
    perfect = [ImageResult(r.width, r.height, r.truth, r.truth, r.inference_ms) for r in results]
    shown = sorted({item.label for r in results for item in r.truth})
    metrics = detection_metrics(perfect, SCENARIO_CLASSES["tabletop"])
    assert [metrics[f"map75_{name}"] for name in shown] == pytest.approx([1.0] * len(shown))
    assert metrics["map50_segm"] == pytest.approx(1.0)
    assert detection_metrics(results, SCENARIO_CLASSES["tabletop"])["map50"] == 0.0  # nothing found


def run(*args: str) -> int:
    return main(["eval-detector", *args])


def test_geometric_on_tabletop_writes_finite_metrics(tmp_path, capsys):
    out = tmp_path / "ed"
    assert run("tabletop", "--detector", "geometric", "--images", "3", "--size", "160x120", "--out", str(out)) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["images"] == 3
    for key in ("map50_object", "map75_object", "map50", "map75", "detections_per_image_mean",
                "inference_ms_median"):
        assert math.isfinite(metrics[key]), key
    assert 0.0 <= metrics["map75_object"] <= metrics["map50_object"] <= 1.0 and metrics["inference_ms_median"] > 0
    assert not any(key.startswith("map50_box") for key in metrics)  # class-agnostic
    report = (out / "report.md").read_text()
    assert "Class-agnostic" in report and "| object |" in report and "data set seed 1000" in report
    capsys.readouterr()
    assert run("tabletop", "--detector", "geometric", "--images", "1", "--size", "160x120", "--out", str(out),
               "--overwrite") == 0
    assert json.loads((out / "metrics.json").read_text())["images"] == 1


def error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


@pytest.mark.parametrize("change, line", [
    ({1: "banana"}, "manipercept: error: SCENARIO: unknown scenario 'banana'; choose one of tabletop, rail-block, "
                    "conveyor-stereo"),
    ({5: "0"}, "manipercept: error: --images: must be at least 1, got 0"),
    ({3: "yolo"}, "manipercept: error: --detector: unknown detector 'yolo'; choose from geometric, learned, "
                  "learned:PATH, onnx:PATH"),
    ({7: "160by120"}, "manipercept: error: --size: expected WxH pixels, 16 to 8192 each, e.g. 640x480; got "
                      "'160by120'"),
], ids=["scenario", "images", "detector", "size"])
def test_bad_options_exit_2_with_one_line(tmp_path, capsys, change, line):
    argv = ["tabletop", "--detector", "geometric", "--images", "1", "--size", "160x120", "--out", str(tmp_path / "ed")]
    for position, value in change.items():
        argv[position - 1] = value
    assert run(*argv) == 2
    assert error_line(capsys) == line
    assert not (tmp_path / "ed").exists()


def test_non_empty_out_is_refused_without_overwrite(tmp_path, capsys):
    out = tmp_path / "ed"
    out.mkdir()
    (out / "notes.txt").write_text("someone's notes\n")
    assert run("tabletop", "--detector", "geometric", "--images", "1", "--out", str(out)) == 2
    assert error_line(capsys) == f"manipercept: error: --out: '{out}' is not empty; give --overwrite to replace " \
                                 "the results in it"
    assert (out / "notes.txt").read_text() == "someone's notes\n"


def test_out_that_is_a_file_is_refused(tmp_path, capsys):
    out = tmp_path / "file"
    out.write_text("a file\n")
    assert run("tabletop", "--detector", "geometric", "--images", "1", "--out", str(out)) == 2
    assert error_line(capsys) == f"manipercept: error: --out: '{out}' is a file; expected a folder"


def test_onnx_model_with_other_classes_is_refused(tmp_path, capsys, monkeypatch):
    from manipercept.detect import onnx_model

    class Model(onnx_model.OnnxDetector):
        def __init__(self, path: Path, classes_path: Path | None = None):
            self.names = ["car", "box"]

    monkeypatch.setattr(onnx_model, "OnnxDetector", Model)
    assert run("tabletop", "--detector", "onnx:m.onnx", "--images", "1", "--out", str(tmp_path / "ed")) == 2
    assert error_line(capsys) == ("manipercept: error: --detector: the classes of onnx:m.onnx (car, box) are not "
                                  "those of tabletop (box, cylinder, sphere, irregular)")
