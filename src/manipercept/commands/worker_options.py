"""``--jobs`` and ``--ray``: where the tasks of ``eval``, ``sweep``, ``centroids`` and ``bin-scan`` run
(``core/parallel.py``, docs/scale-out.md)."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from manipercept.core.parallel import Workers


def add_worker_options(parser: argparse.ArgumentParser, tasks: str) -> None:
    """Adds ``--jobs N`` and ``--ray [ADDRESS]``; ``tasks`` names what runs at once ("episodes")."""
    parser.add_argument("--jobs", type=int, metavar="N",
                        help=f"{tasks} run at once, one process each (default: 1; with a bare --ray, the local "
                             "cluster's CPUs, default all cores); the results are the same, the timings share "
                             "the cores")
    parser.add_argument("--ray", nargs="?", const="", metavar="ADDRESS",
                        help=f"run the {tasks} as Ray tasks: bare, on a local cluster started for the command; "
                             "with an address (auto, HOST:6379, ray://HOST:10001), on that running cluster "
                             "(needs `pip install manipercept[ray]`; docs/scale-out.md)")


def workers_of(args: argparse.Namespace) -> Workers:
    """The parsed ``--jobs`` and ``--ray``, checked before any work.

    Raises:
        InputError: ``--jobs`` below 1, ``--jobs`` with a cluster address, ``--ray`` without
            Ray installed, or an address where no cluster answers.
    """
    from manipercept.core.parallel import Workers, check_ray_address, require_ray
    from manipercept.errors import InputError

    if args.jobs is not None and args.jobs < 1:
        raise InputError("--jobs", f"must be at least 1, got {args.jobs}")
    if args.ray is None:
        return Workers(args.jobs or 1)
    if args.ray and args.jobs is not None:
        raise InputError("--jobs", f"sizes a local cluster only; the cluster at {args.ray!r} has its own")
    require_ray()
    if args.ray:
        check_ray_address(args.ray)
    return Workers(args.jobs or 0, args.ray)
