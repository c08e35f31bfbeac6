"""The oracle detector: boxes from simulation instance masks, with the errors of a real detector.

This is the one place where simulation truth enters a pipeline. Every error a trained
detector makes is modelled and on by default: box jitter, missed objects (more often when
little of the object is visible), false positives, label confusion and ragged masks.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Annotated

import cv2
import numpy as np

from manipercept.core.config import PIXEL_COUNT, Range
from manipercept.core.records import Detection, RGBDFrame, StereoFrame

# Returns the instance mask (H, W) int32 of body ids (-1 = none) behind a frame, and the
# label of each labelled body id. The oracle reads truth, not pixels: either kind of frame.
TruthSource = Callable[[RGBDFrame | StereoFrame], tuple[np.ndarray, Mapping[int, str]]]


def fixed_truth(instance_mask: np.ndarray, labels: Mapping[int, str]) -> TruthSource:
    """The truth of one rendered frame, whatever frame the detector is given."""
    return lambda _: (instance_mask, labels)


@dataclass(frozen=True)
class OracleConfig:
    """Errors of the oracle detector; set a probability or sigma to 0 to switch a part off.

    Attributes:
        box_jitter_frac: sigma of each box edge's shift, as a fraction of the box's side.
        box_jitter_px: sigma of an extra shift of each edge in pixels.
        miss_probability: chance a fully visible object is missed.
        min_visible_pixels: objects with fewer visible pixels are never detected.
        occlusion_miss_pixels: below this many visible pixels the miss chance rises linearly to 1.
        thin_width_px: objects whose visible mean width (area / longest box side) is below this
            are thin (rods, handles seen edge-on), which detectors miss more often.
        thin_miss_probability: miss chance of thin objects.
        false_positives_per_frame: mean of the Poisson number of spurious boxes.
        label_confusion_probability: chance a detection carries another known label.
        masks: whether detections carry instance masks; False gives boxes only, as a box
            detector does: the same boxes, labels and scores as with masks from the same rng
            (the mask's draws are made and unused).
        mask_edge_px: masks are eroded or dilated by up to this many pixels.
        score_true: (mean, sigma) of the confidence of true detections.
        score_false: (mean, sigma) of the confidence of false positives.
    """

    box_jitter_frac: Annotated[float, Range(0.0, 1.0)] = 0.03
    box_jitter_px: Annotated[float, Range(0.0, 100.0)] = 1.5
    miss_probability: Annotated[float, Range(0.0, 1.0)] = 0.03
    min_visible_pixels: Annotated[int, PIXEL_COUNT] = 30
    occlusion_miss_pixels: Annotated[int, PIXEL_COUNT] = 400
    thin_width_px: Annotated[float, Range(0.0, 10000.0)] = 14.0
    thin_miss_probability: Annotated[float, Range(0.0, 1.0)] = 0.2
    false_positives_per_frame: Annotated[float, Range(0.0, 100.0)] = 0.1
    label_confusion_probability: Annotated[float, Range(0.0, 1.0)] = 0.02
    masks: bool = True
    mask_edge_px: Annotated[int, Range(0, 50)] = 2
    score_true: Annotated[tuple[float, float], Range(0.0, 1.0)] = (0.85, 0.08)
    score_false: Annotated[tuple[float, float], Range(0.0, 1.0)] = (0.45, 0.12)


def mask_box(mask: np.ndarray) -> np.ndarray:
    """Tight (x0, y0, x1, y1) pixel box of a non-empty (H, W) bool mask (x1, y1 exclusive)."""
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    return np.array([cols[0], rows[0], cols[-1] + 1, rows[-1] + 1], dtype=np.float64)


class OracleDetector:
    """Detections from simulation truth, degraded like a real detector's.

    Args:
        truth: gives the instance mask and labels behind each frame.
        rng: the generator all errors are drawn from.
        config: the error model.
    """

    def __init__(self, truth: TruthSource, rng: np.random.Generator, config: OracleConfig = OracleConfig()) -> None:
        self.truth = truth
        self.rng = rng
        self.config = config

    def detect(self, frame: RGBDFrame | StereoFrame) -> list[Detection]:
        instance_mask, labels = self.truth(frame)
        height, width = instance_mask.shape
        known_labels = sorted(set(labels.values()))
        detections = []
        for body_id, label in labels.items():
            mask = instance_mask == body_id
            visible = int(np.count_nonzero(mask))
            if visible < self.config.min_visible_pixels:
                continue
            tight = mask_box(mask)
            mean_width = visible / max(tight[2] - tight[0], tight[3] - tight[1])
            if self.rng.random() < self._miss_chance(visible, mean_width):
                continue
            box = self._jitter(tight, width, height)
            reported, score = self._confuse(label, known_labels), self._score(self.config.score_true)
            edge_px = int(self.rng.integers(-self.config.mask_edge_px, self.config.mask_edge_px + 1))
            detections.append(Detection(box, reported, score, _ragged(mask, edge_px) if self.config.masks else None))
        for _ in range(self.rng.poisson(self.config.false_positives_per_frame)):
            if known_labels:
                detections.append(self._false_positive(known_labels, width, height))
        return detections

    def _miss_chance(self, visible: int, width_px: float) -> float:
        occluded = max(0.0, 1.0 - visible / max(self.config.occlusion_miss_pixels, 1))
        thin = self.config.thin_miss_probability if width_px < self.config.thin_width_px else 0.0
        return max(self.config.miss_probability, occluded, thin)

    def _jitter(self, box: np.ndarray, width: int, height: int) -> np.ndarray:
        sides = np.array([box[2] - box[0], box[3] - box[1]] * 2)
        sigma = self.config.box_jitter_frac * sides + self.config.box_jitter_px
        box = box + self.rng.normal(0.0, 1.0, 4) * sigma
        box[[0, 2]] = np.clip(np.sort(box[[0, 2]]), 0, width)
        box[[1, 3]] = np.clip(np.sort(box[[1, 3]]), 0, height)
        return box

    def _confuse(self, label: str, known_labels: list[str]) -> str:
        others = [other for other in known_labels if other != label]
        if others and self.rng.random() < self.config.label_confusion_probability:
            return str(self.rng.choice(others))
        return label

    def _score(self, mean_sigma: tuple[float, float]) -> float:
        return float(np.clip(self.rng.normal(*mean_sigma), 0.01, 1.0))

    def _false_positive(self, known_labels: list[str], width: int, height: int) -> Detection:
        box_w = self.rng.uniform(0.05, 0.25) * width
        box_h = self.rng.uniform(0.05, 0.25) * height
        x0 = self.rng.uniform(0, width - box_w)
        y0 = self.rng.uniform(0, height - box_h)
        box = np.array([x0, y0, x0 + box_w, y0 + box_h])
        mask = None
        if self.config.masks:
            mask = np.zeros((height, width), dtype=np.uint8)
            center = (int(x0 + box_w / 2), int(y0 + box_h / 2))
            cv2.ellipse(mask, center, (int(box_w / 2), int(box_h / 2)), 0, 0, 360, 1, -1)
            mask = mask.astype(bool)
        return Detection(box, str(self.rng.choice(known_labels)), self._score(self.config.score_false), mask)


def _ragged(mask: np.ndarray, radius: int) -> np.ndarray:
    """The (H, W) bool mask dilated (radius > 0) or eroded (< 0) by |radius| pixels, as learned
    masks are off at the edges."""
    if radius == 0:
        return mask.copy()
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * abs(radius) + 1,) * 2)
    operation = cv2.dilate if radius > 0 else cv2.erode
    return operation(mask.astype(np.uint8), kernel).astype(bool)
