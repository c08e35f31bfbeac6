"""Command line: a thin layer over pipelines, sim and eval. Heavy imports stay inside commands."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from manipercept.commands import bin_scan as bin_scan_commands
from manipercept.commands import calibrate as calibrate_commands
from manipercept.commands import stereo as stereo_commands

# The demo's tour: scenario -> episodes (a rail-block episode is 480 frames, about 3 minutes;
# conveyor-stereo calibrates its 2048 px pair first, about 2 minutes, then ~7 s an episode).
DEMO_SCENARIOS = {"tabletop": 2, "rail-block": 1, "conveyor-stereo": 2}


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not hasattr(args, "command"):
        parser.print_help()
        return 2
    from manipercept.errors import InputError

    try:
        return args.command(args) or 0
    except InputError as error:
        print(f"manipercept: error: {error}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into head & co.
        sys.stderr.close()
        return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="manipercept", description=__doc__)
    commands = parser.add_subparsers(metavar="COMMAND")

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
    evaluate.add_argument("--no-record", action="store_true", help="skip the rerun recording")
    evaluate.add_argument("--jobs", type=int, default=1,
                          help="episodes run at once, one process each (same results; timings share the cores)")
    evaluate.set_defaults(command=cmd_eval)

    bench = commands.add_parser("bench", help="time stages against baseline implementations, same run")
    bench.add_argument("names", nargs="*", help="benchmarks to run (default: all)")
    bench.add_argument("--out", type=Path, default=Path("runs/bench"))
    bench.add_argument("--repeats", type=int, default=5)
    bench.set_defaults(command=cmd_bench)

    centroids = commands.add_parser("centroids", help="rail-block perception (seed 000) on recorded frames")
    centroids.add_argument("--frames", type=Path, required=True, help="frame folder, TUM folder, rosbag2 or .mcap")
    centroids.add_argument("--detections", type=Path, required=True, help="DETS.json: stem -> list of detections")
    centroids.add_argument("--out", type=Path, required=True, help="OUT.json")
    centroids.add_argument("--labels", default="block=block,bearing=bearing,rod=rod",
                           help="ROLE=LABEL pairs naming your detector's label for each role")
    centroids.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                           help="override a pipeline config field, e.g. --set centroid_method=obb")
    centroids.set_defaults(command=cmd_centroids)

    info = commands.add_parser("info", help="what a frame folder, TUM folder, bag or cloud file holds")
    info.add_argument("path", type=Path)
    info.add_argument("--check", action="store_true", help="decode every frame; exit 2 at the first bad one")
    info.set_defaults(command=cmd_info)

    calibrate_commands.add_parser(commands)
    stereo_commands.add_parser(commands)
    bin_scan_commands.add_parser(commands)
    return parser


def _experiment(name: str | None):
    from manipercept.errors import InputError
    from manipercept.experiments import registry

    experiments = registry()
    if name not in experiments:
        raise InputError("scenario", f"unknown scenario {name!r}; choose from {', '.join(experiments)}")
    return experiments[name]


def cmd_eval(args) -> int:
    import json

    from manipercept.core.config import apply_overrides, to_dict
    from manipercept.errors import InputError
    from manipercept.experiments import registry
    from manipercept.experiments.base import derived_keys, headline_table, resolve_config, run

    if args.list:
        for name, experiment in registry().items():
            print(f"{name:20s} {experiment.summary}")
        return 0
    experiment = _experiment(args.scenario)
    config = apply_overrides(experiment.default_config(), args.set, derived_keys(experiment))
    if args.print_config:
        print(json.dumps(to_dict(resolve_config(experiment, config)), indent=2))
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


def cmd_demo(args) -> int:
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


def cmd_bench(args) -> int:
    from manipercept.eval.bench import run_benchmarks

    run_benchmarks(args.names, args.out, args.repeats)
    return 0


def cmd_centroids(args) -> int:
    import dataclasses

    from manipercept.core.config import apply_overrides
    from manipercept.core.files import atomic_write_json
    from manipercept.detect.base import detections_from_json
    from manipercept.errors import InputError
    from manipercept.io import open_frames
    from manipercept.pipelines.rail_block import ROLES, RailBlockPipeline, RailBlockPipelineConfig, frame_record

    role_of = {}
    for pair in filter(None, args.labels.split(",")):
        role, _, label = pair.partition("=")
        if role not in ROLES or not label:
            raise InputError("--labels", f"expected ROLE=LABEL with ROLE one of {', '.join(ROLES)}, got {pair!r}")
        role_of[label] = role
    frames = open_frames(args.frames)
    detections = detections_from_json(args.detections)
    pipeline = RailBlockPipeline(apply_overrides(RailBlockPipelineConfig(), args.set))
    records, matched = [], 0
    for index, frame in enumerate(frames):
        items = detections.get(frame.name, [])
        matched += frame.name in detections
        # Unknown labels pass through unchanged: the pipeline reports them as skipped.
        items = [dataclasses.replace(d, label=role_of.get(d.label, d.label)) for d in items]
        records.append(frame_record(frame.name, items, pipeline.process(frame, items)))
        if (index + 1) % 50 == 0:
            print(f"[centroids] {index + 1}/{len(frames)} frames", file=sys.stderr, flush=True)
    if detections and not matched:
        raise InputError(args.detections, f"names none of the {len(frames)} frames in {args.frames}")
    atomic_write_json(args.out, {"frames": records})
    print(f"{len(records)} frames, {sum(len(r['objects']) for r in records)} objects, "
          f"{sum(len(r['skipped']) for r in records)} skipped -> {args.out}")
    return 0


def cmd_info(args) -> int:
    from manipercept.io.inspect import info_lines

    for line in info_lines(args.path, check=args.check):
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
