"""Per-stage timing with perf_counter_ns, summarised like the runtime table of seed 000."""

from __future__ import annotations

import time
from collections import defaultdict
from contextlib import contextmanager

from manipercept.core.stats import summary


class StageTimer:
    """Collects durations per named stage; one instance per pipeline run.

    Usage::

        with timer.stage("segment"):
            patches = segment(frame)
    """

    def __init__(self) -> None:
        self.samples_ms: dict[str, list[float]] = defaultdict(list)

    @contextmanager
    def stage(self, name: str):
        start = time.perf_counter_ns()
        try:
            yield
        finally:
            self.samples_ms[name].append((time.perf_counter_ns() - start) / 1e6)

    def add(self, name: str, milliseconds: float) -> None:
        self.samples_ms[name].append(milliseconds)

    def stats(self) -> dict[str, dict[str, float]]:
        """{stage: mean/std/min/max/median/p95 in ms, plus count}."""
        return {name: {**summary(values), "count": len(values)} for name, values in self.samples_ms.items()}
