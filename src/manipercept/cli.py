"""The command line: wires the subcommands of ``manipercept.commands``; heavy imports stay inside them."""

from __future__ import annotations

import argparse
import sys
from typing import NoReturn

from manipercept.commands import (
    articulation,
    bin_scan,
    calibrate,
    centroids,
    dataset,
    eval_detector,
    info,
    reconstruct,
    report,
    run,
    stereo,
    sweep,
    train_detector,
)

DESCRIPTION = """\
manipercept turns what a robot's sensors see (RGB-D frames, stereo pairs, laser scans) into
estimates a manipulator can act on: 3-D centroids, oriented boxes, axes, permissible motions,
pellet poses and approach directions. Units are metres, radians and seconds; poses are 4x4
T_a_b matrices.

info, centroids, calibrate, stereo and bin-scan work on your recordings and files; demo, eval,
sweep and bench run simulated scenarios, whose ground truth measures every estimate."""

EPILOG = """\
Every input file and every JSON a command writes: docs/inputs.md (a worked example folder is
tests/data/example_frames). Bad input ends with one line 'manipercept: error: SOURCE: PROBLEM'
and exit code 2.

example:
  manipercept info tests/data/example_frames --check
  manipercept COMMAND --help"""


class HelpFormatter(argparse.HelpFormatter):
    """Wraps paragraphs but keeps indented lines (examples, listings) as written, and appends each
    option's default to its help."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        lines: list[str] = []
        paragraph: list[str] = []
        for line in [*text.splitlines(), ""]:
            if line and not line.startswith(" "):
                paragraph.append(line)
                continue
            if paragraph:
                lines.append(super()._fill_text(" ".join(paragraph), width, indent))
                paragraph = []
            lines.append(indent + line)
        return "\n".join(lines[:-1])

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if action.nargs == 0 or action.default in (None, argparse.SUPPRESS, []) or "%(default)" in text:
            return text  # a flag, or no default to state
        return f"{text} (default: %(default)s)"


class Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` with :class:`HelpFormatter`; subcommand parsers inherit the class."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> NoReturn:
        """A usage error on one line, in the form of every other error (argparse prints the usage first)."""
        command = self.prog.removeprefix("manipercept").strip()
        where = f"{command}: " if command else ""
        self.exit(2, f"manipercept: error: {where}{message} (see {self.prog} --help)\n")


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


class VersionAction(argparse.Action):
    """``--version``: prints the version and exits; looked up only then (importlib.metadata takes
    longer to import than the whole parser takes to build)."""

    def __init__(self, option_strings: list[str], dest: str, **kwargs) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS,
                         help="print the version and exit")

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: object,
                 option_string: str | None = None) -> None:
        print(f"{parser.prog} {version()}")
        parser.exit()


def version() -> str:
    """The installed distribution's version, else the package's own (running from a source tree)."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as installed_version

    try:
        return installed_version("manipercept")
    except PackageNotFoundError:
        from manipercept import __version__

        return __version__


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="manipercept", description=DESCRIPTION, epilog=EPILOG)
    parser.add_argument("--version", action=VersionAction)
    commands = parser.add_subparsers(title="commands", metavar="COMMAND")
    info.add_parser(commands)
    centroids.add_parser(commands)
    articulation.add_parser(commands)
    calibrate.add_parser(commands)
    stereo.add_parser(commands)
    bin_scan.add_parser(commands)
    run.add_parsers(commands)
    sweep.add_parser(commands)
    report.add_parser(commands)
    dataset.add_parser(commands)
    eval_detector.add_parser(commands)
    reconstruct.add_parser(commands)
    train_detector.add_parser(commands)
    return parser


if __name__ == "__main__":
    sys.exit(main())
