"""Pairing two streams of time stamps, by TUM RGB-D's ``associate.py`` rule."""

from __future__ import annotations

import numpy as np


def associate(stamps_a: np.ndarray, stamps_b: np.ndarray, max_difference: float = 0.02) -> list[tuple[int, int]]:
    """Pairs stamps of two streams one-to-one, closest pairs first.

    Every pair closer than ``max_difference`` (strictly) is a candidate; candidates are
    taken in order of increasing difference, skipping stamps already used. This is the
    rule of TUM RGB-D's ``associate.py``.

    Args:
        stamps_a: (N,) seconds.
        stamps_b: (M,) seconds.
        max_difference: largest accepted difference in seconds.

    Returns:
        (index in a, index in b) pairs sorted by index in a.
    """
    a = np.asarray(stamps_a, dtype=np.float64)
    b = np.asarray(stamps_b, dtype=np.float64)
    order_b = np.argsort(b, kind="stable")
    sorted_b = b[order_b]
    # Candidates of each a lie in a window of sorted b.
    lo = np.searchsorted(sorted_b, a - max_difference, side="left")
    hi = np.searchsorted(sorted_b, a + max_difference, side="right")
    counts = hi - lo
    index_a = np.repeat(np.arange(len(a)), counts)
    rank_in_window = np.arange(len(index_a)) - np.repeat(np.cumsum(counts) - counts, counts)
    index_b = order_b[lo[index_a] + rank_in_window]
    difference = np.abs(a[index_a] - b[index_b])
    keep = difference < max_difference
    index_a, index_b, difference = index_a[keep], index_b[keep], difference[keep]

    used_a, used_b = set(), set()
    pairs = []
    for k in np.lexsort((index_b, index_a, difference)):
        i, j = int(index_a[k]), int(index_b[k])
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            pairs.append((i, j))
    return sorted(pairs)
