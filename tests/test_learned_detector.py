"""The built-in learned detector (``detect/learned.py``): the shipped model finds the objects of
a rendered tabletop scene with masks inside their boxes, bad model files are one-line errors,
and ``train-detector`` trains and exports a model that the detector runs (skipped without torch)."""


import numpy as np
import pytest

from manipercept.cli import main
from manipercept.core.records import RGBDFrame
from manipercept.detect.choice import make_detector
from manipercept.detect.learned import BUILTIN_MODEL, LearnedDetector
from manipercept.errors import InputError
from manipercept.eval.matching import box_iou
from manipercept.sim.dataset import CLASSES, DatasetConfig, find_objects, render_sample


@pytest.mark.slow
def test_the_shipped_model_finds_the_objects_of_an_unseen_tabletop_scene():
    detector = make_detector("learned")
    assert isinstance(detector, LearnedDetector) and detector.path == BUILTIN_MODEL
    assert sorted(detector.names) == sorted(CLASSES["tabletop"])
    assert BUILTIN_MODEL.stat().st_size <= 20e6
    config = DatasetConfig()
    found = 0
    truths = 0
    for index in range(2):  # seeds from 1000 are never used in training
        sample = render_sample("tabletop", 1000, index, config)
        truth = [item for item in find_objects(sample, CLASSES["tabletop"], 400)]  # clearly visible ones
        detections = detector.detect(RGBDFrame(sample.color, sample.depth, sample.intrinsics, name="f"))
        for item in truth:
            ious = [box_iou(np.array(item.box, dtype=float), d.box) for d in detections]
            found += bool(ious) and max(ious) >= 0.5
        truths += len(truth)
        for d in detections:
            assert d.mask is not None and d.mask.shape == sample.depth.shape
            rows, cols = np.nonzero(d.mask)
            if len(rows):
                assert cols.min() >= np.floor(d.box[0]) and cols.max() < np.ceil(d.box[2])
                assert rows.min() >= np.floor(d.box[1]) and rows.max() < np.ceil(d.box[3])
    assert truths >= 4 and found >= truths - 1


def test_a_model_file_that_is_not_onnx_is_one_line_exit_2(tmp_path, capsys):
    path = tmp_path / "model.onnx"
    path.write_bytes(b"\x00not a model\n")
    with pytest.raises(InputError) as error:
        LearnedDetector(path)
    assert error.value.problem.startswith("not an ONNX model onnxruntime can load")
    code = main(["eval-detector", "tabletop", "--model", str(path), "--images", "1", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and str(path) in err


def test_an_onnx_model_of_another_kind_is_refused(tmp_path):
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper

    graph = helper.make_graph([helper.make_node("Identity", ["images"], ["output0"])], "g",
                              [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, 32, 32])],
                              [helper.make_tensor_value_info("output0", TensorProto.FLOAT, [1, 3, 32, 32])])
    path = tmp_path / "other.onnx"
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), str(path))
    with pytest.raises(InputError, match="not a train-detector model"):
        make_detector(f"learned:{path}")


@pytest.mark.slow
def test_train_detector_trains_a_step_and_exports_a_model_the_detector_runs(tmp_path):
    pytest.importorskip("torch")
    pytest.importorskip("torchvision")
    data, model = tmp_path / "data", tmp_path / "m.onnx"
    assert main(["dataset", "export", "tabletop", "--images", "2", "--format", "coco", "--out", str(data),
                 "--size", "320x240"]) == 0
    assert main(["train-detector", "--data", str(data), "--out", str(model), "--epochs", "1", "--batch", "2"]) == 0
    detector = LearnedDetector(model)
    assert detector.names == list(CLASSES["tabletop"])
    assert detector.recipe["epochs"] == 1 and detector.recipe["train_images"] == 2
    color = render_sample("tabletop", 5, 0, DatasetConfig(width=320, height=240)).color
    for detection in detector.detect_image(color, "image"):
        assert detection.label in CLASSES["tabletop"] and 0 <= detection.score <= 1


def test_train_detector_without_a_coco_set_is_one_line(tmp_path, capsys):
    pytest.importorskip("torch")
    assert main(["train-detector", "--data", str(tmp_path), "--out", str(tmp_path / "m.onnx")]) == 2
    assert "expected a COCO set" in capsys.readouterr().err
