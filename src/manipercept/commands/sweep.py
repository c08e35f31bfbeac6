"""``manipercept sweep``: a scenario over a cartesian grid of config values, one run folder per point."""

from __future__ import annotations

import argparse
from pathlib import Path

from manipercept.commands.run import seed
from manipercept.commands.worker_options import add_worker_options, workers_of


def add_parser(commands: argparse._SubParsersAction) -> None:
    """Adds ``sweep`` to the CLI's subcommands."""
    sweep = commands.add_parser(
        "sweep", help="evaluate a scenario over a grid of config values; one run folder per point + summary",
        description="Evaluates a simulated scenario at every point of a cartesian grid of config values (--grid, "
                    "the keys of --set): one run folder per point, named by its values, all points' episodes run "
                    "together on --jobs processes or a Ray cluster; then DIR/summary.md, DIR/summary.csv (a row "
                    "per point: its values and the headline metrics) and DIR/METRIC.png, each headline metric "
                    "against the swept keys (docs/scale-out.md).",
        epilog="examples:\n"
               "  manipercept sweep tabletop --grid scene.views=1,2,4 --grid detector=oracle,geometric \\\n"
               "      --episodes 3 --out runs/sweep --jobs 2\n"
               "  manipercept sweep pellet-bin --grid pipeline.voxel_size=0.001,0.002 --episodes 20 --ray auto "
               "--out runs/pb")
    sweep.add_argument("scenario", help="scenario name, see `manipercept eval --list`")
    sweep.add_argument("--grid", action="append", default=[], required=True, metavar="KEY=V1,V2",
                       help="a swept config key and its values, comma-separated (a tuple value in JSON brackets); "
                            "repeatable, the points are every combination")
    sweep.add_argument("--episodes", type=int, default=5, metavar="N", help="episodes per point")
    sweep.add_argument("--seed", type=seed, default=0, metavar="S",
                       help="random seed of every point (the same episodes' worlds at each point)")
    sweep.add_argument("--out", type=Path, required=True, metavar="DIR", help="sweep folder to write")
    existing = sweep.add_mutually_exclusive_group()
    existing.add_argument("--overwrite", action="store_true", help="replace the sweep already in --out")
    existing.add_argument("--resume", action="store_true",
                          help="continue the sweep in --out: keep each point's finished episodes, run the others")
    sweep.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                       help="override a config field at every point (repeatable)")
    sweep.add_argument("--no-record", action="store_true", help="skip the points' rerun recordings")
    add_worker_options(sweep, "episodes")
    sweep.set_defaults(command=cmd_sweep)


def cmd_sweep(args: argparse.Namespace) -> int:
    from manipercept.commands.run import _experiment
    from manipercept.errors import InputError
    from manipercept.experiments.base import check_run_folder
    from manipercept.experiments.sweep import grid_points, parse_grid, run_sweep, summary_table

    experiment = _experiment(args.scenario)
    if args.episodes < 1:
        raise InputError("--episodes", f"must be at least 1, got {args.episodes}")
    mode = "overwrite" if args.overwrite else "resume" if args.resume else "new"
    check_run_folder(args.out, mode, "sweep", "sweep.json")
    grid = parse_grid(args.grid)
    points = grid_points(experiment, experiment.default_config(), args.set, grid, args.out)
    workers = workers_of(args)
    results = run_sweep(experiment, points, grid, args.episodes, args.seed, args.out, workers, mode,
                        record=not args.no_record)
    print(summary_table(args.out))
    print(f"\nsweep folder: {args.out} (summary.md, summary.csv, a plot per headline metric, a run folder per point)")
    return results[0].exit_code
