"""Detector accuracy against truth boxes and masks: COCO mAP per class with pycocotools.

Each image's truth objects and detections are :class:`~manipercept.core.records.Detection`
records (truth with score 1); boxes are [x0, y0, x1, y1) pixels, written to COCO as [x, y, w, h].
``COCOeval`` (bbox, and segm when every detection has a mask) gives the precision over its 101
recall points; a class's AP at IoU 0.5 (``map50_<class>``) and 0.75 (``map75_<class>``) is
their mean at that threshold, all areas, 100 detections per image. A class with no truth object
in any image has no AP (``None``) and is left out of the means over classes (``map50``,
``map75``). The command that renders the images (``eval-detector``) hands the records here.
"""

from __future__ import annotations

import contextlib
import io
import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from manipercept.core.records import Detection

IOU_THRESHOLDS = {"map50": 0.5, "map75": 0.75}


@dataclass(frozen=True)
class ImageResult:
    """One image's truth and what the detector found in it.

    Attributes:
        width / height: image size, pixels.
        truth: every annotated object (label = its class, mask = its (H, W) bool pixels).
        detections: the detector's output.
        inference_ms: the detector's time on this image, milliseconds.
    """

    width: int
    height: int
    truth: list[Detection]
    detections: list[Detection]
    inference_ms: float


def detection_metrics(results: Sequence[ImageResult], classes: Sequence[str]) -> dict[str, float | int | None]:
    """mAP per class and over classes, detections per image and inference time.

    Args:
        results: the evaluated images.
        classes: the classes to score; truth and detections of other labels count for none.

    Returns:
        ``map50_<class>``, ``map75_<class>`` (and ``map50_segm_<class>``, ``map75_segm_<class>``
        when every detection has a mask), their means ``map50``, ``map75`` (``map50_segm``,
        ``map75_segm``), ``detections_per_image_mean``, ``inference_ms_median`` and ``images``.
    """
    metrics: dict[str, float | int | None] = {}
    detections = [d for result in results for d in result.detections]
    kinds = {"": "bbox"} | ({"_segm": "segm"} if detections and all(d.mask is not None for d in detections) else {})
    for suffix, iou_type in kinds.items():
        per_class = _average_precision(results, classes, iou_type)
        for key, threshold in IOU_THRESHOLDS.items():
            values = {name: per_class[name][threshold] for name in classes}
            metrics.update({f"{key}{suffix}_{name}": value for name, value in values.items()})
            defined = [value for value in values.values() if value is not None]
            metrics[f"{key}{suffix}"] = float(np.mean(defined)) if defined else None
    metrics["detections_per_image_mean"] = len(detections) / len(results)
    metrics["inference_ms_median"] = float(np.median([result.inference_ms for result in results]))
    metrics["images"] = len(results)
    return metrics


def detection_report(metrics: dict[str, float | int | None], classes: Sequence[str], title: str,
                     notes: Sequence[str] = ()) -> str:
    """``report.md``: a table of AP per class (box, and mask when measured) and the run's figures."""
    columns = [key for key in ("map50", "map75", "map50_segm", "map75_segm") if key in metrics]
    lines = [f"# {title}", "", *(line for note in notes for line in (note, "")),
             "| class | " + " | ".join(columns) + " |", "|---" * (len(columns) + 1) + "|"]
    for name in [*classes, "mean"]:
        cells = [metrics[key if name == "mean" else f"{key}_{name}"] for key in columns]
        lines.append(f"| {name} | " + " | ".join("-" if v is None else f"{v:.3f}" for v in cells) + " |")
    lines += ["", f"- images: {metrics['images']}",
              f"- detections per image (mean): {metrics['detections_per_image_mean']:.2f}",
              f"- inference per image (median, one thread): {metrics['inference_ms_median']:.1f} ms", ""]
    return "\n".join(lines)


def _average_precision(results: Sequence[ImageResult], classes: Sequence[str],
                       iou_type: str) -> dict[str, dict[float, float | None]]:
    """AP of each class at each of :data:`IOU_THRESHOLDS` (None: no truth of that class)."""
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    category = {name: index + 1 for index, name in enumerate(classes)}
    images = [{"id": i + 1, "width": r.width, "height": r.height} for i, r in enumerate(results)]
    categories = [{"id": k, "name": name} for name, k in category.items()]
    truth = _annotations([result.truth for result in results], category)
    found = _annotations([result.detections for result in results], category)
    with contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings():
        # pycocotools' mask code under numpy 2 (its own code, not ours)
        warnings.filterwarnings("ignore", "__array__ implementation doesn't accept a copy", DeprecationWarning)
        ground, detected = COCO(), COCO()
        ground.dataset = {"images": images, "categories": categories, "annotations": truth}
        detected.dataset = {"images": images, "categories": categories, "annotations": found}
        ground.createIndex()
        detected.createIndex()
        evaluation = COCOeval(ground, detected, iou_type)
        evaluation.evaluate()
        evaluation.accumulate()
    precision = evaluation.eval["precision"]  # (IoU threshold, recall, class, area range, max detections)
    thresholds = list(np.round(evaluation.params.iouThrs, 2))
    all_areas, most_detections = 0, len(evaluation.params.maxDets) - 1
    per_class: dict[str, dict[float, float | None]] = {}
    for name, k in category.items():
        per_class[name] = {}
        for threshold in IOU_THRESHOLDS.values():
            curve = precision[thresholds.index(threshold), :, k - 1, all_areas, most_detections]
            per_class[name][threshold] = float(curve.mean()) if np.all(curve > -1) else None
    return per_class


def _annotations(per_image: Sequence[list[Detection]], category: dict[str, int]) -> list[dict]:
    """COCO annotations of every image's objects (truth or detections) whose label is one of ``category``."""
    from pycocotools import mask as mask_utils

    annotations: list[dict] = []
    for image_id, items in enumerate(per_image, start=1):
        for item in items:
            if item.label not in category:
                continue
            x0, y0, x1, y1 = (float(v) for v in item.box)
            annotation = {"id": len(annotations) + 1, "image_id": image_id, "category_id": category[item.label],
                          "bbox": [x0, y0, x1 - x0, y1 - y0], "score": item.score, "iscrowd": 0,
                          "area": (x1 - x0) * (y1 - y0)}
            if item.mask is not None:
                annotation["segmentation"] = mask_utils.encode(np.asfortranarray(item.mask.astype(np.uint8)))
                annotation["area"] = float(np.count_nonzero(item.mask))
            annotations.append(annotation)
    return annotations
