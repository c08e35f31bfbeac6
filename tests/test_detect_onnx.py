"""The ONNX detector on small graphs of each YOLO layout whose outputs are known constants.

Boxes are placed at known letterboxed coordinates, mapped there from frame pixels by the
reference below (a frame of another aspect ratio than the square input), and must come back
as those frame pixels; NMS, the score threshold, class names and masks are checked against it.
"""

from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from manipercept.core.camera import CameraIntrinsics
from manipercept.core.config import ConfigRule
from manipercept.core.records import RGBDFrame
from manipercept.detect.onnx_model import OnnxDetector, OnnxDetectorConfig, letterbox
from manipercept.errors import InputError

INPUT = 640
NAMES = ["bolt", "nut", "washer"]
# A 320 x 160 frame fills a 640 x 640 input at scale 2 with 160 grey rows above and below.
FRAME_W, FRAME_H, SCALE, TOP = 320, 160, 2.0, 160


def to_input(box_frame):
    """Reference letterbox: frame x0, y0, x1, y1 -> input centre x, y, width, height."""
    x0, y0, x1, y1 = np.asarray(box_frame, dtype=np.float64) * SCALE + [0, TOP, 0, TOP]
    return [(x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0]


def head_rows(boxes, class_scores, objectness=None, coefficients=None, rows=24):
    """(rows, channels) float32 YOLO rows: box, [objectness], class scores, [coefficients];
    rows past the given boxes score 0."""
    parts = [np.array([to_input(box) for box in boxes])]
    if objectness is not None:
        parts.append(np.array(objectness, dtype=np.float64)[:, None])
    parts.append(np.array(class_scores, dtype=np.float64))
    if coefficients is not None:
        parts.append(np.array(coefficients, dtype=np.float64))
    given = np.hstack(parts)
    return np.vstack([given, np.zeros((rows - len(given), given.shape[1]))]).astype(np.float32)


def boxes_output(rows, style):
    """The head's output array: [1, N, channels] (v5) or [1, channels, N] (v8)."""
    return rows[None] if style == "v5" else np.ascontiguousarray(rows.T[None])


def write_model(path, outputs, input_shape=(1, 3, INPUT, INPUT), input_type=TensorProto.FLOAT, metadata=None):
    """An ONNX file whose outputs are the given constant arrays, whatever its input."""
    nodes = [helper.make_node("Constant", [], [name], value=numpy_helper.from_array(array, name))
             for name, array in outputs.items()]
    graph = helper.make_graph(
        nodes, "yolo", [helper.make_tensor_value_info("images", input_type, list(input_shape))],
        [helper.make_tensor_value_info(name, TensorProto.FLOAT, list(array.shape)) for name, array in outputs.items()])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    if metadata:
        helper.set_model_props(model, metadata)
    onnx.save(model, str(path))
    return path


def frame(color):
    return RGBDFrame(color, None, CameraIntrinsics.from_fov(color.shape[1], color.shape[0], 1.0), name="f000")


def image(width=FRAME_W, height=FRAME_H):
    return np.random.default_rng(0).integers(0, 256, (height, width, 3), dtype=np.uint8)


BOX_A = [40.0, 30.0, 120.0, 90.0]
BOX_B = [250.0, 100.0, 330.0, 170.0]  # past the frame's right and bottom edges


def scene_rows(objectness=None, coefficients=None):
    """A box, its duplicate (lower score), another class at the same place, a low score and
    a box crossing the frame's edge."""
    boxes = [BOX_A, np.add(BOX_A, [2, 1, 2, 1]), BOX_A, [200, 20, 260, 60], BOX_B]
    scores = [[0.9, 0.1, 0], [0.8, 0, 0], [0, 0.7, 0], [0, 0, 0.1], [0, 0, 0.6]]
    return head_rows(boxes, scores, objectness, coefficients)


@pytest.mark.parametrize("style", ["v5", "v8"])
def test_detection_heads_boxes_back_in_frame_pixels_after_nms_and_threshold(tmp_path, style):
    rows = scene_rows(objectness=[1.0] * 5 if style == "v5" else None)
    path = write_model(tmp_path / "m.onnx", {"output0": boxes_output(rows, style)},
                       metadata={"names": "{0: 'bolt', 1: 'nut', 2: 'washer'}"})
    detector = OnnxDetector(path)
    assert (detector.layout.style, detector.layout.num_classes, detector.layout.num_coefficients) == (style, 3, 0)
    detections = detector.detect(frame(image()))
    # The duplicate is suppressed; the other class at the same place is not; 0.1 is dropped.
    assert [(d.label, round(d.score, 5)) for d in detections] == [("bolt", 0.9), ("nut", 0.7), ("washer", 0.6)]
    clipped_b = [BOX_B[0], BOX_B[1], FRAME_W, FRAME_H]
    for detection, expected in zip(detections, [BOX_A, BOX_A, clipped_b]):
        np.testing.assert_allclose(detection.box, expected, atol=1e-4)
        assert detection.box.dtype == np.float64 and detection.mask is None


def reference_nms(boxes, scores, class_ids, iou_threshold):
    """Greedy NMS per class: indices kept, highest score first."""
    kept = []
    for i in np.argsort(-scores, kind="stable"):
        others = [j for j in kept if class_ids[j] == class_ids[i]]
        x0 = np.maximum(boxes[i, 0], boxes[others, 0])
        y0 = np.maximum(boxes[i, 1], boxes[others, 1])
        x1 = np.minimum(boxes[i, 2], boxes[others, 2])
        y1 = np.minimum(boxes[i, 3], boxes[others, 3])
        inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
        areas = np.prod(boxes[:, 2:] - boxes[:, :2], axis=1)
        if np.all(inter / (areas[i] + areas[others] - inter) <= iou_threshold):
            kept.append(i)
    return kept


def test_a_computed_head_with_random_weights_matches_a_numpy_reference(tmp_path):
    # A v8 head computed from the pixels: sigmoid(flat(image) @ W + b) scaled per channel to
    # boxes inside a 32 x 32 input and scores in [0, 1], as [1, 7, 24]. The reference runs the
    # same algebra on the letterboxed frame, then decodes, suppresses and un-letterboxes.
    rng = np.random.default_rng(3)
    side, rows, channels = 32, 24, 7
    weights = rng.normal(0, 0.05, (3 * side * side, rows * channels)).astype(np.float32)
    bias = rng.normal(0, 1, rows * channels).astype(np.float32)
    per_channel = np.tile(np.array([32, 32, 32, 32, 1, 1, 1], np.float32), rows)
    inits = [numpy_helper.from_array(a, n) for a, n in [(weights, "W"), (bias, "b"), (per_channel, "s"),
                                                        (np.array([1, rows, channels], np.int64), "shape")]]
    nodes = [helper.make_node("Flatten", ["images"], ["flat"]), helper.make_node("MatMul", ["flat", "W"], ["mm"]),
             helper.make_node("Add", ["mm", "b"], ["pre"]), helper.make_node("Sigmoid", ["pre"], ["unit"]),
             helper.make_node("Mul", ["unit", "s"], ["scaled"]),
             helper.make_node("Reshape", ["scaled", "shape"], ["by_row"]),
             helper.make_node("Transpose", ["by_row"], ["output0"], perm=[0, 2, 1])]
    graph = helper.make_graph(nodes, "computed", [helper.make_tensor_value_info("images", TensorProto.FLOAT,
                                                                                [1, 3, side, side])],
                              [helper.make_tensor_value_info("output0", TensorProto.FLOAT, [1, channels, rows])], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.save(model, str(tmp_path / "m.onnx"))
    color = image(48, 24)  # scale 2/3 into 32 x 32: 32 x 16 with 8 grey rows above and below

    config = OnnxDetectorConfig(score_threshold=0.5, iou_threshold=0.3)
    detections = OnnxDetector(tmp_path / "m.onnx", config).detect_image(color, "frame")

    tensor, _ = letterbox(color, (side, side))
    assert np.all(tensor[0, :, :8] == GREY) and np.all(tensor[0, :, 24:] == GREY)
    unit = 1 / (1 + np.exp(-(tensor.reshape(1, -1).astype(np.float64) @ weights + bias)))
    head = (unit * per_channel).reshape(rows, channels)
    scores, class_ids = head[:, 4:].max(axis=1), head[:, 4:].argmax(axis=1)
    above = np.flatnonzero(scores > config.score_threshold)
    corners = np.column_stack([head[:, :2] - head[:, 2:4] / 2, head[:, :2] + head[:, 2:4] / 2])[above]
    kept = above[reference_nms(corners, scores[above], class_ids[above], config.iou_threshold)]
    expected = np.column_stack([head[kept, :2] - head[kept, 2:4] / 2, head[kept, :2] + head[kept, 2:4] / 2])
    expected = ((expected - [0, 8, 0, 8]) * 1.5).clip(0, [48, 24, 48, 24])
    assert 3 <= len(kept) < len(above)  # something is suppressed, something kept
    assert [d.label for d in detections] == [f"class{c}" for c in class_ids[kept]]
    np.testing.assert_allclose([d.score for d in detections], scores[kept], atol=1e-5)
    np.testing.assert_allclose([d.box for d in detections], expected, atol=1e-3)


def test_v5_score_is_objectness_times_class_score(tmp_path):
    rows = head_rows([BOX_A, BOX_B], [[0.9, 0, 0], [0, 0.2, 0]], objectness=[0.5, 0.9])
    detections = OnnxDetector(write_model(tmp_path / "m.onnx", {"output0": rows[None]})).detect(frame(image()))
    assert [(d.label, round(d.score, 5)) for d in detections] == [("class0", 0.45)]  # 0.18 < 0.25


def test_rows_with_broken_boxes_are_dropped_whatever_their_score(tmp_path):
    rows = head_rows([BOX_A, BOX_B], [[0.9, 0, 0], [0, 0.8, 0]])
    rows[2] = [np.nan, 300, 20, 20, 0.95, 0, 0]
    rows[3] = [200, 300, -20, 20, 0.95, 0, 0]
    rows[4] = [200, 300, 20, 0, 0.95, 0, 0]
    detections = OnnxDetector(write_model(tmp_path / "m.onnx", {"output0": boxes_output(rows, "v8")})).detect(
        frame(image()))
    assert [round(d.score, 5) for d in detections] == [0.9, 0.8]


def test_thresholds_and_max_detections_are_config(tmp_path):
    path = write_model(tmp_path / "m.onnx", {"output0": boxes_output(scene_rows(), "v8")})
    loose = OnnxDetector(path, OnnxDetectorConfig(score_threshold=0.05, iou_threshold=0.99)).detect(frame(image()))
    assert sorted(round(d.score, 5) for d in loose) == [0.1, 0.6, 0.7, 0.8, 0.9]
    top_two = OnnxDetector(path, OnnxDetectorConfig(max_detections=2)).detect(frame(image()))
    assert [round(d.score, 5) for d in top_two] == [0.9, 0.7]


def test_portrait_frame_is_padded_left_and_right(tmp_path):
    # A 160 x 320 frame: scale 2, 160 grey columns left and right.
    box = [20.0, 40.0, 100.0, 300.0]
    centre_x, centre_y = (box[0] + box[2]) + 160, box[1] + box[3]
    rows = np.zeros((24, 7), dtype=np.float32)
    rows[0] = [centre_x, centre_y, 2 * (box[2] - box[0]), 2 * (box[3] - box[1]), 0.9, 0, 0]
    detections = OnnxDetector(write_model(tmp_path / "m.onnx", {"output0": boxes_output(rows, "v8")})).detect(
        frame(image(160, 320)))
    np.testing.assert_allclose(detections[0].box, box, atol=1e-4)


def region_mask(region_input, box_frame, frame_size=(FRAME_W, FRAME_H)):
    """Reference mask: pixels whose centres lie in a region given in input pixels (mapped back
    through the letterbox) and in the box."""
    x0, y0, x1, y1 = (np.asarray(region_input, dtype=np.float64) - [0, TOP, 0, TOP]) / SCALE
    columns, rows = np.arange(frame_size[0]) + 0.5, np.arange(frame_size[1]) + 0.5
    in_region = ((rows >= y0) & (rows < y1))[:, None] & ((columns >= x0) & (columns < x1))[None]
    bx0, by0, bx1, by1 = box_frame
    in_box = ((rows >= by0) & (rows < by1))[:, None] & ((columns >= bx0) & (columns < bx1))[None]
    return in_region & in_box


@pytest.mark.filterwarnings("error")  # logits of +-100 overflow a naive float32 sigmoid
@pytest.mark.parametrize("style", ["v5", "v8"])
def test_segmentation_masks_from_prototypes_cropped_to_boxes(tmp_path, style):
    # Prototypes at a quarter of the input; prototype 0 is +100 on a region that reaches past
    # box A (the crop must cut it), prototype 1 on a region inside box B, -100 elsewhere.
    protos = np.full((1, 2, INPUT // 4, INPUT // 4), -100.0, dtype=np.float32)
    region_a = [16 * 4, 60 * 4, 40 * 4, 80 * 4]  # input pixels x0, y0, x1, y1 (proto cells x 4)
    region_b = [130 * 4, 95 * 4, 150 * 4, 110 * 4]
    protos[0, 0, 60:80, 16:40] = 100.0
    protos[0, 1, 95:110, 130:150] = 100.0
    rows = head_rows([BOX_A, BOX_B], [[0.9, 0, 0], [0, 0.8, 0]], [1.0, 1.0] if style == "v5" else None,
                     coefficients=[[1.0, 0.0], [0.0, 1.0]])
    path = write_model(tmp_path / "m.onnx", {"output0": boxes_output(rows, style), "output1": protos})
    detector = OnnxDetector(path)
    assert (detector.layout.num_classes, detector.layout.num_coefficients) == (3, 2)
    detections = detector.detect(frame(image()))
    assert [d.label for d in detections] == ["class0", "class1"]
    for detection, region, box in zip(detections, [region_a, region_b], [BOX_A, [BOX_B[0], BOX_B[1], 320, 160]]):
        expected = region_mask(region, box)
        assert detection.mask is not None and detection.mask.shape == (FRAME_H, FRAME_W)
        assert detection.mask.dtype == bool and expected.sum() > 1000
        # Bilinear upsampling (half-pixel centres) puts the 0.5 crossing exactly on the edge
        # between a +100 and a -100 cell: the mask is the reference, pixel for pixel.
        np.testing.assert_array_equal(detection.mask, expected)
    # Region A reaches left of box A: the crop cuts it at the box's left edge.
    assert region_a[0] / SCALE < BOX_A[0] and detections[0].mask[:, :int(BOX_A[0])].sum() == 0


GREY = np.float32(114 / 255)


def test_letterbox_keeps_aspect_pads_grey_and_rounds_like_ultralytics():
    color = image(640, 320)  # scale 1: the content is the image itself
    tensor, placement = letterbox(color, (INPUT, INPUT))
    assert tensor.shape == (1, 3, INPUT, INPUT) and tensor.dtype == np.float32
    assert (placement.scale, placement.left, placement.top) == (1.0, 0, 160)
    np.testing.assert_allclose(tensor[0, :, 160:480].transpose(1, 2, 0), color / 255.0, atol=1e-6)  # RGB kept
    assert np.all(tensor[0, :, :160] == GREY) and np.all(tensor[0, :, 480:] == GREY)
    # 159.5 columns of padding each side: 159 before, 160 after.
    portrait = image(321, 640)
    tensor, odd = letterbox(portrait, (INPUT, INPUT))
    assert (odd.scale, odd.left, odd.top) == (1.0, 159, 0)
    np.testing.assert_allclose(tensor[0, :, :, 159:480].transpose(1, 2, 0), portrait / 255.0, atol=1e-6)
    assert np.all(tensor[0, :, :, :159] == GREY) and np.all(tensor[0, :, :, 480:] == GREY)


def test_class_names_from_a_file_replace_metadata(tmp_path):
    path = write_model(tmp_path / "m.onnx", {"output0": boxes_output(scene_rows(), "v8")},
                       metadata={"names": "{0: 'a', 1: 'b', 2: 'c'}"})
    (tmp_path / "classes.txt").write_text("bolt\nnut\n\nwasher\n")
    detector = OnnxDetector(path, classes_path=tmp_path / "classes.txt")
    assert detector.names == NAMES
    assert [d.label for d in detector.detect(frame(image()))] == ["bolt", "nut", "washer"]


def test_layout_can_be_forced_where_shapes_mislead(tmp_path):
    # Four v5 rows of 8 channels: the shorter axis is the rows, so "auto" reads it as v8.
    rows = head_rows([BOX_A], [[0.0, 0.9, 0.0]], objectness=[1.0], rows=4)
    path = write_model(tmp_path / "m.onnx", {"output0": rows[None]})
    with pytest.raises(InputError, match=r"cannot read output \[1, 4, 8\] as v8 .* leave no class scores"):
        OnnxDetector(path)
    detections = OnnxDetector(path, OnnxDetectorConfig(layout="v5")).detect(frame(image()))
    assert [d.label for d in detections] == ["class1"]
    np.testing.assert_allclose(detections[0].box, BOX_A, atol=1e-4)


def test_dynamic_input_is_fed_at_input_size(tmp_path):
    path = write_model(tmp_path / "m.onnx", {"output0": boxes_output(scene_rows(), "v8")},
                       input_shape=(1, 3, "height", "width"))
    assert OnnxDetector(path, OnnxDetectorConfig(input_size=320)).input_hw == (320, 320)
    with pytest.raises(ConfigRule, match="input_size must be a multiple of 32, got 300"):
        OnnxDetectorConfig(input_size=300)


# Bad input: one InputError naming the file (the CLI prints it on one line and exits 2).

def test_a_file_that_is_not_onnx(tmp_path):
    path = tmp_path / "model.onnx"
    path.write_text("not a model\n")
    with pytest.raises(InputError) as error:
        OnnxDetector(path)
    assert error.value.source == str(path)
    assert error.value.problem == "not an ONNX model onnxruntime can load (Protobuf parsing failed)"
    with pytest.raises(InputError) as missing:
        OnnxDetector(tmp_path / "absent.onnx")
    assert (missing.value.source, missing.value.problem) == (str(tmp_path / "absent.onnx"), "file is missing")


@pytest.mark.parametrize(("outputs", "problem"), [
    ({"output0": np.zeros((1, 84), np.float32)}, "cannot read outputs [1, 84]: expected a YOLO head"),
    ({"a": np.zeros((1, 7, 20), np.float32), "b": np.zeros((1, 7, 20), np.float32)},
     "cannot read outputs [1, 7, 20], [1, 7, 20]: expected"),
    ({"output0": np.zeros((1, 4, 20), np.float32)}, "cannot read output [1, 4, 20] as v8 (4+C channels): "
                                                     "4 channels leave no class scores"),
    ({"output0": np.zeros((1, 37, 40), np.float32), "output1": np.zeros((1, 34, 8, 8), np.float32)},
     "cannot read output [1, 37, 40] as v8 (4+C+K channels, K = 34 prototypes): 37 channels leave no class"),
])
def test_an_output_layout_it_cannot_read(tmp_path, outputs, problem):
    path = write_model(tmp_path / "m.onnx", outputs)
    with pytest.raises(InputError) as error:
        OnnxDetector(path)
    assert error.value.source == str(path) and error.value.problem.startswith(problem)


def test_a_model_that_fails_on_its_input_says_so_on_one_line(tmp_path, capfd):
    graph = helper.make_graph(
        [helper.make_node("Reshape", ["images", "shape"], ["output0"])], "broken",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, "height", "width"])],
        [helper.make_tensor_value_info("output0", TensorProto.FLOAT, None)],
        [numpy_helper.from_array(np.array([1, 7, 5], np.int64), "shape")])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.save(model, str(tmp_path / "m.onnx"))
    with pytest.raises(InputError) as error:
        OnnxDetector(tmp_path / "m.onnx")
    assert error.value.source == str(tmp_path / "m.onnx")
    assert error.value.problem.startswith("cannot run on a 640x640 input (Non-zero status code returned while "
                                          "running Reshape node")
    assert "\n" not in error.value.problem and capfd.readouterr().err == ""  # onnxruntime's log is silenced


@pytest.mark.parametrize(("input_type", "input_shape", "found"), [
    (TensorProto.UINT8, (1, 3, INPUT, INPUT), "images tensor(uint8) [1, 3, 640, 640]"),
    (TensorProto.FLOAT, (1, 1, INPUT, INPUT), "images tensor(float) [1, 1, 640, 640]"),
    (TensorProto.FLOAT, (8, 3, INPUT, INPUT), "images tensor(float) [8, 3, 640, 640]"),
    (TensorProto.FLOAT, (3, INPUT, INPUT), "images tensor(float) [3, 640, 640]"),
])
def test_an_input_that_is_not_one_float_image(tmp_path, input_type, input_shape, found):
    path = write_model(tmp_path / "m.onnx", {"output0": boxes_output(scene_rows(), "v8")}, input_shape=input_shape,
                       input_type=input_type)
    with pytest.raises(InputError) as error:
        OnnxDetector(path)
    assert error.value.source == str(path)
    assert error.value.problem == f"expected one float32 image input [1, 3, H, W], the model has {found}"


def test_a_class_file_that_does_not_match_the_model(tmp_path):
    path = write_model(tmp_path / "m.onnx", {"output0": boxes_output(scene_rows(), "v8")})
    classes = tmp_path / "classes.txt"
    classes.write_text("bolt\nnut\n")
    with pytest.raises(InputError) as error:
        OnnxDetector(path, classes_path=classes)
    assert error.value.source == str(classes)
    assert error.value.problem == "lists 2 class names, the model m.onnx has 3 classes (output [1, 7, 24] read as v8)"
    classes.write_bytes(b"\xff\xfe\x00bolt")
    with pytest.raises(InputError, match="not a class list"):
        OnnxDetector(path, classes_path=classes)


@pytest.mark.parametrize(("names", "problem"), [
    ("{0: 'bolt', 1: 'nut'}", "has 2 class names in its metadata, the model m.onnx has 3 classes (output [1, 7, 24] "
                              "read as v8)"),
    ("__import__('os').getcwd()", "metadata 'names' is not a list of class names nor {index: name}"),
    ("{1: 'bolt', 2: 'nut', 3: 'washer'}", "metadata 'names' is not a list of class names"),
])
def test_metadata_names_that_do_not_match_the_model(tmp_path, names, problem):
    path = write_model(tmp_path / "m.onnx", {"output0": boxes_output(scene_rows(), "v8")}, metadata={"names": names})
    with pytest.raises(InputError) as error:
        OnnxDetector(path)
    assert error.value.source == str(path) and error.value.problem.startswith(problem)


@pytest.mark.parametrize(("color", "what"), [
    (np.zeros((160, 320), np.uint8), "uint8 (160, 320)"),
    (np.zeros((160, 320, 3), np.uint16), "uint16 (160, 320, 3)"),
    (np.zeros((160, 320, 4), np.uint8), "uint8 (160, 320, 4)"),
])
def test_an_image_of_the_wrong_type(tmp_path, color, what):
    detector = OnnxDetector(write_model(tmp_path / "m.onnx", {"output0": boxes_output(scene_rows(), "v8")}))
    with pytest.raises(InputError) as error:
        detector.detect_image(color, Path("shot.png"))
    assert (error.value.source, error.value.problem) == (
        "shot.png", f"image is {what}; the ONNX detector needs (H, W, 3) uint8 RGB")
