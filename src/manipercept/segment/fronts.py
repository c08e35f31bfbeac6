"""Cabinet fronts and their handles among a frame's detections (seed 002).

A front detection is "front_translational" (a drawer) or "front_rotational" (a door or
flap); a "handle" detection belongs to the front whose box holds most of the handle's box
(ties: the smaller front, the one nested inside).
"""

from __future__ import annotations

import cv2
import numpy as np

from manipercept.core.records import Detection
from manipercept.segment.detection_points import ObjectPointsConfig, SkipReason, box_pixels, object_points

FRONT_KINDS = {"front_translational": "prismatic", "front_rotational": "revolute"}
"""Front labels and the joint each stands for."""

HANDLE_LABEL = "handle"
LABELS = (*FRONT_KINDS, HANDLE_LABEL)


def front_points(point_map: np.ndarray, detection: Detection, config: ObjectPointsConfig,
                 max_points: int) -> tuple[np.ndarray, SkipReason | None]:
    """About ``max_points`` (N, 3) camera-frame points of a front, or none and the reason.

    With a mask: the eroded mask on a regular pixel grid (a front covers up to 10^5 pixels,
    of which the plane fit uses a few thousand, so the others are never gathered). Without
    one: ``segment/detection_points.object_points``, the front in its box.
    """
    height, width = point_map.shape[:2]
    if detection.mask is None or detection.mask.shape != (height, width):
        return object_points(point_map, detection, config)
    pixels = box_pixels(detection.box, height, width)
    if isinstance(pixels, SkipReason):
        return np.empty((0, 3), np.float32), pixels
    c0, r0, c1, r1 = pixels
    region: np.ndarray = detection.mask[r0:r1, c0:c1].view(np.uint8)
    if config.mask_erosion_px > 0:
        size = 2 * config.mask_erosion_px + 1
        region = cv2.erode(region, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size)))
    stride = max(int(np.sqrt(np.count_nonzero(region) / max_points)), 1)
    points = point_map[r0:r1:stride, c0:c1:stride][region[::stride, ::stride].astype(bool)]
    points = points[np.isfinite(points[:, 2])]
    if len(points) < config.min_points:
        return np.empty((0, 3), np.float32), SkipReason.TOO_FEW_POINTS
    return points, None


def _area(box: np.ndarray) -> float:
    return float(max(box[2] - box[0], 0.0) * max(box[3] - box[1], 0.0))


def box_overlap(inner: np.ndarray, outer: np.ndarray) -> float:
    """Share of ``inner``'s box area that lies inside ``outer``'s (0 for an empty box)."""
    corner_low, corner_high = np.maximum(inner[:2], outer[:2]), np.minimum(inner[2:], outer[2:])
    common = float(np.prod(np.clip(corner_high - corner_low, 0.0, None)))
    area = _area(inner)
    return common / area if area > 0 else 0.0


def assign_handles(detections: list[Detection], min_overlap: float = 0.5) -> dict[int, list[int]]:
    """Front detection index -> its handle detection indices, best contained first.

    A handle joins the front holding at least ``min_overlap`` of its box, the most of it
    (ties: the smaller front); a handle no front holds is left out.
    """
    fronts = [i for i, d in enumerate(detections) if d.label in FRONT_KINDS]
    handles: dict[int, list[tuple[float, int]]] = {i: [] for i in fronts}
    for h, handle in enumerate(detections):
        if handle.label != HANDLE_LABEL or not fronts:
            continue
        overlaps = [(box_overlap(handle.box, detections[f].box), -_area(detections[f].box), f) for f in fronts]
        share, _, best = max(overlaps)
        if share >= min_overlap:
            handles[best].append((share, h))
    return {f: [h for _, h in sorted(found, key=lambda item: (-item[0], item[1]))] for f, found in handles.items()}
