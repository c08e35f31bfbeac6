"""The detector protocol and detections recorded in a JSON file."""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from manipercept.core.files import read_json_object
from manipercept.core.records import Detection, RGBDFrame
from manipercept.errors import InputError


class Detector(Protocol):
    """Anything that turns a frame into detections."""

    def detect(self, frame: RGBDFrame) -> list[Detection]: ...


def detections_from_json(path: str | Path) -> dict[str, list[Detection]]:
    """Reads ``{stem: [{"label", "box": [x0, y0, x1, y1], "score", "mask": optional PNG}]}``.

    Mask paths are relative to the JSON file. Boxes are kept as given, even outside the
    image: deciding what to do with them is the pipeline's job (it reports them as skipped).
    """
    path = Path(path)
    data = read_json_object(path, "an object mapping frame stems to lists of detections")
    detections: dict[str, list[Detection]] = {}
    for stem, items in data.items():
        if not isinstance(items, list):
            raise InputError(path, f"frame {stem!r}: expected a list of detections")
        detections[stem] = [_parse_detection(path, stem, i, item) for i, item in enumerate(items)]
    return detections


def _parse_detection(path: Path, stem: str, index: int, item: object) -> Detection:
    where = f"frame {stem!r} detection {index}"
    if not isinstance(item, dict) or "label" not in item or "box" not in item:
        raise InputError(path, f"{where}: needs 'label' and 'box'")
    box = item["box"]
    if not (isinstance(box, list) and len(box) == 4 and all(isinstance(v, (int, float)) for v in box)):
        raise InputError(path, f"{where}: 'box' must be 4 numbers [x0, y0, x1, y1]")
    mask = None
    if item.get("mask"):
        mask_path = path.parent / item["mask"]
        image = cv2.imread(str(mask_path), cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise InputError(mask_path, f"{where}: mask cannot be read")
        mask = image > 0
    return Detection(np.array(box, dtype=np.float64), str(item["label"]), float(item.get("score", 1.0)), mask)
