"""The fuzz test's worker: runs CLI cases one after another in one process, as the shell would.

``python fuzz_runner.py CASES.json FIRST`` reads a JSON list of ``{"argv": [...], "cwd": dir,
"stdout": file, "stderr": file}`` and runs the cases from index ``FIRST`` on through
``manipercept.cli.main``. File descriptors 1 and 2 point at the case's files while it runs, so
what C++ code writes is caught with what Python writes. On the channel (the original stdout)
it writes one JSON line ``{"start": i}`` before a case and ``{"done": i, "exit": code}`` after.
An exception that escapes ``main`` is printed as Python would print it and counts as exit 1.
A case that kills the process (SIGABRT from C++) or runs on past its time is the harness's
to record; it starts a new worker for the rest.
"""

from __future__ import annotations

import json
import os
import sys
import traceback
import warnings


def run_case(argv: list[str]) -> int:
    """``manipercept ARGV``'s exit code; what it prints goes to the current fds 1 and 2."""
    from manipercept.cli import main

    with warnings.catch_warnings():
        warnings.simplefilter("default")  # each case shows its warnings, as a fresh process would
        try:
            return main(argv)
        except SystemExit as stop:  # argparse's usage errors
            if stop.code is None or isinstance(stop.code, int):
                return stop.code or 0
            print(stop.code, file=sys.stderr)
            return 1
        except BaseException:  # noqa: B036 - what escapes main is the finding
            traceback.print_exc()
            return 1


def _redirected(stdout_path: str, stderr_path: str) -> None:
    sys.stdout.flush()
    sys.stderr.flush()
    for fd, path in ((1, stdout_path), (2, stderr_path)):
        target = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        os.dup2(target, fd)
        os.close(target)
    # main closes sys.stderr on a broken pipe; the next case gets it back.
    if sys.stdout.closed:
        sys.stdout = os.fdopen(1, "w", closefd=False)
    if sys.stderr.closed:
        sys.stderr = os.fdopen(2, "w", closefd=False)


def main() -> None:
    cases_path, first = sys.argv[1], int(sys.argv[2])
    cases = json.loads(open(cases_path).read())
    channel = os.fdopen(os.dup(1), "w", buffering=1)
    for index in range(first, len(cases)):
        case = cases[index]
        channel.write(json.dumps({"start": index}) + "\n")
        os.chdir(case["cwd"])
        _redirected(case["stdout"], case["stderr"])
        code = run_case(case["argv"])
        for stream in (sys.stdout, sys.stderr):
            if not stream.closed:
                stream.flush()
        channel.write(json.dumps({"done": index, "exit": code}) + "\n")


if __name__ == "__main__":
    main()
