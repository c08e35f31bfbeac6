"""``manipercept report``: a run folder's metrics and report rebuilt from its episodes."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(commands: argparse._SubParsersAction) -> None:
    """Adds ``report`` to the CLI's subcommands."""
    report = commands.add_parser(
        "report", help="rebuild metrics.json and report.md (with plots) of a run folder from its episodes.jsonl",
        description="Rebuilds metrics.json, report.md and plots of an eval or demo run folder from its "
                    "config.json and episodes.jsonl, e.g. after a run was killed.",
        epilog="example:\n  manipercept report runs/demo/tabletop")
    report.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="the run folder (eval --out)")
    report.set_defaults(command=cmd_report)


def cmd_report(args: argparse.Namespace) -> int:
    from manipercept.core.files import check_output_folder, read_json_object
    from manipercept.errors import InputError
    from manipercept.experiments import registry
    from manipercept.experiments.base import headline_table, rebuild_results

    if not args.run_dir.is_dir():
        raise InputError(args.run_dir, "not a folder (expected a run folder of eval or demo)")
    check_output_folder(args.run_dir, "RUN_DIR")
    config_path = args.run_dir / "config.json"
    scenario = read_json_object(config_path, "a run's configuration (a JSON object)").get("scenario")
    experiments = registry()
    if scenario not in experiments:
        raise InputError(config_path, f"names no known scenario ({scenario!r}); expected one of "
                                      f"{', '.join(experiments)}")
    experiment = experiments[scenario]
    result = rebuild_results(experiment, args.run_dir)
    print(headline_table(experiment, result.metrics))
    print(f"\nrebuilt from {result.episodes_done} episode(s): {args.run_dir / 'metrics.json'}, "
          f"{args.run_dir / 'report.md'}")
    return 0
