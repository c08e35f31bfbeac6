"""``manipercept info``: what a frame folder, TUM folder, bag or cloud file holds."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(commands: argparse._SubParsersAction) -> None:
    """Adds ``info`` to the CLI's subcommands."""
    info = commands.add_parser("info", help="what a frame folder, TUM folder, bag or cloud file holds")
    info.add_argument("path", type=Path)
    info.add_argument("--check", action="store_true", help="decode every frame; exit 2 at the first bad one")
    info.set_defaults(command=cmd_info)


def cmd_info(args: argparse.Namespace) -> int:
    from manipercept.io.inspect import info_lines

    for line in info_lines(args.path, check=args.check):
        print(line)
    return 0
