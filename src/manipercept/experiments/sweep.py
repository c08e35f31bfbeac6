"""A parameter sweep: one run per point of a cartesian grid of ``--set`` values, all points'
episodes on one pool together, and a summary of the headline metrics against the swept keys.

The sweep folder holds ``sweep.json`` (the grid, written first), a run folder per point named
by its values (``scene.views=2,detector=oracle``), ``summary.md``, ``summary.csv`` and a plot
``METRIC.png`` of each headline metric.
"""

from __future__ import annotations

import csv
import io
import itertools
import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from manipercept.core.config import apply_overrides
from manipercept.core.files import atomic_path, atomic_write_json, atomic_write_text
from manipercept.core.parallel import Workers
from manipercept.errors import InputError
from manipercept.eval.report import format_number, markdown_table
from manipercept.experiments.base import (
    RUN_MODES,
    Experiment,
    RunResult,
    RunSpec,
    check_run_folder,
    log_to_stderr,
    run_all,
)


@dataclass(frozen=True)
class GridPoint:
    """One point of a sweep: its ``(key, value text)`` pairs, its configuration and run folder."""

    values: tuple[tuple[str, str], ...]
    config: Any
    out_dir: Path


def parse_grid(texts: Sequence[str]) -> dict[str, list[str]]:
    """``--grid KEY=V1,V2`` options as key -> value texts (a tuple value takes JSON: ``[1, 2]``
    is not split, so ``--grid scene.area=[0.2,0.1],[0.3,0.2]`` has two values).

    Raises:
        InputError: (source ``--grid``) no ``=``, no value, a value given twice, or a key given twice.
    """
    grid: dict[str, list[str]] = {}
    for text in texts:
        key, sep, values_text = text.partition("=")
        key = key.strip()
        values = [value.strip() for value in re.split(r",(?![^\[{]*[\]}])", values_text)]  # commas outside [] {}
        if not sep or not key or not all(values):
            raise InputError(f"--grid {text}", "expected KEY=VALUE1,VALUE2,...")
        if key in grid:
            raise InputError(f"--grid {key}", "given twice; give all its values in one --grid")
        if len(set(values)) < len(values):
            raise InputError(f"--grid {key}", "names a value twice")
        grid[key] = values
    return grid


def grid_points(experiment: Experiment, base: Any, overrides: Sequence[str], grid: dict[str, list[str]],
                out_dir: Path) -> list[GridPoint]:
    """Every point of ``grid`` (the first key varies slowest) on ``base`` with ``overrides``.

    Raises:
        InputError: (source ``--grid KEY``) an unknown or derived key, a key also in ``--set``,
            or a value the field does not take; before anything runs.
    """
    apply_overrides(base, list(overrides), experiment.derived_keys)  # a bad --set is named as such
    set_keys = {override.partition("=")[0].strip() for override in overrides}
    for key, texts in grid.items():
        if key in set_keys:
            raise InputError(f"--grid {key}", "is also given to --set")
        for value in texts:
            try:
                apply_overrides(base, [*overrides, f"{key}={value}"], experiment.derived_keys)
            except InputError as error:
                raise InputError(f"--grid {key}", f"{value!r}: {error.problem}") from None
    points = []
    for combination in itertools.product(*grid.values()):
        values = tuple(zip(grid, combination))
        try:
            config = apply_overrides(base, [*overrides, *(f"{key}={value}" for key, value in values)],
                                     experiment.derived_keys)
        except InputError as error:  # a rule between two swept fields
            raise InputError("--grid", f"point {point_name(values)}: {error}") from None
        points.append(GridPoint(values, config, out_dir / point_name(values)))
    return points


def point_name(values: Sequence[tuple[str, str]]) -> str:
    """A point's folder name, ``key=value,key=value``, with other characters than letters,
    digits and ``._=,+-`` replaced by ``_``."""
    return re.sub(r"[^A-Za-z0-9._=,+-]", "_", ",".join(f"{key}={value}" for key, value in values))


def run_sweep(experiment: Experiment, points: list[GridPoint], grid: dict[str, list[str]], episodes: int,
              seed: int, out_dir: Path, workers: Workers = Workers(), mode: str = "new", record: bool = True,
              log: Callable[[str], None] = log_to_stderr) -> list[RunResult]:
    """Runs every point (:func:`run_all`: their episodes on one pool together) into ``out_dir``
    and writes the summary, also of a sweep ended by an interrupt (the finished episodes).

    Raises:
        InputError: ``out_dir`` or a point's run folder is refused (:func:`check_run_folder`,
            ``check_run_folder``).
    """
    assert mode in RUN_MODES
    check_run_folder(out_dir, mode, "sweep", "sweep.json")
    specs = [RunSpec(experiment, point.config, episodes, seed, point.out_dir, record, mode) for point in points]
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out_dir / "sweep.json", {"scenario": experiment.name, "grid": grid, "episodes": episodes,
                                               "seed": seed, "points": [point.out_dir.name for point in points]})
    results = run_all(specs, log, workers)
    write_summary(experiment, points, results, out_dir)
    return results


def write_summary(experiment: Experiment, points: list[GridPoint], results: list[RunResult], out_dir: Path) -> None:
    """``summary.csv`` and ``summary.md`` (a row per point: its values, episodes, the headline
    metrics) and ``METRIC.png`` per headline metric against the swept keys."""
    keys = [key for key, _ in points[0].values]
    metrics = list(dict.fromkeys(key for result in results for key, _, _ in experiment.headline(result.metrics)))
    rows: list[list[Any]] = [[value for _, value in point.values] + [result.episodes_done] +
            [_number(result.metrics.get(metric)) for metric in metrics] for point, result in zip(points, results)]
    headers = [*keys, "episodes", *metrics]
    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(headers)
    writer.writerows([cell if not (isinstance(cell, float) and math.isnan(cell)) else "" for cell in row]
                     for row in rows)
    atomic_write_text(out_dir / "summary.csv", text.getvalue())
    plots = [_plot(out_dir, metric, keys, points, [float(row[len(keys) + 1 + i]) for row in rows])
             for i, metric in enumerate(metrics)]
    atomic_write_text(out_dir / "summary.md", "\n".join([
        f"# Sweep of {experiment.name}: {experiment.summary}", "",
        f"{len(points)} point(s) over {', '.join(keys)}; each point's run folder is named by its values. "
        "Empty cells (—): the metric has no value.", "",
        markdown_table(headers, rows), "",
        *(f"![{metric}]({plot})\n" for metric, plot in zip(metrics, plots) if plot)]))


def summary_table(out_dir: Path) -> str:
    """``summary.csv`` as aligned columns, numbers rounded, for the terminal."""
    rows = [[format_number(float(cell)) if "." in cell and _is_number(cell) else cell or "—" for cell in row]
            for row in csv.reader(io.StringIO((out_dir / "summary.csv").read_text()))]
    widths = [max(len(row[column]) for row in rows) for column in range(len(rows[0]))]
    return "\n".join("  ".join(cell.ljust(width) for cell, width in zip(row, widths)).rstrip() for row in rows)


def _number(value: Any) -> float:
    """A metric as ``metrics.json`` holds it (a count stays an integer); None (no value) is NaN."""
    return math.nan if value is None else value


def _plot(out_dir: Path, metric: str, keys: list[str], points: list[GridPoint], values: list[float]) -> str:
    """``METRIC.png``: the metric against the first key, one line per value of the other keys;
    its file name, or "" when no point has a value."""
    if all(math.isnan(value) for value in values):
        return ""
    import matplotlib.pyplot as plt  # headless: eval.report chose the Agg backend

    xs = list(dict.fromkeys(dict(point.values)[keys[0]] for point in points))
    numeric = all(_is_number(x) for x in xs)
    lines: dict[tuple[tuple[str, str], ...], dict[str, float]] = {}
    for point, value in zip(points, values):
        lines.setdefault(point.values[1:], {})[point.values[0][1]] = value
    fig, ax = plt.subplots(figsize=(6, 4))
    for others, by_x in lines.items():
        positions = [float(x) if numeric else xs.index(x) for x in by_x]
        label = ", ".join(f"{key}={value}" for key, value in others) or None
        ax.plot(positions, list(by_x.values()), marker="o", label=label)
    if not numeric:
        ax.set_xticks(range(len(xs)), xs)
    ax.set_xlabel(keys[0])
    ax.set_ylabel(metric)
    ax.grid(alpha=0.3)
    if len(lines) > 1:
        ax.legend(fontsize="small")
    fig.tight_layout()
    name = re.sub(r"[^A-Za-z0-9._-]", "_", metric) + ".png"
    with atomic_path(out_dir / name) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return name


def _is_number(text: str) -> bool:
    try:
        return math.isfinite(float(text))
    except ValueError:
        return False
