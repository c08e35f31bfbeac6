"""Markdown reports with matplotlib PNG plots: box plots per condition, error over time, timing.

Every plot states its sample counts (``n=`` in its tick labels or legend). Plots of values
that span more than :data:`LOG_AXIS_DECADES` decades get a log y-axis, and series or groups
with equal values are drawn once, labelled with all their names; the caption under the plot
says which of these happened.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, TypeVar

import matplotlib

matplotlib.use("Agg")  # headless: reports are written on servers and CI
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from manipercept.core.files import atomic_path, atomic_write_text  # noqa: E402

T = TypeVar("T")

LOG_AXIS_DECADES = 2.0
"""A plot whose positive values span more than this many decades (max / min > 10**this) gets a log y-axis."""


def format_number(value) -> str:
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        if math.isnan(value):
            return "—"
        magnitude = np.abs(value)  # same type as value (numpy's stubs type abs() of a scalar as object)
        if magnitude != 0 and (magnitude < 1e-2 or magnitude >= 1e5):
            return f"{value:.3g}"
        return f"{value:.3f}" if magnitude < 10 else f"{value:.1f}"
    return str(value)


def markdown_table(headers: Sequence[str], rows: Sequence[Sequence]) -> str:
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(format_number(cell) for cell in row) + " |" for row in rows]
    return "\n".join(lines)


@dataclass(frozen=True)
class Target:
    """The bound a headline figure should meet: ``value <= bound`` or ``value >= bound``.

    Attributes:
        sense: "<=" (at most, errors and times) or ">=" (at least, rates).
        bound: the bound, in the metric's unit.
        unit: the unit, for display ("mm", "rad", ""); the metric key names it too.
    """

    sense: Literal["<=", ">="]
    bound: float
    unit: str = ""

    def met(self, value: float) -> bool:
        """Whether ``value`` meets the target; NaN (nothing measured) does not."""
        if math.isnan(value):
            return False
        return value <= self.bound if self.sense == "<=" else value >= self.bound

    def __str__(self) -> str:
        return f"{self.sense} {self.bound:g} {self.unit}".rstrip()


Headline = tuple[str, Target | None, str]
"""A row of the printed results table: metric key, its target (None: none), reference text (the paper's figure)."""


class Report:
    """Builds report.md and its plots in a run folder."""

    def __init__(self, out_dir: str | Path, title: str) -> None:
        self.out_dir = Path(out_dir)
        self.parts = [f"# {title}\n"]

    def heading(self, text: str, level: int = 2) -> None:
        self.parts.append(f"{'#' * level} {text}\n")

    def text(self, text: str) -> None:
        self.parts.append(text.strip() + "\n")

    def table(self, headers: Sequence[str], rows: Sequence[Sequence]) -> None:
        self.parts.append(markdown_table(headers, rows) + "\n")

    def box_plot(self, name: str, groups: Mapping[str, Sequence[float]], ylabel: str, title: str,
                 notes: Sequence[str] = ()) -> None:
        """One box per condition (view, method, class count ...) of its finite values, their count under its label.

        Args:
            notes: sentences for the caption (what was left out, and why).
        """
        arrays = {label: np.asarray(values, dtype=float) for label, values in groups.items()}
        kept, empty_notes = drop_empty({label: values[np.isfinite(values)] for label, values in arrays.items()},
                                       lambda values: values)
        if not kept:
            self.text(f"*{title}: no data.*")
            return
        merged, merge_notes = merge_identical(kept, lambda values: values)
        fig, ax = plt.subplots(figsize=(max(6.4, 1.1 * len(merged)), 3.6))  # room for each group's label
        ax.boxplot(list(merged.values()), tick_labels=[f"{label}\nn={len(values)}" for label, values in merged.items()])
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.grid(axis="y", alpha=0.3)
        scale_notes = fit_y_scale(ax, merged.values())
        self.figure(name, fig, title, [*notes, *empty_notes, *merge_notes, *scale_notes])

    def time_plot(self, name: str, series: Mapping[str, tuple[Sequence[float], Sequence[float]]], ylabel: str,
                  title: str, events: Mapping[str, float] | None = None) -> None:
        """Values over time, one line per series (n = its finite values), with vertical lines at named events."""
        arrays = {label: (np.asarray(t, dtype=float), np.asarray(values, dtype=float))
                  for label, (t, values) in series.items()}
        kept, notes = drop_empty(arrays, lambda item: item[1])
        if not kept:
            self.text(f"*{title}: no data.*")
            return
        merged, merge_notes = merge_identical(kept, np.concatenate)
        notes += merge_notes
        fig, ax = plt.subplots(figsize=(7.2, 3.6))
        for label, (t, values) in merged.items():
            ax.plot(t, values, label=f"{label} (n={np.count_nonzero(np.isfinite(values))})", linewidth=1)
        notes += fit_y_scale(ax, [values for _, values in merged.values()])
        for label, at in (events or {}).items():
            ax.axvline(at, color="grey", linestyle=":", linewidth=0.8)
            ax.text(at, ax.get_ylim()[1], label, rotation=90, va="top", fontsize=7)
        ax.set_xlabel("time [s]")
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        self.figure(name, fig, title, notes)

    def timing_plot(self, name: str, stage_samples_ms: Mapping[str, Sequence[float]], title: str = "Stage timing",
                    warmup: int = 1, warmup_note: str = "") -> None:
        """Box plot of times per stage without each stage's first ``warmup`` samples.

        Args:
            warmup: samples dropped at the start of each stage (a first call compiles numba's
                kernels and loads Open3D's code); the caption says how many.
            warmup_note: what the dropped samples are, or why none are dropped.
        """
        kept = {stage: list(samples)[warmup:] for stage, samples in stage_samples_ms.items()}
        first = "sample" if warmup == 1 else f"{warmup} samples"
        took = ", ".join(f"{stage} {format_number(float(np.max(samples[:warmup])))} ms"
                         for stage, samples in stage_samples_ms.items() if len(samples) and warmup)
        dropped = (f"Left out: the first {first} of each series (warm-up, up to: {took})." if took
                   else "No sample is left out.")
        self.box_plot(name, kept, "time [ms]", title, [f"{dropped} {warmup_note}".strip()])

    def figure(self, name: str, fig, title: str, notes: Sequence[str] = ()) -> None:
        """Saves a matplotlib figure as plots/NAME.png and links it in the report, ``notes`` as its caption."""
        fig.tight_layout()
        relative = Path("plots") / f"{name}.png"
        with atomic_path(self.out_dir / relative) as tmp:
            fig.savefig(tmp, dpi=110, format="png")
        plt.close(fig)
        self.parts.append(f"![{title}]({relative.as_posix()})\n")
        if notes:
            self.parts.append(f"*{' '.join(notes)}*\n")

    def write(self) -> Path:
        return atomic_write_text(self.out_dir / "report.md", "\n".join(self.parts))


def drop_empty(series: Mapping[str, T], values_of: Callable[[T], np.ndarray]) -> tuple[dict[str, T], list[str]]:
    """``series`` without those that have no finite value, and a caption note naming them."""
    kept = {label: item for label, item in series.items() if np.isfinite(values_of(item)).any()}
    empty = [repr(label) for label in series if label not in kept]
    return kept, [f"No values: {', '.join(empty)}."] if empty else []


def merge_identical(series: Mapping[str, T], values_of: Callable[[T], object]) -> tuple[dict[str, T], list[str]]:
    """``series`` with each set of equal ones kept once under the label "a = b", and a caption note per set.

    Args:
        series: label -> series (arrays, or tuples of arrays).
        values_of: one array of a series' values, compared with ``np.array_equal`` (NaNs equal).
    """
    merged: dict[str, T] = {}
    labels: dict[str, list[str]] = {}
    for label, item in series.items():
        values = np.asarray(values_of(item), dtype=float)
        same = next((first for first, kept in merged.items()
                     if np.array_equal(np.asarray(values_of(kept), dtype=float), values, equal_nan=True)), None)
        if same is None:
            merged[label], labels[label] = item, [label]
        else:
            labels[same].append(label)
    notes = [f"{' and '.join(repr(n) for n in names)} are identical, drawn once."
             for names in labels.values() if len(names) > 1]
    return {" = ".join(labels[label]): item for label, item in merged.items()}, notes


def fit_y_scale(ax, values: Iterable[np.ndarray]) -> list[str]:
    """A log y-axis where the positive finite values span more than :data:`LOG_AXIS_DECADES` decades.

    Returns:
        The caption note ([] for a linear axis); values <= 0 cannot be drawn on a log axis, and
        the note counts them.
    """
    flat = np.concatenate([np.ravel(v) for v in values] or [np.empty(0)])
    finite = flat[np.isfinite(flat)]
    positive = finite[finite > 0]
    if not len(positive) or positive.max() <= positive.min() * 10**LOG_AXIS_DECADES:
        return []
    ax.set_yscale("log")
    hidden = len(finite) - len(positive)
    return [f"Log axis: the values span {np.log10(positive.max() / positive.min()):.1f} decades"
            + (f"; {hidden} value(s) <= 0 are not drawn." if hidden else ".")]
