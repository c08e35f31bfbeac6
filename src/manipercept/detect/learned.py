"""The built-in learned detector: a CenterNet-style network with instance masks, trained from
scratch on the simulator's renders (``manipercept train-detector``, ``train/``), shipped as
ONNX in ``detect/models/`` and run with onnxruntime alone on one thread.

The ONNX file (``train/training.py: export_onnx``) takes one letterboxed RGB image ``image``
``[1, 3, h, w]`` and, where the model was trained on RGB-D (the built-in one), the depth
letterboxed the same way as ``depth`` ``[1, 1, h, w]`` (``depth_input``: metres about the
frame's median depth); its metadata ``inputs`` names them. It gives, on the heads' grid
(stride s, 8 for the built-in model):
``peaks`` ``[1, C, h/s, w/s]`` (the class heatmaps, zero except at 3x3 maxima), ``boxes``
``[1, 4, h/s, w/s]`` (distances from the cell's centre to the box's left, top, right, bottom
sides, input pixels), ``coefficients`` ``[1, K, h/s, w/s]``; and ``prototypes``
``[1, K, Hm, Wm]`` (stride 4 for the built-in model). Its metadata holds ``names`` (the
classes) and ``recipe`` (how it was trained). A detection is a peak above the score threshold
(the best ``max_detections``), of two overlapping by more than ``iou_threshold`` the better
(OpenCV's NMS; across classes unless ``class_agnostic`` is off); its mask is
sigmoid(coefficients . prototypes) > 0.5 inside its box, as ``onnx:PATH`` makes YOLO masks.
"""

from __future__ import annotations

import ast
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import cv2
import numpy as np

from manipercept.core.config import Range
from manipercept.core.records import Detection, RGBDFrame
from manipercept.detect.onnx_model import Letterbox, instance_masks, letterbox, open_session, suppress
from manipercept.errors import InputError

BUILTIN_MODEL = Path(__file__).parent / "models" / "tabletop.onnx"
OUTPUTS = ("peaks", "boxes", "coefficients", "prototypes")
INPUTS = (("image",), ("image", "depth"))  # an RGB model's, an RGB-D model's
DEPTH_GAIN = 3.0  # the depth input's units per metre about the median: objects' relief of cm is ~0.1


@dataclass(frozen=True)
class LearnedDetectorConfig:
    """How peaks become detections.

    Attributes:
        score_threshold: peaks at or below this heatmap value are not objects (in [0, 1]).
        iou_threshold: of two detections whose boxes overlap by more than this (IoU), the
            lower-scoring one goes (in [0, 1]).
        class_agnostic: suppress across classes (one detection per object: an object often
            peaks in two class heatmaps, e.g. cylinder and irregular), else within each class
            only (COCO's per-class AP scores the second guess as a hit of its class).
        max_detections: most detections per image, highest score first.
    """

    score_threshold: Annotated[float, Range(0.0, 1.0)] = 0.3
    iou_threshold: Annotated[float, Range(0.0, 1.0)] = 0.6
    class_agnostic: bool = True
    max_detections: Annotated[int, Range(1, 10000)] = 100


class LearnedDetector:
    """Boxes, classes and masks of a ``train-detector`` model on a frame's colour image.

    Args:
        path: the ONNX file (the built-in tabletop model by default).
        config: thresholds.

    Raises:
        InputError: the file is missing, not ONNX, or not a model of ``train-detector``.
    """

    def __init__(self, path: str | Path = BUILTIN_MODEL,
                 config: LearnedDetectorConfig = LearnedDetectorConfig()) -> None:
        self.path, self.config = Path(path), config
        self.session = open_session(self.path, threads=1)  # the 30 ms target is for one core
        inputs, outputs = self.session.get_inputs(), [item.name for item in self.session.get_outputs()]
        names_in = tuple(item.name for item in inputs)
        if names_in not in INPUTS or len(inputs[0].shape) != 4 or tuple(outputs) != OUTPUTS:
            raise InputError(self.path, f"not a train-detector model: expected inputs image (and depth) and outputs "
                                        f"{', '.join(OUTPUTS)}, it has {', '.join(names_in)} and {', '.join(outputs)}")
        self.wants_depth = names_in == INPUTS[1]
        self.input_hw: tuple[int, int] = (int(inputs[0].shape[2]), int(inputs[0].shape[3]))
        metadata = self.session.get_modelmeta().custom_metadata_map
        try:
            names = ast.literal_eval(metadata.get("names", ""))
            self.recipe = json.loads(metadata.get("recipe", "{}"))
        except (ValueError, SyntaxError):
            names = None
        if not (isinstance(names, list) and names and all(isinstance(name, str) for name in names)):
            raise InputError(self.path, "not a train-detector model: its metadata 'names' is not a list of class names")
        self.names: list[str] = names

    def detect(self, frame: RGBDFrame) -> list[Detection]:
        """Detections of ``frame``'s colour image, and of its depth where the model takes it."""
        return self.detect_image(frame.color, frame.name or "frame", frame.depth)

    def detect_image(self, color: np.ndarray, source: str | Path, depth: np.ndarray | None = None) -> list[Detection]:
        """Detections of an ``(H, W, 3)`` uint8 RGB image and its ``(H, W)`` depth in metres (0 or
        NaN: no reading; needed by an RGB-D model, else not used); ``source`` names it in errors.

        Raises:
            InputError: the image is not uint8 RGB; the model takes depth and there is none, or
                it is not the image's size.
        """
        if color.dtype != np.uint8 or color.ndim != 3 or color.shape[2] != 3:
            raise InputError(source, f"image is {color.dtype} {color.shape}; the learned detector needs "
                                     "(H, W, 3) uint8 RGB")
        tensor, placement = letterbox(color, self.input_hw)
        feed = {"image": tensor}
        if self.wants_depth:
            if depth is None:
                raise InputError(source, f"the model {self.path.name} takes colour and depth (RGB-D); this frame "
                                         "has no depth image")
            if depth.shape != color.shape[:2]:
                raise InputError(source, f"depth is {depth.shape[1]}x{depth.shape[0]}, the colour image "
                                         f"{color.shape[1]}x{color.shape[0]}")
            feed["depth"] = depth_input(depth, placement, self.input_hw)[None, None]
        peaks, distances, coefficients, protos = self.session.run(None, feed)
        grid_h, grid_w = peaks.shape[2:]
        flat = peaks[0].reshape(-1)
        count = min(self.config.max_detections, flat.size)
        best = np.argpartition(-flat, count - 1)[:count]
        best = best[flat[best] > self.config.score_threshold]
        best = best[np.argsort(-flat[best])]
        class_ids, cells = np.divmod(best, grid_h * grid_w)
        rows, cols = np.divmod(cells, grid_w)
        stride = self.input_hw[0] / grid_h  # the heads' cells, input pixels
        centres = np.stack([(cols + 0.5) * stride, (rows + 0.5) * stride], axis=1)
        sides = distances[0][:, rows, cols].T  # (n, 4): left, top, right, bottom
        boxes = placement.boxes_to_frame(np.hstack([centres - sides[:, :2], centres + sides[:, 2:]]),
                                         (color.shape[1], color.shape[0]))
        groups = np.zeros_like(class_ids) if self.config.class_agnostic else class_ids
        keep = suppress(boxes, flat[best], groups, 0.0, self.config.iou_threshold)
        keep.sort()  # best score first, as ranked
        best, boxes, class_ids, rows, cols = best[keep], boxes[keep], class_ids[keep], rows[keep], cols[keep]
        masks = instance_masks(coefficients[0][:, rows, cols].T, protos[0], boxes, placement, self.input_hw,
                               (color.shape[1], color.shape[0]))
        return [Detection(box, self.names[class_id], float(flat[index]), mask)
                for box, class_id, index, mask in zip(boxes, class_ids, best, masks)]


def depth_input(depth: np.ndarray, placement: Letterbox, input_hw: tuple[int, int]) -> np.ndarray:
    """The ``(h, w)`` float32 depth input of an RGB-D model: the frame's depth (metres) placed as
    ``letterbox`` places its colour image, as ``DEPTH_GAIN`` x (depth - its median) clipped to
    [-1, 1]; 0 where there is no reading and in the padding.

    About the median, so that the input is the scene's relief (an object's shape), not how far
    the camera stands; nearest-neighbour scaling keeps missing readings and edges unblended.
    """
    height, width = depth.shape
    scaled_w, scaled_h = round(width * placement.scale), round(height * placement.scale)
    scaled = cv2.resize(np.nan_to_num(depth.astype(np.float32), nan=0.0, posinf=0.0), (scaled_w, scaled_h),
                        interpolation=cv2.INTER_NEAREST)
    valid = scaled > 0
    median = float(np.median(scaled[valid])) if valid.any() else 0.0
    out = np.zeros(input_hw, dtype=np.float32)
    out[placement.top:placement.top + scaled_h, placement.left:placement.left + scaled_w] = np.where(
        valid, ((scaled - median) * DEPTH_GAIN).clip(-1.0, 1.0), 0.0)
    return out
