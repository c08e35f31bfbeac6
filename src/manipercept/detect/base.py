"""The detector protocol and detections recorded in a JSON file."""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

import numpy as np

from manipercept.core.files import is_finite_number, read_json_object
from manipercept.core.records import Detection, RGBDFrame
from manipercept.errors import InputError
from manipercept.io.images import read_mask


class Detector(Protocol):
    """Anything that turns a frame into detections."""

    def detect(self, frame: RGBDFrame) -> list[Detection]: ...


def detections_from_json(path: str | Path) -> dict[str, list[Detection]]:
    """Reads ``{stem: [{"label", "box": [x0, y0, x1, y1], "score", "mask": optional PNG}]}``.

    ``label`` is a non-empty string, ``box`` four finite pixels with x0 <= x1 and y0 <= y1,
    ``score`` (1 when absent) a number in [0, 1]. Mask paths are relative to the JSON file;
    a mask's size is checked against its frame by ``check_masks``, where the frame is known.
    Boxes are kept as given, even empty or outside the image: deciding what to do with them
    is the pipeline's job (it reports them as skipped). An empty list is a frame without
    detections.

    Raises:
        InputError: the file or a mask cannot be read, or a record breaks the rules above.
    """
    path = Path(path)
    data = read_json_object(path, "an object mapping frame stems to lists of detections")
    detections: dict[str, list[Detection]] = {}
    for stem, items in data.items():
        if not isinstance(items, list):
            raise InputError(path, f"frame {stem!r}: expected a list of detections")
        detections[stem] = [_parse_detection(path, stem, i, item) for i, item in enumerate(items)]
    return detections


def check_masks(detections: list[Detection], size: tuple[int, int], source: str | Path, frame: str) -> None:
    """Raises InputError naming ``source`` unless every mask has the frame's (width, height)."""
    for index, detection in enumerate(detections):
        if detection.mask is not None and (detection.mask.shape[1], detection.mask.shape[0]) != tuple(size):
            height, width = detection.mask.shape
            raise InputError(source, f"frame {frame!r} detection {index}: mask is {width}x{height}, "
                                     f"the frame is {size[0]}x{size[1]}")


def _parse_detection(path: Path, stem: str, index: int, item: object) -> Detection:
    where = f"frame {stem!r} detection {index}"
    if not isinstance(item, dict) or "label" not in item or "box" not in item:
        raise InputError(path, f"{where}: needs 'label' and 'box'")
    label, box, score = item["label"], item["box"], item.get("score", 1.0)
    if not isinstance(label, str) or not label.strip():
        raise InputError(path, f"{where}: 'label' must be a non-empty string, got {label!r}")
    if not (isinstance(box, list) and len(box) == 4 and all(map(is_finite_number, box))):
        raise InputError(path, f"{where}: 'box' must be 4 finite numbers [x0, y0, x1, y1], got {box!r}")
    if not (box[0] <= box[2] and box[1] <= box[3]):
        raise InputError(path, f"{where}: 'box' {box} has x1 < x0 or y1 < y0; expected [x0, y0, x1, y1] "
                               "corners, not [x, y, width, height]")
    if not (is_finite_number(score) and 0.0 <= score <= 1.0):
        raise InputError(path, f"{where}: 'score' must be a number in [0, 1], got {score!r}")
    mask = None
    if item.get("mask"):
        if not isinstance(item["mask"], str):
            raise InputError(path, f"{where}: 'mask' must be a file name, got {item['mask']!r}")
        mask = read_mask(path.parent / item["mask"])
    return Detection(np.array(box, dtype=np.float64), label, float(score), mask)
