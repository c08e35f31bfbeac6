"""The user's own detector: a YOLO model exported to ONNX, run with onnxruntime.

Reads the common export layouts, told apart by the shapes of the outputs:

- detection, v5 style: one output ``[1, N, 5 + C]``: box centre x, y, width, height in
  input pixels, objectness, C class scores (a box's score is objectness x class score);
- detection, v8 / v11 style: one output ``[1, 4 + C, N]``: box, C class scores, no objectness;
- segmentation: either of them with K mask coefficients after the class scores, and a second
  output ``[1, K, Hm, Wm]`` of prototypes; a mask is sigmoid(coefficients @ prototypes),
  upsampled to the model's input, cut out of the letterbox, resized to the frame and cropped
  to its box (one bilinear warp of the box's pixels), kept where > 0.5.

The channel axis is the shorter one (a model predicts more boxes than it has channels), or
the one ``layout`` forces. Frames are letterboxed as Ultralytics does it: scaled to fit the
input with their aspect kept, centred, padded with grey 114; fed as RGB float32 / 255, NCHW.
Boxes are mapped back to frame pixels and suppressed class by class (OpenCV's NMS).
Class names come from a classes file (one a line), else the model's metadata ``names``
(Ultralytics writes a dict literal, ``{0: 'person', 1: 'bicycle'}``), else ``class0``...
"""

from __future__ import annotations

import ast
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

import cv2
import numpy as np
import onnxruntime as ort
from onnxruntime.capi import onnxruntime_pybind11_state as ort_errors
from scipy.special import expit

from manipercept.core.config import ConfigRule, Range
from manipercept.core.files import read_text
from manipercept.core.records import Detection, RGBDFrame
from manipercept.errors import InputError

HeadLayout = Literal["auto", "v5", "v8"]

LETTERBOX_GREY = 114
MASK_THRESHOLD = 0.5
_ORT_ERRORS = (ort_errors.Fail, ort_errors.InvalidArgument, ort_errors.InvalidProtobuf, ort_errors.InvalidGraph,
               ort_errors.NoSuchFile, ort_errors.NoModel, ort_errors.NotImplemented, ort_errors.RuntimeException)
# onnxruntime prefixes its messages with "[ONNXRuntimeError] : 7 : INVALID_PROTOBUF : Load model from X failed:".
_ORT_PREFIX = re.compile(r"^\[ONNXRuntimeError\][^:]*:[^:]*:[^:]*:\s*(Load model from .*? failed:)?\s*")


@dataclass(frozen=True)
class OnnxDetectorConfig:
    """Attributes:
    score_threshold: boxes scoring at or below this are dropped (v5: objectness x class score).
    iou_threshold: of two boxes of one class overlapping more than this (intersection over
        union), the lower-scoring one is suppressed.
    max_detections: at most this many boxes per frame, the highest-scoring ones.
    layout: the output layout; ``auto`` reads it from the output shapes (the channel axis is
        the shorter one), ``v5`` forces ``[1, N, 5 + C]``, ``v8`` forces ``[1, 4 + C, N]``.
    input_size: side of the square input fed to a model whose input size is not fixed
        (exported with dynamic axes); a multiple of 32, the stride of YOLO models.
    """

    score_threshold: Annotated[float, Range(0.0, 1.0)] = 0.25
    iou_threshold: Annotated[float, Range(0.0, 1.0)] = 0.45
    max_detections: Annotated[int, Range(1, 10000)] = 300
    layout: HeadLayout = "auto"
    input_size: Annotated[int, Range(32, 8192)] = 640

    def __post_init__(self) -> None:
        if self.input_size % 32:
            raise ConfigRule(("input_size",), f"input_size must be a multiple of 32, got {self.input_size}")


@dataclass(frozen=True)
class OutputLayout:
    """How a model's outputs read.

    Attributes:
        style: ``v5`` (rows of box, objectness, classes) or ``v8`` (columns of box, classes).
        num_classes: C, the class scores per box.
        num_coefficients: K, the mask coefficients per box (0: a detection model).
        boxes_output: index of the ``[1, N, 5 + C + K]`` or ``[1, 4 + C + K, N]`` output.
        boxes_shape: its shape.
        protos_output: index of the ``[1, K, Hm, Wm]`` prototypes, None for detection.
    """

    style: Literal["v5", "v8"]
    num_classes: int
    num_coefficients: int
    boxes_output: int
    boxes_shape: tuple[int, ...]
    protos_output: int | None

    def describe(self) -> str:
        """How the class count was read, for errors: ``output [1, 84, 8400] read as v8``."""
        return f"output {_shapes_text([self.boxes_shape])} read as {self.style}"

    def rows(self, outputs: list[np.ndarray]) -> np.ndarray:
        """(N, channels) float32 rows, one per predicted box."""
        boxes = outputs[self.boxes_output][0]
        return boxes.T if self.style == "v8" else boxes


@dataclass(frozen=True)
class Letterbox:
    """Where a frame lies in the model's input: input = frame * scale + (left, top).

    Attributes:
        scale: input pixels per frame pixel.
        left, top: padding before the scaled frame (input pixels).
    """

    scale: float
    left: int
    top: int

    def boxes_to_frame(self, boxes_input: np.ndarray, frame_size: tuple[int, int]) -> np.ndarray:
        """(n, 4) x0, y0, x1, y1 in input pixels -> float64 frame pixels, clipped to (W, H)."""
        offset = np.array([self.left, self.top, self.left, self.top], dtype=np.float64)
        boxes = (boxes_input.astype(np.float64) - offset) / self.scale
        boxes[:, [0, 2]] = boxes[:, [0, 2]].clip(0, frame_size[0])
        boxes[:, [1, 3]] = boxes[:, [1, 3]].clip(0, frame_size[1])
        return boxes


def letterbox(color: np.ndarray, input_hw: tuple[int, int]) -> tuple[np.ndarray, Letterbox]:
    """The (1, 3, h, w) float32 input of an (H, W, 3) uint8 RGB frame, and where it lies in it.

    The frame is scaled to fit (aspect kept), centred and padded with grey 114, as
    Ultralytics' ``LetterBox`` (the padding split with its rounding: ``round(d -+ 0.1)``).
    """
    in_h, in_w = input_hw
    height, width = color.shape[:2]
    scale = min(in_h / height, in_w / width)
    new_w, new_h = round(width * scale), round(height * scale)
    pad_w, pad_h = (in_w - new_w) / 2, (in_h - new_h) / 2
    left, top = round(pad_w - 0.1), round(pad_h - 0.1)
    resized = color if (new_w, new_h) == (width, height) else cv2.resize(color, (new_w, new_h),
                                                                        interpolation=cv2.INTER_LINEAR)
    padded = cv2.copyMakeBorder(resized, top, in_h - new_h - top, left, in_w - new_w - left,
                                cv2.BORDER_CONSTANT, value=(LETTERBOX_GREY,) * 3)
    tensor = np.ascontiguousarray(padded.transpose(2, 0, 1)[None], dtype=np.float32) / 255.0
    return tensor, Letterbox(scale, left, top)


class OnnxDetector:
    """Detections of a YOLO detection or segmentation model exported to ONNX.

    The model is opened and run once on a grey image when the detector is made, so a file
    it cannot use fails here, naming the file, not on the first frame.

    Args:
        path: the ``.onnx`` file.
        config: thresholds, layout, input size of dynamic models.
        classes_path: a text file of class names, one a line (blank lines skipped), in the
            model's class order; it replaces the names in the model's metadata.

    Raises:
        InputError: the file is missing or not an ONNX model; its input is not one float
            image; its outputs are not a layout above; the class names (file or metadata)
            do not match the model's number of classes.
    """

    def __init__(self, path: str | Path, config: OnnxDetectorConfig = OnnxDetectorConfig(),
                 classes_path: str | Path | None = None) -> None:
        self.path = Path(path)
        self.config = config
        self.session = open_session(self.path)
        self.input_name, self.input_hw = _model_input(self.session, self.path, config.input_size)
        grey = np.full((1, 3, *self.input_hw), LETTERBOX_GREY / 255.0, dtype=np.float32)
        self.layout = _output_layout(self.path, [output.shape for output in self._run(grey)], config.layout)
        self.names = _class_names(self.session, self.path, classes_path, self.layout)

    def detect(self, frame: RGBDFrame) -> list[Detection]:
        return self.detect_image(frame.color, frame.name or "frame")

    def detect_image(self, color: np.ndarray, source: str | Path) -> list[Detection]:
        """Detections in an (H, W, 3) uint8 RGB image, highest score first.

        Args:
            color: the image.
            source: names the image in errors (its file or frame).

        Raises:
            InputError: naming ``source``, when ``color`` is not an (H, W, 3) uint8 image.
        """
        if not (isinstance(color, np.ndarray) and color.dtype == np.uint8 and color.ndim == 3
                and color.shape[2] == 3 and color.size):
            what = f"{color.dtype} {color.shape}" if isinstance(color, np.ndarray) else type(color).__name__
            raise InputError(source, f"image is {what}; the ONNX detector needs (H, W, 3) uint8 RGB")
        frame_size = (color.shape[1], color.shape[0])
        tensor, placement = letterbox(color, self.input_hw)
        outputs = self._run(tensor)
        rows = self.layout.rows(outputs)
        corners, scores, class_ids, coefficients = self._decode(rows)
        keep = self._suppress(corners, scores, class_ids)
        boxes = placement.boxes_to_frame(corners[keep], frame_size)
        masks: list[np.ndarray | None] = [None] * len(keep)
        if self.layout.protos_output is not None:
            protos = outputs[self.layout.protos_output][0]
            masks = list(instance_masks(coefficients[keep], protos, boxes, placement, self.input_hw, frame_size))
        return [Detection(box, self.names[class_ids[i]], float(scores[i]), mask)
                for i, box, mask in zip(keep, boxes, masks)]

    def _decode(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Boxes (n, 4) x0, y0, x1, y1 in input pixels, scores, class ids and mask coefficients
        of the rows scoring above the threshold whose boxes are finite with positive sides."""
        num_classes = self.layout.num_classes
        first_class = 4 if self.layout.style == "v8" else 5
        class_scores = rows[:, first_class:first_class + num_classes]
        if self.layout.style == "v5":
            class_scores = class_scores * rows[:, 4:5]
        class_ids = class_scores.argmax(axis=1)
        scores = np.take_along_axis(class_scores, class_ids[:, None], axis=1)[:, 0]
        # A box that is not finite or has no size is a broken row, whatever its score.
        boxes_valid = np.isfinite(rows[:, :4]).all(axis=1) & (rows[:, 2:4] > 0).all(axis=1)
        above = (scores > self.config.score_threshold) & boxes_valid
        centres, sizes = rows[above, :2], rows[above, 2:4]
        corners = np.column_stack([centres - sizes / 2, centres + sizes / 2])
        return (corners, scores[above].astype(np.float32), class_ids[above].astype(np.int32),
                rows[above, first_class + num_classes:])

    def _suppress(self, corners: np.ndarray, scores: np.ndarray, class_ids: np.ndarray) -> np.ndarray:
        """Indices of the boxes kept by class-wise NMS (OpenCV's), highest score first, at most
        ``max_detections`` (OpenCV's ``top_k`` would cut the candidates before suppression)."""
        keep = suppress(corners, scores, class_ids, self.config.score_threshold, self.config.iou_threshold)
        return keep[:self.config.max_detections]

    def _run(self, tensor: np.ndarray) -> list[np.ndarray]:
        try:
            return [np.asarray(output) for output in self.session.run(None, {self.input_name: tensor})]
        except _ORT_ERRORS as error:
            raise InputError(self.path, f"cannot run on a {tensor.shape[3]}x{tensor.shape[2]} input "
                                        f"({_ort_reason(error)})") from None


def instance_masks(coefficients: np.ndarray, protos: np.ndarray, boxes: np.ndarray, placement: Letterbox,
                   input_hw: tuple[int, int], frame_size: tuple[int, int]) -> list[np.ndarray]:
    """(H, W) bool masks of the boxes from their (n, K) coefficients and the (K, Hm, Wm)
    prototypes: sigmoid(coefficients @ prototypes) > 0.5 on the pixels whose centres lie in
    the box.

    Upsampling to the input, undoing the letterbox and resizing to the frame are one map,
    applied as one bilinear warp of the box's pixels only (a box's cost is its area, not the
    frame's); pixel centres map as cv2.resize maps them.
    """
    num_coefficients, proto_h, proto_w = protos.shape
    logits = coefficients @ protos.reshape(num_coefficients, -1)
    soft = expit(logits).reshape(-1, proto_h, proto_w).astype(np.float32)
    # Prototype index of frame pixel (c, r): ((c + 0.5) * scale + left) * proto_w / input_w - 0.5.
    per_px = np.array([proto_w / input_hw[1], proto_h / input_hw[0]])
    masks = []
    for mask, box in zip(soft, boxes):
        c0, r0, c1, r1 = np.ceil(box - 0.5).astype(int)
        origin = ((np.array([c0, r0]) + 0.5) * placement.scale + [placement.left, placement.top]) * per_px - 0.5
        step = placement.scale * per_px
        warp = np.array([[step[0], 0.0, origin[0]], [0.0, step[1], origin[1]]])
        full = np.zeros((frame_size[1], frame_size[0]), dtype=bool)
        if c1 > c0 and r1 > r0:
            full[r0:r1, c0:c1] = cv2.warpAffine(mask, warp, (c1 - c0, r1 - r0),
                                                flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                                borderMode=cv2.BORDER_REPLICATE) > MASK_THRESHOLD
        masks.append(full)
    return masks


def suppress(corners: np.ndarray, scores: np.ndarray, groups: np.ndarray, score_threshold: float,
             iou_threshold: float) -> np.ndarray:
    """Indices of the (x0, y0, x1, y1) boxes OpenCV's NMS keeps within each group, highest score first."""
    top_left_sizes = np.column_stack([corners[:, :2], corners[:, 2:] - corners[:, :2]])
    keep = cv2.dnn.NMSBoxesBatched(top_left_sizes.tolist(), scores.tolist(), groups.tolist(), score_threshold,
                                   iou_threshold)
    return np.asarray(keep, dtype=np.int64).reshape(-1)


def open_session(path: Path, threads: int | None = None) -> ort.InferenceSession:
    """onnxruntime's CPU session of ``path`` (on ``threads`` threads, onnxruntime's choice when
    None); a missing file or one onnxruntime cannot load is an InputError."""
    if not path.is_file():
        raise InputError(path, "file is missing")
    options = ort.SessionOptions()
    if threads is not None:
        options.intra_op_num_threads = options.inter_op_num_threads = threads
    options.log_severity_level = 4  # fatal only: errors become one InputError, not stray lines
    try:
        return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    except _ORT_ERRORS as error:
        raise InputError(path, f"not an ONNX model onnxruntime can load ({_ort_reason(error)})") from None


def _ort_reason(error: Exception) -> str:
    return _ORT_PREFIX.sub("", str(error).strip().splitlines()[0]).rstrip(".") or type(error).__name__


def _model_input(session: ort.InferenceSession, path: Path, input_size: int) -> tuple[str, tuple[int, int]]:
    """The input's name and (height, width): the model's own, or ``input_size`` where dynamic."""
    inputs = session.get_inputs()
    shape = inputs[0].shape if len(inputs) == 1 else []
    one_image = len(shape) == 4 and all(side == size or not isinstance(side, int) for side, size in zip(shape, (1, 3)))
    if not one_image or inputs[0].type != "tensor(float)":
        found = ", ".join(f"{item.name} {item.type} {item.shape}" for item in inputs)
        raise InputError(path, f"expected one float32 image input [1, 3, H, W], the model has {found or 'none'}")
    height, width = (side if isinstance(side, int) and side > 0 else input_size for side in shape[2:])
    return inputs[0].name, (height, width)


def _output_layout(path: Path, shapes: list[tuple[int, ...]], forced: HeadLayout) -> OutputLayout:
    """Reads the layout of the outputs' shapes (module docstring), or raises InputError."""
    boxes_outputs = [i for i, shape in enumerate(shapes) if len(shape) == 3 and shape[0] == 1]
    protos_outputs = [i for i, shape in enumerate(shapes) if len(shape) == 4 and shape[0] == 1]
    if len(boxes_outputs) != 1 or len(protos_outputs) > 1 or len(shapes) != 1 + len(protos_outputs):
        raise InputError(path, f"cannot read outputs {_shapes_text(shapes)}: expected a YOLO head [1, N, 5+C] "
                               "or [1, 4+C, N], and for segmentation prototypes [1, K, Hm, Wm]")
    boxes_shape = shapes[boxes_outputs[0]]
    protos_output = protos_outputs[0] if protos_outputs else None
    num_coefficients = shapes[protos_output][1] if protos_output is not None else 0
    style: Literal["v5", "v8"] = ("v8" if boxes_shape[1] < boxes_shape[2] else "v5") if forced == "auto" else forced
    channels = boxes_shape[1] if style == "v8" else boxes_shape[2]
    num_classes = channels - (4 if style == "v8" else 5) - num_coefficients
    if num_classes < 1:
        expected = "4+C" if style == "v8" else "5+C"
        raise InputError(path, f"cannot read output {_shapes_text([boxes_shape])} as {style} "
                               f"({expected}{'+K' if num_coefficients else ''} channels"
                               f"{f', K = {num_coefficients} prototypes' if num_coefficients else ''}): "
                               f"{channels} channels leave no class scores")
    return OutputLayout(style, num_classes, num_coefficients, boxes_outputs[0], tuple(boxes_shape), protos_output)


def _shapes_text(shapes: list[tuple[int, ...]]) -> str:
    return ", ".join("[" + ", ".join(map(str, shape)) + "]" for shape in shapes)


def _class_names(session: ort.InferenceSession, path: Path, classes_path: str | Path | None,
                 layout: OutputLayout) -> list[str]:
    """The names of the model's classes: from ``classes_path``, the metadata, or ``class<i>``."""
    if classes_path is not None:
        source: str | Path = classes_path
        names = [line.strip() for line in read_text(classes_path, "a class list").splitlines() if line.strip()]
        what = f"lists {len(names)} class names"
    else:
        metadata = session.get_modelmeta().custom_metadata_map
        if "names" not in metadata:
            return [f"class{i}" for i in range(layout.num_classes)]
        source, names = path, _metadata_names(path, metadata["names"])
        what = f"has {len(names)} class names in its metadata"
    if len(names) != layout.num_classes:
        classes = f"{layout.num_classes} class" + ("es" if layout.num_classes != 1 else "")
        raise InputError(source, f"{what}, the model {path.name} has {classes} ({layout.describe()})")
    return names


def _metadata_names(path: Path, text: str) -> list[str]:
    """Class names of a metadata ``names``: a dict literal {index: name} or a list of names."""
    try:
        value = ast.literal_eval(text)
    except (ValueError, TypeError, SyntaxError, MemoryError, RecursionError):
        value = None
    if isinstance(value, dict) and set(value) == set(range(len(value))):
        value = [value[i] for i in range(len(value))]
    if not (isinstance(value, list | tuple) and all(isinstance(name, str) for name in value)):
        raise InputError(path, f"metadata 'names' is not a list of class names nor {{index: name}}: {text[:80]!r}")
    return list(value)
