"""Evaluation-side matching of detections to true objects (uses truth; never inside a pipeline)."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from manipercept.core.records import Detection
from manipercept.detect.oracle import mask_box


def truth_boxes(instance_mask: np.ndarray, body_ids) -> dict[int, np.ndarray]:
    """Tight (x0, y0, x1, y1) box of each visible body in an instance mask."""
    boxes = {}
    for body_id in body_ids:
        mask = instance_mask == body_id
        if not mask.any():
            continue
        boxes[body_id] = mask_box(mask)
    return boxes


def box_iou(a: np.ndarray, b: np.ndarray) -> float:
    width = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    height = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    intersection = width * height
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - intersection
    return float(intersection / union) if union > 0 else 0.0


def match_detections(detections: list[Detection], instance_mask: np.ndarray, labels: Mapping[int, str],
                     min_iou: float = 0.3) -> list[int | None]:
    """The true body behind each detection (greedy by box IoU, one detection per body), or None.

    Labels are not required to agree, so a confused label still counts as found; the caller
    scores label errors separately.
    """
    boxes = truth_boxes(instance_mask, labels)
    pairs = sorted(((box_iou(d.box, box), i, body) for i, d in enumerate(detections) for body, box in boxes.items()),
                   reverse=True)
    matched: list[int | None] = [None] * len(detections)
    used = set()
    for iou, index, body in pairs:
        if iou < min_iou:
            break
        if matched[index] is None and body not in used:
            matched[index] = body
            used.add(body)
    return matched
