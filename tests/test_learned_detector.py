"""The built-in learned detector (``detect/learned.py``): the shipped model finds the objects of
a rendered tabletop scene with masks inside their boxes, an RGB-D model is fed the depth input
(and refuses a frame without depth), bad model files are one-line errors, and ``train-detector``
trains and exports a model that the detector runs (skipped without torch)."""


import numpy as np
import pytest

from manipercept.cli import main
from manipercept.core.records import RGBDFrame
from manipercept.detect.choice import make_detector
from manipercept.detect.learned import BUILTIN_MODEL, DEPTH_GAIN, LearnedDetector, depth_input
from manipercept.detect.onnx_model import Letterbox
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


def test_the_depth_input_is_the_relief_about_the_median_placed_as_the_letterbox():
    depth = np.full((4, 8), 1.0, dtype=np.float32)
    depth[0, 0], depth[1, 2], depth[2, 4] = 0.9, 0.0, np.nan  # a near point, two missing readings
    depth[3, 6] = 5.0  # far beyond the clip
    out = depth_input(depth, Letterbox(1.0, 0, 2), (8, 8))  # 2 rows of padding above and below
    assert out.shape == (8, 8) and out.dtype == np.float32
    assert np.all(out[:2] == 0) and np.all(out[6:] == 0)  # padding
    assert out[2, 0] == pytest.approx(-0.1 * DEPTH_GAIN) and out[5, 6] == 1.0
    assert out[3, 2] == 0 and out[4, 4] == 0  # no reading
    assert np.count_nonzero(out) == 2  # the rest lies at the median
    halved = depth_input(np.repeat(np.repeat(depth, 2, 0), 2, 1), Letterbox(0.5, 0, 2), (8, 8))
    assert np.array_equal(halved, out)  # scaled by nearest neighbour: readings are never blended


def _rgbd_model(path):
    """A train-detector-shaped RGB-D model of one class: its heatmap is the depth input averaged
    over each 8 x 8 cell, every box 8 x 8 about its cell's centre, every mask its whole box."""
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper, numpy_helper

    constants = {"boxes": np.full((1, 4, 2, 2), 4.0, np.float32), "coefficients": np.ones((1, 1, 2, 2), np.float32),
                 "prototypes": np.full((1, 1, 4, 4), 5.0, np.float32)}
    nodes = [helper.make_node("AveragePool", ["depth"], ["peaks"], kernel_shape=[8, 8], strides=[8, 8]),
             *(helper.make_node("Constant", [], [name], value=numpy_helper.from_array(value, name))
               for name, value in constants.items())]
    graph = helper.make_graph(
        nodes, "g", [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, 16, 16]),
                     helper.make_tensor_value_info("depth", TensorProto.FLOAT, [1, 1, 16, 16])],
        [helper.make_tensor_value_info(name, TensorProto.FLOAT, shape) for name, shape in
         (("peaks", [1, 1, 2, 2]), ("boxes", [1, 4, 2, 2]), ("coefficients", [1, 1, 2, 2]),
          ("prototypes", [1, 1, 4, 4]))])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    for key, value in (("names", "['cube']"), ("inputs", "image,depth"), ("recipe", "{}")):
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.save(model, str(path))
    return path


def test_an_rgbd_model_is_fed_the_depth_and_refuses_a_frame_without_it(tmp_path):
    detector = LearnedDetector(_rgbd_model(tmp_path / "rgbd.onnx"))
    assert detector.wants_depth and detector.names == ["cube"]
    color = np.zeros((32, 32, 3), dtype=np.uint8)
    depth = np.full((32, 32), 1.0, dtype=np.float32)
    depth[16:, 16:] = 1.2  # the lower right quarter stands out: one cell's heatmap peaks
    (found,) = detector.detect(RGBDFrame(color, depth, None, name="f"))  # type: ignore[arg-type]
    assert found.score == pytest.approx(min(0.2 * DEPTH_GAIN, 1.0))
    assert np.allclose(found.box, [16, 16, 32, 32])  # the cell's box, in frame pixels (input halved)
    assert found.mask is not None and found.mask[16:, 16:].all() and not found.mask[:16].any()
    with pytest.raises(InputError, match="takes colour and depth"):
        detector.detect(RGBDFrame(color, None, None, name="f"))  # type: ignore[arg-type]
    with pytest.raises(InputError, match="depth is 16x16"):
        detector.detect_image(color, "f", depth[:16, :16])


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
    assert detector.recipe["epochs"] == 1 and detector.recipe["train_images"] == 2 and detector.wants_depth
    assert detector.session.get_modelmeta().custom_metadata_map["inputs"] == "image,depth"
    sample = render_sample("tabletop", 5, 0, DatasetConfig(width=320, height=240))
    for detection in detector.detect_image(sample.color, "image", sample.depth):
        assert detection.label in CLASSES["tabletop"] and 0 <= detection.score <= 1
    rgb = tmp_path / "rgb.onnx"  # a colour-only model runs without depth
    assert main(["train-detector", "--data", str(data), "--out", str(rgb), "--epochs", "1", "--batch", "2",
                 "--inputs", "rgb"]) == 0
    colour_only = LearnedDetector(rgb)
    assert not colour_only.wants_depth and colour_only.recipe["inputs"] == "rgb"
    assert isinstance(colour_only.detect_image(sample.color, "image"), list)


def test_train_detector_without_a_coco_set_is_one_line(tmp_path, capsys):
    pytest.importorskip("torch")
    assert main(["train-detector", "--data", str(tmp_path), "--out", str(tmp_path / "m.onnx")]) == 2
    assert "expected a COCO set" in capsys.readouterr().err
