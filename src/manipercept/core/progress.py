"""Progress of long commands on stderr, with the time left estimated from the mean step time."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable


def _to_stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def duration(seconds: float) -> str:
    """A time as people say it: '40 s', '3 min 20 s', '2 h 5 min'."""
    seconds = round(seconds)
    if seconds < 90:
        return f"{seconds} s"
    if seconds < 3600:
        return f"{seconds // 60} min {seconds % 60} s"
    return f"{seconds // 3600} h {seconds % 3600 // 60} min"


class Progress:
    """Counts the steps of a long job and says how far it is and about how long is left.

    Args:
        total: steps the job has.
        label: the line's prefix, e.g. ``centroids``.
        log: where the lines go (stderr by default).
        every_s: the least time between two lines (the last step is always said).
    """

    def __init__(self, total: int, label: str, log: Callable[[str], None] = _to_stderr, every_s: float = 2.0):
        self.total, self.label, self.log, self.every_s = total, label, log, every_s
        self.done = 0
        self._started = time.perf_counter()
        self._said = self._started  # a job shorter than every_s says nothing
        self._spoken = False

    def time_left(self) -> str:
        """', about 3 min 20 s left' after the first step while steps remain, else ''."""
        if not 0 < self.done < self.total:
            return ""
        elapsed = time.perf_counter() - self._started
        return f", about {duration(elapsed / self.done * (self.total - self.done))} left"

    def step(self, what: str = "") -> None:
        """One step done; says so when ``every_s`` has passed since the last line, and at the end
        of a job that said something before."""
        self.done += 1
        now = time.perf_counter()
        if now - self._said >= self.every_s or (self.done == self.total and self._spoken):
            self._said, self._spoken = now, True
            self.log(f"[{self.label}] {self.done}/{self.total}{' ' + what if what else ''}{self.time_left()}")
