"""``manipercept bench``: our stages against the code a user would otherwise write, same run.

Each benchmark prepares its inputs first (untimed, from fixed seeds named in its module),
then alternates the two implementations over the same inputs ``repeats`` times
(:func:`manipercept.bench.timing.time_interleaved`) and reports medians and the speed ratio
(baseline / ours, > 1 means ours is faster). One module per benchmark; heavy imports (Open3D,
OpenCV) stay inside the functions.
"""

from __future__ import annotations

import os
import platform
from collections.abc import Callable
from pathlib import Path

from manipercept.bench.calibration import bench_calibration
from manipercept.bench.geometric import bench_geometric
from manipercept.bench.kitchen_fronts import bench_kitchen_fronts
from manipercept.bench.pellet_bin import bench_pellet_bin
from manipercept.bench.rail_block import bench_rail_block
from manipercept.bench.stereo import bench_stereo
from manipercept.bench.tabletop import bench_obb, bench_tabletop
from manipercept.bench.turntable import bench_turntable
from manipercept.core.files import atomic_write_json, check_output_folder
from manipercept.core.progress import Progress
from manipercept.errors import InputError

__all__ = ["BENCHMARKS", "run_benchmarks"]

BENCHMARKS: dict[str, Callable[[int], dict]] = {"tabletop": bench_tabletop, "obb": bench_obb,
                                                "rail-block": bench_rail_block, "stereo": bench_stereo,
                                                "pellet-bin": bench_pellet_bin, "calibration": bench_calibration,
                                                "geometric": bench_geometric, "turntable": bench_turntable,
                                                "kitchen-fronts": bench_kitchen_fronts}


def run_benchmarks(names: list[str], out_dir: Path, repeats: int) -> dict:
    """Runs the named benchmarks (all when ``names`` is empty), prints a line per comparison.

    Args:
        names: keys of :data:`BENCHMARKS`.
        out_dir: ``bench.json`` (machine, then each benchmark's result) is written there.
        repeats: timed calls of each side.

    Returns:
        What ``bench.json`` holds.

    Raises:
        InputError: a name is not a benchmark, ``repeats`` is below 1, or ``out_dir`` cannot
            be written; before any benchmark runs.
    """
    unknown = [name for name in names if name not in BENCHMARKS]
    if unknown:
        raise InputError("bench", f"unknown benchmark{'s' if len(unknown) > 1 else ''} "
                                  f"{', '.join(map(repr, unknown))}; choose from {', '.join(BENCHMARKS)}")
    if repeats < 1:
        raise InputError("--repeats", f"must be at least 1, got {repeats}")
    check_output_folder(out_dir, "--out")
    import open3d as o3d

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)  # baselines warn on degenerate boxes
    results = {"machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "repeats": repeats}}
    chosen = names or list(BENCHMARKS)
    progress = Progress(len(chosen), "bench", every_s=0.0)
    for name in chosen:
        result = BENCHMARKS[name](repeats)
        results[name] = result
        progress.step(f"{name} done")
        # A benchmark gives one comparison, or several by name (e.g. stereo: position, dense).
        parts = {name: result} if "ours_ms" in result else {f"{name}.{key}": value for key, value in result.items()
                                                            if isinstance(value, dict) and "ours_ms" in value}
        for label, part in parts.items():
            print(f"{label:16s} ours {part['ours_ms']['median']:9.2f} ms   "
                  f"baseline {part['baseline_ms']['median']:9.2f} ms"
                  f"   speedup x{part['speedup']:.2f}   ({part['what']})")
    atomic_write_json(out_dir / "bench.json", results)
    print(f"written: {out_dir / 'bench.json'}")
    return results
