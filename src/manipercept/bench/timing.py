"""The one timing loop of ``manipercept bench``: ours and a baseline, interleaved, same inputs.

Both sides are called once to warm caches and lazy initialisation (numba, Open3D), then
alternately ``repeats`` times, ours first; medians of interleaved runs are what we compare,
since the machine is shared. Wall-clock ``perf_counter_ns`` on one thread unless the sides
time themselves (a pipeline whose StageTimer counts only some of its stages). No seed: the
sides run on inputs prepared before timing.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from manipercept.core.stats import summary


def time_interleaved(ours: Callable[[], object], baseline: Callable[[], object], repeats: int,
                     self_timed: bool = False) -> dict:
    """Times ``ours`` against ``baseline``.

    Args:
        ours: our implementation, on inputs prepared before.
        baseline: the code a user would otherwise write, on the same inputs.
        repeats: timed calls of each side.
        self_timed: each side returns its own measured milliseconds (float) instead of being
            timed by its wall time here.

    Returns:
        {"ours_ms": summary, "baseline_ms": summary, "speedup": baseline median / ours median
        (> 1: ours is faster)}.
    """
    ours(), baseline()  # warm caches and lazy initialisation
    ours_ms: list[float] = []
    baseline_ms: list[float] = []
    for _ in range(repeats):
        for side, samples in ((ours, ours_ms), (baseline, baseline_ms)):
            if self_timed:
                samples.append(float(side()))  # type: ignore[arg-type]  # a self-timed side returns its ms
            else:
                start = time.perf_counter_ns()
                side()
                samples.append((time.perf_counter_ns() - start) / 1e6)
    ours_stats, baseline_stats = summary(ours_ms), summary(baseline_ms)
    return {"ours_ms": ours_stats, "baseline_ms": baseline_stats,
            "speedup": baseline_stats["median"] / ours_stats["median"]}
