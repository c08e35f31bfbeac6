"""Detections matched to true bodies: box IoU, one detection per body, greedy by IoU."""

import numpy as np

from manipercept.core.records import Detection
from manipercept.eval.matching import box_iou, match_detections, match_poses, truth_boxes


def _mask_with(bodies: dict[int, tuple[int, int, int, int]], shape=(60, 80)) -> np.ndarray:
    mask = np.zeros(shape, dtype=np.int32)
    for body, (x0, y0, x1, y1) in bodies.items():
        mask[y0:y1, x0:x1] = body
    return mask


def _detection(box, label="cube") -> Detection:
    return Detection(np.array(box, dtype=np.float64), label, 0.9, None)


def test_box_iou():
    assert box_iou(np.array([0, 0, 10, 10.0]), np.array([0, 0, 10, 10.0])) == 1.0
    assert box_iou(np.array([0, 0, 10, 10.0]), np.array([5, 0, 15, 10.0])) == 50 / 150
    assert box_iou(np.array([0, 0, 10, 10.0]), np.array([20, 20, 30, 30.0])) == 0.0
    assert box_iou(np.array([0, 0, 0, 0.0]), np.array([0, 0, 0, 0.0])) == 0.0  # empty boxes: no division


def test_truth_boxes_are_tight_and_skip_hidden_bodies():
    mask = _mask_with({3: (10, 5, 20, 15), 7: (40, 30, 55, 50)})
    boxes = truth_boxes(mask, [3, 7, 9])
    assert set(boxes) == {3, 7}  # body 9 is not in view
    assert boxes[3].tolist() == [10, 5, 20, 15] and boxes[7].tolist() == [40, 30, 55, 50]


def test_each_body_is_matched_once_by_the_best_box():
    mask = _mask_with({3: (10, 5, 20, 15), 7: (40, 30, 55, 50)})
    detections = [_detection([11, 5, 21, 15]),   # body 3, IoU 0.82
                  _detection([10, 5, 20, 15]),   # body 3 exactly: wins it
                  _detection([41, 31, 55, 50]),  # body 7
                  _detection([0, 40, 8, 58])]    # nothing there: a false positive
    assert match_detections(detections, mask, {3: "cube", 7: "cube"}) == [None, 3, 7, None]


def test_low_overlap_is_not_a_match_and_labels_need_not_agree():
    mask = _mask_with({3: (10, 10, 30, 30)})
    labels = {3: "cylinder"}
    assert match_detections([_detection([25, 25, 45, 45])], mask, labels) == [None]  # IoU 25/775
    assert match_detections([_detection([12, 10, 30, 30], "box")], mask, labels) == [3]
    assert match_detections([_detection([25, 25, 45, 45])], mask, labels, min_iou=0.01) == [3]
    assert match_detections([], mask, labels) == []


def test_poses_match_one_to_one_within_the_gate():
    true_centers = np.array([[0.0, 0.0, 0.0], [0.010, 0.0, 0.0], [0.1, 0.1, 0.0]])
    true_axes = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    centers = np.array([[0.004, 0.0, 0.0],     # nearest to both 0 and 1: the assignment gives it 0
                        [0.0105, 0.0, 0.0],    # pellet 1, 0.5 mm off
                        [0.3, 0.3, 0.0]])      # nothing within 5 mm: a false positive
    axes = np.array([[0.0, 0.0, -1.0],         # the same axis, the other way round
                     [np.cos(0.1), np.sin(0.1), 0.0], [1.0, 0.0, 0.0]])
    match = match_poses(centers, axes, true_centers, true_axes, gate_m=0.005)
    assert match.truth_of.tolist() == [0, 1, -1]
    assert np.allclose(match.position_mm[:2], [4.0, 0.5]) and np.isnan(match.position_mm[2])
    assert np.isclose(match.axis_deg[0], 0.0, atol=1e-9) and np.isclose(match.axis_deg[1], np.degrees(0.1))
    # Localized: within 2 mm and 5 deg (pellet 1 is 5.7 deg off); pellet 2 has no estimate.
    assert match.localized(2.0, 5.0).tolist() == [False, False, False]
    assert match.localized(5.0, 6.0).tolist() == [True, True, False]
    assert match_poses(np.zeros((0, 3)), np.zeros((0, 3)), true_centers, true_axes).localized(2, 5).sum() == 0
