"""``manipercept demo``, ``eval`` and ``bench``: simulated scenarios end to end, and timings."""

from __future__ import annotations

import argparse
import json
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from manipercept.core.config import ConfigField

# The demo's tour: scenario -> episodes (a rail-block episode is 480 frames, about 3 minutes;
# conveyor-stereo calibrates its 2048 px pair first, about 2 minutes, then ~7 s an episode).
DEMO_SCENARIOS = {"tabletop": 2, "rail-block": 1, "conveyor-stereo": 2}


def add_parsers(commands: argparse._SubParsersAction) -> None:
    """Adds ``demo``, ``eval`` and ``bench`` to the CLI's subcommands."""
    demo = commands.add_parser("demo", help="run a simulated scenario end to end and print its results")
    demo.add_argument("scenario", nargs="?", help="scenario name (default: a tour of every scenario)")
    demo.add_argument("--episodes", type=int, help="episodes per scenario (default: the tour's)")
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--out", type=Path, default=Path("runs/demo"))
    demo.set_defaults(command=cmd_demo)

    evaluate = commands.add_parser("eval", help="evaluate a scenario over episodes; writes metrics.json and report.md")
    evaluate.add_argument("scenario", nargs="?")
    evaluate.add_argument("--list", action="store_true", help="name the scenarios and exit")
    evaluate.add_argument("--episodes", type=int, default=5)
    evaluate.add_argument("--seed", type=int, default=0)
    evaluate.add_argument("--out", type=Path)
    evaluate.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                          help="override a config field, e.g. --set scene.views=2 (repeatable)")
    evaluate.add_argument("--print-config", action="store_true", help="print the resolved config as JSON and exit")
    evaluate.add_argument("--fields", action="store_true",
                          help="list every --set key with its type, default and allowed range or choices, and exit "
                               "(also with --print-config)")
    evaluate.add_argument("--no-record", action="store_true", help="skip the rerun recording")
    evaluate.add_argument("--jobs", type=int, default=1,
                          help="episodes run at once, one process each (same results; timings share the cores)")
    evaluate.set_defaults(command=cmd_eval)

    bench = commands.add_parser("bench", help="time stages against baseline implementations, same run")
    bench.add_argument("names", nargs="*", help="benchmarks to run (default: all)")
    bench.add_argument("--out", type=Path, default=Path("runs/bench"))
    bench.add_argument("--repeats", type=int, default=5)
    bench.set_defaults(command=cmd_bench)


def _experiment(name: str | None):
    from manipercept.errors import InputError
    from manipercept.experiments import registry

    experiments = registry()
    if name not in experiments:
        raise InputError("scenario", f"unknown scenario {name!r}; choose from {', '.join(experiments)}")
    return experiments[name]


def cmd_eval(args: argparse.Namespace) -> int:
    from manipercept.core.config import apply_overrides, config_fields, to_dict
    from manipercept.errors import InputError
    from manipercept.experiments import registry
    from manipercept.experiments.base import headline_table, run

    if args.list:
        for name, experiment in registry().items():
            print(f"{name:20s} {experiment.summary}")
        return 0
    experiment = _experiment(args.scenario)
    config = apply_overrides(experiment.default_config(), args.set, experiment.derived_keys)
    if args.fields:
        print(_fields_table(config_fields(config), experiment.derived_keys))
        return 0
    if args.print_config:
        print(json.dumps(to_dict(experiment.resolve_config(config)), indent=2))
        return 0
    if args.out is None:
        raise InputError("--out", "eval needs an output folder")
    if args.episodes < 1:
        raise InputError("--episodes", "must be at least 1")
    if args.jobs < 1:
        raise InputError("--jobs", "must be at least 1")
    result = run(experiment, config, args.episodes, args.seed, args.out, record=not args.no_record, jobs=args.jobs)
    print(headline_table(experiment, result.metrics))
    print(f"\nrun folder: {result.out_dir}")
    return 130 if result.interrupted else 0


def _fields_table(fields: list[ConfigField], derived_keys: Mapping[str, str]) -> str:
    """One row per config field: key, type, default (JSON) and what it may hold."""
    rows = [("key", "type", "default", "allowed")]
    for f in fields:
        source = next((source for key, source in derived_keys.items()
                       if f.key == key or f.key.startswith(key + ".")), None)
        allowed = f.allowed() if source is None else f"derived from {source}, cannot be set"
        rows.append((f.key, f.type, json.dumps(f.default), allowed))
    widths = [max(len(row[i]) for row in rows) for i in range(3)]
    return "\n".join("  ".join(cell.ljust(width) for cell, width in zip(row[:3], widths)) + "  " + row[3]
                     for row in rows)


def cmd_demo(args: argparse.Namespace) -> int:
    from manipercept.experiments.base import headline_table, run

    names = [args.scenario] if args.scenario else list(DEMO_SCENARIOS)
    for name in names:
        experiment = _experiment(name)
        episodes = args.episodes or DEMO_SCENARIOS.get(name, 1)
        result = run(experiment, experiment.default_config(), episodes, args.seed, args.out / name)
        print(f"\n== {name}: {experiment.summary} ({result.episodes_done} episodes, seed {args.seed})")
        print(headline_table(experiment, result.metrics))
        print(f"run folder: {result.out_dir} (report.md, metrics.json, config.json, recording.rrd)")
        if result.interrupted:
            return 130
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from manipercept.bench import run_benchmarks

    run_benchmarks(args.names, args.out, args.repeats)
    return 0
