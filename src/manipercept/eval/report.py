"""Markdown reports with matplotlib PNG plots: box plots per condition, error over time, timing."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: reports are written on servers and CI
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from manipercept.core.files import atomic_path, atomic_write_text  # noqa: E402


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

    def box_plot(self, name: str, groups: Mapping[str, Sequence[float]], ylabel: str, title: str) -> None:
        """One box per condition (view, method, class count ...)."""
        labels = [label for label, values in groups.items() if len(values)]
        if not labels:
            self.text(f"*{title}: no data.*")
            return
        fig, ax = plt.subplots(figsize=(6.4, 3.6))
        ax.boxplot([np.asarray(groups[label], dtype=float) for label in labels], tick_labels=labels)
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.grid(axis="y", alpha=0.3)
        self.figure(name, fig, title)

    def time_plot(self, name: str, series: Mapping[str, tuple[Sequence[float], Sequence[float]]], ylabel: str,
                  title: str, events: Mapping[str, float] | None = None) -> None:
        """Values over time, one line per series, with vertical lines at named events."""
        fig, ax = plt.subplots(figsize=(7.2, 3.6))
        for label, (t, values) in series.items():
            ax.plot(t, values, label=label, linewidth=1)
        for label, at in (events or {}).items():
            ax.axvline(at, color="grey", linestyle=":", linewidth=0.8)
            ax.text(at, ax.get_ylim()[1], label, rotation=90, va="top", fontsize=7)
        ax.set_xlabel("time [s]")
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.grid(alpha=0.3)
        if len(series) > 1:
            ax.legend(fontsize=8)
        self.figure(name, fig, title)

    def timing_plot(
        self, name: str, stage_samples_ms: Mapping[str, Sequence[float]], title: str = "Stage timing"
    ) -> None:
        self.box_plot(name, stage_samples_ms, "time [ms]", title)

    def figure(self, name: str, fig, title: str) -> None:
        """Saves a matplotlib figure as plots/NAME.png and links it in the report."""
        fig.tight_layout()
        relative = Path("plots") / f"{name}.png"
        with atomic_path(self.out_dir / relative) as tmp:
            fig.savefig(tmp, dpi=110, format="png")
        plt.close(fig)
        self.parts.append(f"![{title}]({relative.as_posix()})\n")

    def write(self) -> Path:
        return atomic_write_text(self.out_dir / "report.md", "\n".join(self.parts))
