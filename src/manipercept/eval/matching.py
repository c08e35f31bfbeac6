"""Evaluation-side matching of detections to true objects (uses truth; never inside a pipeline)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from manipercept.core.records import Detection
from manipercept.core.se3 import angle_between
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



@dataclass(frozen=True)
class PoseMatch:
    """Estimated poses of axially symmetric parts (pellets) matched one to one to the true ones.

    Attributes:
        truth_of: (K,) index of each estimate's true part, -1 for an estimate that matches none.
        position_mm: (K,) center error of each matched estimate, NaN where unmatched.
        axis_deg: (K,) angle between the estimate's and the truth's undirected axes, NaN where unmatched.
        true_count: P, the true parts.
    """

    truth_of: np.ndarray
    position_mm: np.ndarray
    axis_deg: np.ndarray
    true_count: int

    def localized(self, max_mm: float, max_deg: float) -> np.ndarray:
        """(P,) bool: the true parts whose estimate is within ``max_mm`` and ``max_deg``."""
        ok = (self.truth_of >= 0) & (self.position_mm <= max_mm) & (self.axis_deg <= max_deg)
        localized = np.zeros(self.true_count, dtype=bool)
        localized[self.truth_of[ok]] = True
        return localized


def match_poses(centers: np.ndarray, axes: np.ndarray, true_centers: np.ndarray, true_axes: np.ndarray,
                gate_m: float = 0.005) -> PoseMatch:
    """One-to-one matching of estimated to true centers (Hungarian on the distances), pairs
    farther apart than ``gate_m`` left unmatched; the pellet bin's localisation measure.

    Args:
        centers, axes: (K, 3) estimated centers and axes (sign ignored).
        true_centers, true_axes: (P, 3) the truth, same frame.
    """
    centers, axes = np.asarray(centers, dtype=np.float64).reshape(-1, 3), np.asarray(axes).reshape(-1, 3)
    true_centers = np.asarray(true_centers, dtype=np.float64).reshape(-1, 3)
    truth_of = np.full(len(centers), -1)
    position_mm, axis_deg = np.full(len(centers), np.nan), np.full(len(centers), np.nan)
    if len(centers) and len(true_centers):
        distances = np.linalg.norm(centers[:, None] - true_centers[None], axis=2)
        for i, j in zip(*linear_sum_assignment(distances)):
            if distances[i, j] > gate_m:
                continue
            truth_of[i] = j
            position_mm[i] = distances[i, j] * 1e3
            axis_deg[i] = np.degrees(angle_between(axes[i], true_axes[j], undirected=True))
    return PoseMatch(truth_of, position_mm, axis_deg, len(true_centers))
