"""``manipercept demo``, ``eval`` and ``bench``: simulated scenarios end to end, and timings."""

from __future__ import annotations

import argparse
import json
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

from manipercept.commands.worker_options import add_worker_options, workers_of

if TYPE_CHECKING:
    from manipercept.core.config import ConfigField

# The demo's tour: scenario -> episodes (a rail-block episode is 480 frames, about 3 minutes;
# conveyor-stereo calibrates its 2048 px pair first, about 2 minutes, then ~7 s an episode).
DEMO_SCENARIOS = {"tabletop": 2, "rail-block": 1, "conveyor-stereo": 2, "kitchen-fronts": 2}


def seed(text: str) -> int:
    """``--seed``: a non-negative integer (numpy's SeedSequence takes no negative entropy)."""
    value = int(text)
    if value < 0:
        raise ValueError(text)
    return value


def add_parsers(commands: argparse._SubParsersAction) -> None:
    """Adds ``demo``, ``eval`` and ``bench`` to the CLI's subcommands."""
    tour = ", ".join(f"{name} {episodes}" for name, episodes in DEMO_SCENARIOS.items())
    demo = commands.add_parser(
        "demo", help="run simulated scenarios end to end and print their results",
        description="Runs a simulated scenario end to end (by default a tour of several), prints its results "
                    "table and writes a run folder per scenario: report.md, metrics.json, config.json, "
                    "episodes.jsonl, recording.rrd.",
        epilog="example:\n  manipercept demo tabletop --episodes 1 --out runs/demo")
    demo.add_argument("scenario", nargs="?",
                      help=f"scenario name, see `manipercept eval --list` (default: a tour, episodes each: {tour})")
    demo.add_argument("--episodes", type=int, metavar="N",
                      help="episodes per scenario, at least 1 (default: the tour's count)")
    demo.add_argument("--seed", type=seed, default=0, metavar="S", help="random seed; the same seed reproduces the run")
    demo.add_argument("--out", type=Path, default=Path("runs/demo"), metavar="DIR",
                      help="parent folder: one run folder DIR/SCENARIO, which must be empty unless --overwrite")
    demo.add_argument("--overwrite", action="store_true", help="replace an earlier run in DIR/SCENARIO")
    demo.add_argument("--detector", metavar="NAME",
                      help="where the boxes come from in the scenarios that offer it (tabletop: oracle, "
                           "geometric or learned; conveyor-stereo: oracle or learned; the other scenarios of the tour "
                           "keep the oracle); a named scenario must offer it")
    demo.set_defaults(command=cmd_demo)

    evaluate = commands.add_parser(
        "eval", help="evaluate a scenario over episodes; writes metrics.json and report.md",
        description="Evaluates a simulated scenario over episodes against its ground truth, prints the metrics "
                    "table and writes a run folder: config.json, episodes.jsonl, metrics.json, report.md with "
                    "plots, recording.rrd (docs/inputs.md). Without a scenario it lists them.",
        epilog="examples:\n"
               "  manipercept eval --list\n"
               "  manipercept eval tabletop --print-config\n"
               "  manipercept eval tabletop --episodes 5 --seed 3 --out runs/tt --set scene.views=2\n"
               "  manipercept eval pellet-bin --episodes 100 --ray auto --out runs/pb --resume")
    evaluate.add_argument("scenario", nargs="?", help="scenario name (without one: list the scenarios, exit 2)")
    evaluate.add_argument("--list", action="store_true", help="name the scenarios with their summaries and exit")
    evaluate.add_argument("--episodes", type=int, default=5, metavar="N", help="number of episodes")
    evaluate.add_argument("--seed", type=seed, default=0, metavar="S",
                          help="random seed; the same seed reproduces the run")
    evaluate.add_argument("--out", type=Path, metavar="DIR",
                          help="run folder to write (needed unless --list or --print-config)")
    existing = evaluate.add_mutually_exclusive_group()
    existing.add_argument("--overwrite", action="store_true", help="replace the run already in --out")
    existing.add_argument("--resume", action="store_true",
                          help="continue the run in --out: keep its finished episodes, run the others")
    evaluate.add_argument("--detector", metavar="NAME",
                          help="where the boxes come from, for scenarios that offer a choice (tabletop: oracle, "
                               "geometric or learned; conveyor-stereo: oracle or learned); the same as --set "
                               "detector=NAME")
    evaluate.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                          help="override a config field, e.g. --set scene.views=2 (repeatable; --print-config "
                               "shows the fields)")
    evaluate.add_argument("--print-config", action="store_true", help="print the resolved config as JSON and exit")
    evaluate.add_argument("--fields", action="store_true",
                          help="list every --set key with its type, default and allowed range or choices, and exit "
                               "(also with --print-config)")
    evaluate.add_argument("--no-record", action="store_true", help="skip the rerun recording (recording.rrd)")
    add_worker_options(evaluate, "episodes")
    evaluate.set_defaults(command=cmd_eval)

    bench = commands.add_parser(
        "bench", help="time stages against baseline implementations, same run",
        description="Times our stages against the OpenCV / Open3D chains a user would write, interleaved in "
                    "the same run; prints each median in ms with the speed ratio and writes DIR/bench.json.",
        epilog="example:\n  manipercept bench --repeats 3 --out runs/bench")
    bench.add_argument("names", nargs="*", help="benchmarks to run (default: all; an unknown name lists them)")
    bench.add_argument("--out", type=Path, default=Path("runs/bench"), metavar="DIR", help="folder for bench.json")
    bench.add_argument("--repeats", type=int, default=5, metavar="N",
                       help="timed calls of each side of a benchmark, at least 1")
    bench.set_defaults(command=cmd_bench)


def _experiment(name: str | None):
    from manipercept.errors import InputError
    from manipercept.experiments import registry

    experiments = registry()
    if name not in experiments:
        raise InputError("scenario", f"unknown scenario {name!r}; choose from {', '.join(experiments)}")
    return experiments[name]


def _with_detector(experiment, detector: str | None, required: bool):
    """The experiment's default config with ``detector`` (``--detector``) set where it offers it.

    Raises:
        InputError: ``required`` and the experiment has no detector choice, or not this one.
    """
    import dataclasses

    from manipercept.core.config import apply_overrides
    from manipercept.errors import InputError

    config = experiment.default_config()
    if detector is None:
        return config
    if "detector" not in {f.name for f in dataclasses.fields(config)}:
        if required:
            raise InputError("--detector", f"{experiment.name} takes its boxes from the oracle only")
        return config
    try:
        return apply_overrides(config, [f"detector={detector}"], experiment.derived_keys)
    except InputError:
        if required:
            raise
        return config  # a scenario of the tour without that detector keeps its own


def cmd_eval(args: argparse.Namespace) -> int:
    from manipercept.core.config import apply_overrides, config_fields, to_dict
    from manipercept.errors import InputError
    from manipercept.experiments import registry
    from manipercept.experiments.base import headline_table, run

    if args.list or args.scenario is None:
        experiments = registry()
        for name, experiment in experiments.items():
            print(f"{name:20s} {experiment.summary}")
        if args.list:
            return 0
        raise InputError("scenario", f"missing; choose one of {', '.join(experiments)}")
    experiment = _experiment(args.scenario)
    config = apply_overrides(_with_detector(experiment, args.detector, required=True), args.set,
                             experiment.derived_keys)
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
    workers = workers_of(args)
    mode = "overwrite" if args.overwrite else "resume" if args.resume else "new"
    result = run(experiment, config, args.episodes, args.seed, args.out, record=not args.no_record, workers=workers,
                 mode=mode)
    print(headline_table(experiment, result.metrics))
    print(f"\nrun folder: {result.out_dir}")
    return result.exit_code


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
    from manipercept.errors import InputError
    from manipercept.experiments.base import check_run_folder, headline_table, run

    if args.episodes is not None and args.episodes < 1:
        raise InputError("--episodes", f"must be at least 1, got {args.episodes}")
    experiments = {name: _experiment(name) for name in ([args.scenario] if args.scenario else DEMO_SCENARIOS)}
    mode = "overwrite" if args.overwrite else "new"
    configs = {name: _with_detector(experiment, args.detector, required=args.scenario is not None)
               for name, experiment in experiments.items()}
    for name in experiments:  # every run folder of the tour, before the first episode
        check_run_folder(args.out / name, mode)
    for name, experiment in experiments.items():
        episodes = args.episodes or DEMO_SCENARIOS.get(name, 1)
        result = run(experiment, configs[name], episodes, args.seed, args.out / name, mode=mode)
        print(f"\n== {name}: {experiment.summary} ({result.episodes_done} episodes, seed {args.seed})")
        print(headline_table(experiment, result.metrics))
        print(f"run folder: {result.out_dir} (report.md, metrics.json, config.json, recording.rrd)")
        if result.interrupted:
            return result.exit_code
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from manipercept.bench import run_benchmarks

    run_benchmarks(args.names, args.out, args.repeats)
    return 0
