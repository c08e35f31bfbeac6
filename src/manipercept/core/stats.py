"""Sample summaries shared by accuracy metrics and stage timings."""

from __future__ import annotations

import numpy as np


def summary(values) -> dict[str, float]:
    """mean / std / min / max / median / p95 of a sample (NaN-free); empty gives NaNs."""
    values = np.asarray(values, dtype=np.float64).ravel()
    if values.size == 0:
        return dict.fromkeys(("mean", "std", "min", "max", "median", "p95"), float("nan"))
    return {
        "mean": float(values.mean()),
        "std": float(values.std()),
        "min": float(values.min()),
        "max": float(values.max()),
        "median": float(np.median(values)),
        "p95": float(np.percentile(values, 95)),
    }
