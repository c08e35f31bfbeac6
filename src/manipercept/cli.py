"""The command line: wires the subcommands of ``manipercept.commands``; heavy imports stay inside them."""

from __future__ import annotations

import argparse
import sys

from manipercept.commands import bin_scan, calibrate, centroids, info, report, run, stereo

DESCRIPTION = ("Perception for robot manipulation: RGB-D frames, stereo pairs and laser scans to centroids, "
               "boxes, axes, motions and grasps; a PyBullet harness measures every claim against ground truth.")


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
    parser = argparse.ArgumentParser(prog="manipercept", description=DESCRIPTION)
    commands = parser.add_subparsers(metavar="COMMAND")
    run.add_parsers(commands)
    centroids.add_parser(commands)
    info.add_parser(commands)
    calibrate.add_parser(commands)
    stereo.add_parser(commands)
    bin_scan.add_parser(commands)
    report.add_parser(commands)
    return parser


if __name__ == "__main__":
    sys.exit(main())
