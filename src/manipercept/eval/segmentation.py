"""Point labels against truth: bodies matched one to one, F1 per true body (seed 001's key)."""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment


def body_f1(labels: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, int]:
    """F1 of each true body's points against the found body matched to it.

    Found and true bodies are matched one to one by most shared points (Hungarian); -1 in
    either is noise (an outlier match, a rejected point) and belongs to no body.

    Args:
        labels: (N,) found body per point, -1 none.
        truth: (N,) true body per point, -1 an outlier match.

    Returns:
        (B_true,) F1 per true body (0 where none matched it), and how many found bodies
        were matched.
    """
    true_ids = np.unique(truth[truth >= 0])
    found_ids = np.unique(labels[labels >= 0])
    if not len(true_ids):
        return np.zeros(0), 0
    shared = np.array([[np.sum((truth == t) & (labels == f)) for f in found_ids] for t in true_ids]).reshape(
        len(true_ids), len(found_ids))
    rows, cols = linear_sum_assignment(-shared) if len(found_ids) else (np.zeros(0, int), np.zeros(0, int))
    f1 = np.zeros(len(true_ids))
    for row, col in zip(rows, cols):
        hits = shared[row, col]
        if hits:
            precision = hits / np.sum(labels == found_ids[col])
            recall = hits / np.sum(truth == true_ids[row])
            f1[row] = 2 * precision * recall / (precision + recall)
    return f1, int(np.count_nonzero(shared[rows, cols]))
