"""Fuzz test of the command line (issue 16): every command on corrupt, empty, oversized and
inconsistent inputs, and ``--set`` values out of type or range (the table is ``fuzz_cases``).

A refused case must exit 2 with exactly one stderr line ``manipercept: error: SOURCE: PROBLEM``
naming the bad input, no traceback, and no file changed, created or removed in its folder (its
inputs, its ``--out`` and any earlier run folder there). A legal case must exit 0 and write
strict JSON. Cases run one after another in one worker process (``fuzz_runner``); one that
crashes it (SIGABRT from C++) or runs past its time fails, and a new worker runs the rest.

``MANIPERCEPT_FUZZ_REPORT=FILE`` writes every case's outcome there, failures grouped by cause.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import selectors
import signal
import subprocess
import sys
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import pytest
from fuzz_cases import Case, all_cases, build_inputs, safe_id

import manipercept
from manipercept.cli import build_parser

RUNNER = Path(__file__).with_name("fuzz_runner.py")
CASES = all_cases()


def _subcommands(parser: argparse.ArgumentParser) -> set[str]:
    return {name for action in parser._actions if isinstance(action, argparse._SubParsersAction)
            for name in action.choices}


SUBCOMMANDS = _subcommands(build_parser())


def skip_reason(case: Case) -> str:
    if case.needs and case.needs not in SUBCOMMANDS:
        return f"`manipercept {case.needs}` is not a subcommand yet"
    return case.skip


@dataclass(frozen=True)
class Outcome:
    """How a case ended: its exit code (None when it did not end by itself), what it wrote on
    stderr (paths relative to its folder), the signal that killed the worker, and what changed
    in its folder."""

    exit_code: int | None
    stderr: str
    signal: int | None = None
    timed_out: bool = False
    changed: tuple[str, ...] = ()
    output: str = ""  # the output file's problem ("" when fine or not expected)


def snapshot(folder: Path) -> dict[str, str]:
    """Relative path -> sha1 of every file (``dir`` for folders) under ``folder``."""
    return {str(path.relative_to(folder)): hashlib.sha1(path.read_bytes()).hexdigest() if path.is_file() else "dir"
            for path in sorted(folder.rglob("*"))}


def changes(before: dict[str, str], after: dict[str, str]) -> tuple[str, ...]:
    return tuple(f"{'created' if key not in before else 'removed' if key not in after else 'changed'} {key}"
                 for key in sorted(before.keys() | after.keys()) if before.get(key) != after.get(key))


def _strict_json_problem(path: Path) -> str:
    if not path.is_file():
        return f"{path.name} was not written"
    if path.suffix != ".json":
        return ""

    def refuse(constant: str) -> None:
        raise ValueError(f"{constant} is not JSON")

    try:
        json.loads(path.read_text(), parse_constant=refuse)
    except ValueError as error:
        return f"{path.name} is not strict JSON ({error})"
    return ""


def run_in_workers(jobs: list[dict], timeouts: list[float], log: Path) -> list[dict]:
    """Runs the jobs through ``fuzz_runner``; per job ``{"exit": code}``, ``{"signal": n}`` or
    ``{"timed_out": True}``."""
    cases_file = log.with_name("cases.json")
    cases_file.write_text(json.dumps(jobs))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(Path(manipercept.__file__).parents[1]), os.environ.get("PYTHONPATH", "")]))
    results: list[dict | None] = [None] * len(jobs)
    first = 0
    with log.open("ab") as worker_log:
        while first < len(jobs):
            worker = subprocess.Popen([sys.executable, str(RUNNER), str(cases_file), str(first)],
                                      stdout=subprocess.PIPE, stderr=worker_log, env=env, start_new_session=True)
            first = _follow(worker, results, timeouts, first)
    return [result or {"exit": None} for result in results]


def _follow(worker: subprocess.Popen, results: list, timeouts: list[float], first: int) -> int:
    """Reads a worker's channel until it ends or a case times out; the index to go on from."""
    assert worker.stdout is not None
    selector = selectors.DefaultSelector()
    selector.register(worker.stdout, selectors.EVENT_READ)
    current, deadline, pending = None, None, b""
    while True:
        ready = selector.select(None if deadline is None else max(0.0, deadline - time.monotonic()))
        if not ready:
            os.killpg(worker.pid, signal.SIGKILL)
            worker.wait()
            results[current] = {"timed_out": True}
            return current + 1
        chunk = os.read(worker.stdout.fileno(), 65536)
        if not chunk:
            worker.wait()
            if current is None or results[current] is not None:
                if all(result is not None for result in results[first:]):
                    return len(results)
                raise RuntimeError(f"fuzz worker ended (exit {worker.returncode}) between cases; see its log")
            results[current] = {"signal": -worker.returncode if worker.returncode < 0 else None,
                                "exit": worker.returncode}
            return current + 1
        pending += chunk
        *lines, pending = pending.split(b"\n")
        for line in lines:
            message = json.loads(line)
            if "start" in message:
                current, deadline = message["start"], time.monotonic() + timeouts[message["start"]]
            else:
                results[message["done"]] = {"exit": message["exit"]}
                deadline = None


@pytest.fixture(scope="session")
def outcomes(request, tmp_path_factory) -> dict[str, Outcome]:
    """Every selected case that can run here, run once: case id -> its outcome."""
    import shutil

    root = tmp_path_factory.mktemp("fuzz")
    inputs = root / "inputs"
    inputs.mkdir()
    build_inputs(inputs)
    selected = {item.callspec.params["case"].id for item in request.session.items
                if getattr(item, "originalname", "") == "test_cli_case"}
    runnable = [case for case in CASES if case.id in selected and not skip_reason(case)]
    jobs, before = [], []
    for case in runnable:
        folder = root / "cases" / safe_id(case.id)
        (folder / "in").mkdir(parents=True)
        (folder / "out").mkdir()
        for name in case.inputs:
            source, target = inputs / name, folder / "in" / name
            shutil.copytree(source, target) if source.is_dir() else shutil.copy(source, target)
        if case.edit is not None:
            case.edit(folder)
        before.append(snapshot(folder))
        jobs.append({"argv": case.command_line(folder), "cwd": str(folder / "out"),
                     "stdout": str(root / "cases" / f"{safe_id(case.id)}.stdout"),
                     "stderr": str(root / "cases" / f"{safe_id(case.id)}.stderr")})
    results = run_in_workers(jobs, [case.timeout_s for case in runnable], root / "worker.log")
    found = {}
    for case, job, result, old in zip(runnable, jobs, results, before):
        folder = root / "cases" / safe_id(case.id)
        stderr_path = Path(job["stderr"])
        stderr = stderr_path.read_text(errors="replace") if stderr_path.is_file() else ""
        stderr = stderr.replace(f"{folder}/", "")  # paths as the case's folder sees them: in/..., out/...
        changed = changes(old, snapshot(folder))
        if case.exit_code == 0:  # the output may appear; the inputs must stay
            changed = tuple(change for change in changed if change.split(" ", 1)[1].startswith("in"))
        output = _strict_json_problem(folder / "out" / case.output) if case.output and result.get("exit") == 0 else ""
        found[case.id] = Outcome(result.get("exit"), stderr, result.get("signal"), result.get("timed_out", False),
                                 changed, output)
    report = os.environ.get("MANIPERCEPT_FUZZ_REPORT")
    if report:
        write_report(Path(report), found)
    return found


def problems(case: Case, outcome: Outcome) -> list[str]:
    """What is wrong with how the case ended; empty when it ended as it should."""
    if outcome.timed_out:
        return [f"timeout: still running after {case.timeout_s:g} s (accepted the bad input and started working)"]
    if outcome.signal:
        return [f"crash: killed by {signal.Signals(outcome.signal).name}: {_last_line(outcome.stderr)}"]
    found = []
    lines = [line for line in outcome.stderr.splitlines() if line.strip()]
    if "Traceback" in outcome.stderr:
        found.append(f"traceback: {_exception_line(outcome.stderr)}")
    if outcome.exit_code != case.exit_code:
        found.append(f"exit {outcome.exit_code}, expected {case.exit_code}")
    if case.exit_code == 2 and outcome.exit_code != 0 and "Traceback" not in outcome.stderr:
        if len(lines) != 1 or not lines[0].startswith("manipercept: error: "):
            found.append(f"stderr: {len(lines)} lines, expected one 'manipercept: error:' line: "
                         + " | ".join(lines[-2:])[:300])
        elif case.mentions and case.mentions not in lines[0]:
            found.append(f"wording: the error does not name {case.mentions!r}: {lines[0]}")
    if outcome.changed:
        found.append(f"files changed: {', '.join(outcome.changed[:6])}"
                     + (f" (+{len(outcome.changed) - 6})" if len(outcome.changed) > 6 else ""))
    if outcome.output:
        found.append(f"output: {outcome.output}")
    return found


def _exception_line(text: str) -> str:
    """The exception of the last traceback in ``text``: its first line that is not a frame."""
    after = text.rsplit("Traceback (most recent call last):", 1)[1].splitlines()
    return next((line.strip()[:200] for line in after if line.strip() and not line.startswith(" ")), "?")


def _last_line(text: str) -> str:
    lines = [line for line in text.splitlines() if line.strip()]
    return lines[-1].strip()[:200] if lines else "(nothing on stderr)"


KINDS = {"timeout": "timeout (started work on a bad input)", "crash": "crash (killed by a signal)",
         "traceback": "traceback (exit 1)", "exit 0, expected 2": "bad input accepted (exit 0)",
         "exit 2, expected 0": "legal input refused", "stderr": "more on stderr than the one error line",
         "wording": "error names something else", "files changed": "files changed", "output": "output not strict JSON"}


def failure_kind(failed: list[str]) -> str:
    """The kind of a case's first problem, in the issue's words."""
    return next((kind for prefix, kind in KINDS.items() if failed[0].startswith(prefix)), failed[0])


def write_report(path: Path, found: dict[str, Outcome]) -> None:
    """Every failing case with its problems, grouped by cause and kind of failure, after a summary."""
    groups: dict[str, dict[str, list[str]]] = {}
    kinds: Counter[str] = Counter()
    changed = 0
    for case in CASES:
        failed = problems(case, found[case.id]) if case.id in found else []
        if failed:
            kinds[failure_kind(failed)] += 1
            changed += bool(found[case.id].changed)
            groups.setdefault(case.cause, {}).setdefault(failure_kind(failed), []).append(
                f"    {case.id}: {' ; '.join(failed)}")
    skipped = [case for case in CASES if skip_reason(case)]
    passed = [case for case in CASES if case.id in found and not problems(case, found[case.id])]
    refused = sum(case.exit_code == 2 for case in passed)
    lines = [f"{len(CASES)} cases: {len(found)} run, {len(skipped)} skipped "
             f"({'; '.join(sorted({skip_reason(case) for case in skipped}))})",
             f"as expected: {len(passed)} ({refused} refused with the one-line error and exit 2, "
             f"{len(passed) - refused} legal inputs accepted)",
             f"failed: {sum(kinds.values())}: " + ", ".join(f"{count} {kind}" for kind, count in kinds.most_common())
             + f"; {changed} of them changed files in their folder", ""]
    for cause, by_kind in sorted(groups.items()):
        lines.append(f"[{cause}] {sum(map(len, by_kind.values()))} failing")
        for kind, entries in by_kind.items():
            lines += [f"  {kind}: {len(entries)}", *entries]
        lines.append("")
    path.write_text("\n".join(lines) + "\n")


def test_the_table_covers_every_command():
    covered = {case.argv[0] for case in CASES}
    print(f"\n{len(CASES)} fuzz cases")
    assert SUBCOMMANDS <= covered, f"no fuzz case for {sorted(SUBCOMMANDS - covered)}"
    assert {"demo", "eval", "bench", "centroids", "info", "calibrate", "stereo", "bin-scan", "report"} <= covered


@pytest.mark.parametrize("case", CASES, ids=[case.id for case in CASES])
def test_cli_case(case: Case, outcomes: dict[str, Outcome]):
    reason = skip_reason(case)
    if reason:
        pytest.skip(reason)
    failed = problems(case, outcomes[case.id])
    assert not failed, f"manipercept {' '.join(case.argv)}\n" + "\n".join(failed)
