"""The experiment protocol and the episode loop that writes a run folder.

A run is written into a hidden sibling folder (``.NAME.partial-XXXXXXXX``) that replaces the
run folder only when the run ends, finished or interrupted; a run that fails leaves the old
folder as it was. SIGINT and SIGTERM end a run cleanly: the finished episodes are kept and
reported, and the command exits with 128 + the signal's number (130, 143).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import sys
import tempfile
import threading
import uuid
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, TypeVar

from manipercept.core.config import to_dict, validate
from manipercept.core.files import atomic_write_json, check_output_folder, json_text, read_json_object
from manipercept.core.parallel import Workers, open_pool
from manipercept.core.progress import Progress
from manipercept.errors import InputError
from manipercept.eval.report import Headline, Report, format_number
from manipercept.viz.recording import Recorder

T = TypeVar("T")

# What ``run`` does with a run folder that already holds files.
RUN_MODES = ("new", "overwrite", "resume")
INTERRUPT_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Experiment(Protocol):
    """A scenario with its pipeline and metrics; each scenario's class derives from it.

    ``resolve_config`` fills in the fields derived from others (the bin's geometry from the
    scene, pixel sizes from the camera), once, before ``config.json`` is written;
    ``derived_keys`` maps the dotted keys it sets to what they come from, so that a ``--set``
    of them is an error. Both default to nothing derived.
    """

    name: str
    summary: str
    derived_keys: Mapping[str, str] = {}

    def default_config(self) -> Any: ...

    def resolve_config(self, config: Any) -> Any:
        """The configuration that runs (``config`` itself unless the scenario derives fields)."""
        return config

    def run_episode(self, config: Any, seed: int, recorder: Recorder,
                    progress: Callable[[str], None]) -> dict: ...

    def metrics(self, episodes: list[dict]) -> dict[str, float]: ...

    def headline(self, metrics: dict[str, float]) -> list[Headline]:
        """(metric key, target or None, reference text such as the paper's figure) rows of the printed table."""
        ...

    def write_report(self, report: Report, episodes: list[dict], metrics: dict[str, float]) -> None: ...


@dataclass
class RunResult:
    """What ``run`` returns: the metrics, how many episodes finished, the run folder, and the
    signal that interrupted the run (None: it ran to its end)."""

    metrics: dict[str, float]
    episodes_done: int
    out_dir: Path
    interrupted_by: int | None = None

    @property
    def interrupted(self) -> bool:
        return self.interrupted_by is not None

    @property
    def exit_code(self) -> int:
        """0, or the shell's code for the signal that ended the run (130 SIGINT, 143 SIGTERM)."""
        return 0 if self.interrupted_by is None else 128 + self.interrupted_by


_PER_PROCESS: dict[str, Any] = {}


def once_per_process(key: str, make: Callable[[], T]) -> T:
    """``make()``'s result, computed once per process for each ``key`` (a repr of what it
    depends on): a cell's calibration serves every episode of a run, and each worker process
    (``--jobs``, ``--ray``) calibrates once."""
    if key not in _PER_PROCESS:
        _PER_PROCESS[key] = make()
    return _PER_PROCESS[key]


def episode_seed(seed: int, episode: int) -> int:
    """Independent, reproducible seed per episode."""
    return int(__import__("numpy").random.SeedSequence([seed, episode]).generate_state(1)[0])


def log_to_stderr(line: str) -> None:
    """Progress lines (a module function, so worker processes can be handed it)."""
    print(line, file=sys.stderr, flush=True)


def check_run_folder(out_dir: Path, mode: str = "new", holds: str = "run", marker: str = "config.json") -> None:
    """Refuses a run folder that cannot be written, or that holds files ``mode`` must not touch.

    Args:
        mode: one of :data:`RUN_MODES`. ``new`` takes only a missing or empty folder;
            ``overwrite`` and ``resume`` also take a folder holding a ``holds`` (a run, a
            sweep: its file ``marker``), never one holding something else.

    Raises:
        InputError: (source ``--out``) the folder is a file, not writable, not empty for a
            new run, or not a folder of a ``holds``.
    """
    check_output_folder(out_dir, "--out")
    if not out_dir.is_dir() or not any(out_dir.iterdir()):
        return
    if mode == "new":
        raise InputError("--out", f"'{out_dir}' is not empty; give --overwrite to replace its {holds} or --resume "
                                  "to continue it")
    if not (out_dir / marker).is_file():
        raise InputError("--out", f"'{out_dir}' holds no {holds} (no {marker}); refusing to {mode} it")


def read_episodes(path: Path) -> tuple[list[dict], bool]:
    """The episodes of an ``episodes.jsonl``, sorted by episode, and whether its last line was
    cut short (a run killed while writing it; the complete lines are kept).

    Raises:
        InputError: the file is missing, or a complete line is not an episode's JSON object.
    """
    if not path.is_file():
        raise InputError(path, "file is missing")
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        raise InputError(path, "not text (expected one JSON object per line)") from None
    lines = text.split("\n")
    truncated = lines[-1] != ""  # every complete line ends with a newline
    episodes = []
    for number, line in enumerate(lines[:-1], start=1):
        try:
            episode = json.loads(line)
        except json.JSONDecodeError as error:
            raise InputError(path, f"line {number} is not valid JSON ({error})") from None
        if not isinstance(episode, dict) or not isinstance(episode.get("episode"), int):
            raise InputError(path, f"line {number} is not an episode (a JSON object with an integer 'episode')")
        episodes.append(episode)
    return sorted(episodes, key=lambda episode: episode["episode"]), truncated


@dataclass(frozen=True)
class RunSpec:
    """One run of :func:`run_all`: ``episodes`` episodes of ``experiment`` on ``config`` from
    ``seed`` into the run folder ``out_dir``; ``record`` writes the first episode's recording,
    ``mode`` is one of :data:`RUN_MODES` (see :func:`check_run_folder`)."""

    experiment: Experiment
    config: Any
    episodes: int
    seed: int
    out_dir: Path
    record: bool = True
    mode: str = "new"


def run(experiment: Experiment, config: Any, episodes: int, seed: int, out_dir: Path, record: bool = True,
        log: Callable[[str], None] = log_to_stderr, workers: Workers = Workers(), mode: str = "new") -> RunResult:
    """Runs episodes into the run folder ``out_dir``, keeping each finished one; SIGINT or
    SIGTERM ends the run with the episodes done.

    Resolves ``config`` (:func:`resolve_config`) and writes that to ``config.json`` first, then
    ``episodes.jsonl`` as episodes finish, then ``metrics.json``, ``report.md`` and plots, and
    ``recording.rrd`` (the first episode); all into a hidden sibling folder that replaces
    ``out_dir`` at the end. Metrics are computed from the episodes as ``episodes.jsonl`` holds
    them, so that ``manipercept report`` rebuilds the same figures.

    Args:
        workers: where the episodes run (``core/parallel.py``: this process, ``--jobs`` local
            processes or a Ray cluster). The results do not depend on it: each episode has its
            own seed and world; a per-run cache (a calibration) is rebuilt once per process.
            Workers write their progress to stderr, not to ``log``.
        mode: see :func:`check_run_folder`; ``resume`` keeps the finished episodes of the
            run in ``out_dir`` (its configuration must be this one) and runs the others.

    Raises:
        InputError: ``out_dir`` is refused (:func:`check_run_folder`), ``resume`` finds a
            run of another configuration, or the workers cannot start (Ray missing).
    """
    return run_all([RunSpec(experiment, config, episodes, seed, out_dir, record, mode)], log, workers)[0]


def run_all(specs: list[RunSpec], log: Callable[[str], None] = log_to_stderr,
            workers: Workers = Workers()) -> list[RunResult]:
    """The runs ``specs`` (as :func:`run` runs one), their episodes on one pool of ``workers``
    together; an interrupt ends them all with their finished episodes kept. Every run folder is
    checked before the first episode starts."""
    for spec in specs:
        validate(spec.config)
        check_run_folder(spec.out_dir, spec.mode)
    runs: list[_PartialRun] = []
    try:
        for spec in specs:
            runs.append(_PartialRun(spec, log, f"{spec.experiment.name}/{spec.out_dir.name}" if len(specs) > 1
                                    else spec.experiment.name))
        tasks = [(run_index, episode) for run_index, partial in enumerate(runs) for episode in partial.todo]
        task_log = log if workers.in_process else log_to_stderr
        calls = ((runs[r].spec.experiment, runs[r].config, runs[r].spec.seed, episode, runs[r].spec.episodes,
                  runs[r].spec.record and episode == 0, task_log) for r, episode in tasks)
        interrupted_by = None
        with open_pool(workers) as pool, _interrupts() as caught:
            try:
                for index, (result, recording) in pool.imap_unordered(_run_episode, calls):
                    runs[tasks[index][0]].keep(result, recording)
                    if caught.signal is not None:  # an interrupt some library caught and swallowed
                        raise KeyboardInterrupt
            except (KeyboardInterrupt, SystemError) as error:
                if not _is_interrupt(error):
                    raise
                interrupted_by = caught.signal or signal.SIGINT
                for partial in runs:
                    log(f"[{partial.label}] interrupted ({signal.Signals(interrupted_by).name}): keeping "
                        f"{len(partial.results)} finished episode(s)")
            except Exception:
                _keep_finished(runs)
                raise
        return [partial.finish(interrupted_by) for partial in runs]
    except BaseException:
        for partial in runs:
            partial.discard()
        raise


def _keep_finished(runs: list[_PartialRun]) -> None:
    """After an episode failed: the finished episodes of each run that replaces nothing but
    itself (a new run, or a resumed one, which holds the old run's episodes) are put in its
    folder with their metrics, so that ``--resume`` continues from them; an ``--overwrite``
    run leaves the old run as it was."""
    for partial in runs:
        if partial.results and partial.spec.mode != "overwrite":
            try:
                partial.finish(None)
            except Exception:  # the episode's error is the one to report
                continue
            partial.log(f"[{partial.label}] failed: {len(partial.results)} finished episode(s) kept in "
                        f"{partial.spec.out_dir} (--resume runs the others)")


class _PartialRun:
    """A run being written into its hidden sibling folder (``.NAME.partial-XXXXXXXX``): its
    configuration and kept episodes first, then each episode as it finishes."""

    def __init__(self, spec: RunSpec, log: Callable[[str], None], label: str):
        self.spec, self.log, self.label = spec, log, label
        self.config = spec.experiment.resolve_config(spec.config)
        header = json.loads(json_text({"scenario": spec.experiment.name, "episodes": spec.episodes,
                                       "seed": spec.seed, **to_dict(self.config)}))
        out_dir = spec.out_dir
        kept = _resumable_episodes(out_dir, header, log) if spec.mode == "resume" else []
        self.folder = out_dir.absolute().parent / f".{out_dir.name}.partial-{uuid.uuid4().hex[:8]}"
        self.folder.mkdir(parents=True)
        try:
            atomic_write_json(self.folder / "config.json", header)
            self.episodes_log = self.folder / "episodes.jsonl"
            self.episodes_log.write_text("".join(json_text(episode, indent=None) + "\n" for episode in kept))
            if kept and kept[0]["episode"] == 0 and (out_dir / "recording.rrd").is_file():
                shutil.copy2(out_dir / "recording.rrd", self.folder / "recording.rrd")
        except BaseException:
            self.discard()
            raise
        self.results = list(kept)
        self.todo = sorted(set(range(spec.episodes)) - {episode["episode"] for episode in kept})
        if kept:
            log(f"[{label}] resuming: {len(kept)} finished episode(s) kept, {len(self.todo)} to run")
        self.progress = Progress(len(self.todo), label, log)

    def keep(self, result: dict, recording: bytes | None) -> None:
        """Appends a finished episode to ``episodes.jsonl`` (and its recording) and says so."""
        if recording is not None:
            (self.folder / "recording.rrd").write_bytes(recording)
        line = json_text(result, indent=None)
        with self.episodes_log.open("a") as stream:
            stream.write(line + "\n")
        self.results.append(json.loads(line))  # as the file holds it: NaN is null there
        self.progress.done += 1
        episodes = self.spec.episodes
        self.log(f"[{self.label}] episode {result['episode'] + 1}/{episodes} done "
                 f"({len(self.results)}/{episodes} finished{self.progress.time_left()})")

    def finish(self, interrupted_by: int | None) -> RunResult:
        """Writes the metrics and the report and puts the run in its folder."""
        spec = self.spec
        results = sorted(self.results, key=lambda result: result["episode"])
        metrics = write_results(spec.experiment, self.folder, results, spec.seed, spec.episodes)
        _replace_folder(self.folder, spec.out_dir)
        return RunResult(metrics, len(self.results), spec.out_dir, interrupted_by)

    def discard(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)


def write_results(experiment: Experiment, out_dir: Path, results: list[dict], seed: int,
                  planned: int) -> dict[str, float]:
    """Writes ``metrics.json`` and ``report.md`` (with plots) of the finished episodes
    ``results`` (sorted by episode) of a run of ``planned`` episodes; returns the metrics."""
    metrics = experiment.metrics(results) if results else {}
    metrics["episodes"] = len(results)
    atomic_write_json(out_dir / "metrics.json", metrics)
    report = Report(out_dir, f"{experiment.name}: {experiment.summary}")
    report.text(f"{len(results)} of {planned} episode(s) finished, seed {seed}. "
                "Configuration in `config.json`, metrics in `metrics.json` (`null`: no value).")
    report.text("Headline figures against their targets:\n\n```\n" + headline_table(experiment, metrics) + "\n```")
    if results:
        experiment.write_report(report, results, metrics)
    report.write()
    return metrics


def rebuild_results(experiment: Experiment, run_dir: Path, log: Callable[[str], None] = log_to_stderr) -> RunResult:
    """Rewrites ``metrics.json`` and ``report.md`` of the run folder ``run_dir`` from its
    ``config.json`` and ``episodes.jsonl`` (what ``manipercept report`` does).

    Raises:
        InputError: ``config.json`` or ``episodes.jsonl`` is missing or corrupt, or holds no episode.
    """
    config = read_json_object(run_dir / "config.json", "a run's configuration (a JSON object)")
    planned, seed = config.get("episodes"), config.get("seed")
    if not isinstance(planned, int) or not isinstance(seed, int):
        raise InputError(run_dir / "config.json", "needs the integers 'episodes' and 'seed' of the run")
    path = run_dir / "episodes.jsonl"
    results, truncated = read_episodes(path)
    if not results:
        raise InputError(path, "holds no finished episode" + (" (its only line is cut short)" if truncated else ""))
    if truncated:
        log(f"manipercept: warning: {path}: last line is cut short; kept the {len(results)} complete episode(s)")
    return RunResult(write_results(experiment, run_dir, results, seed, planned), len(results), run_dir)


def _resumable_episodes(out_dir: Path, header: dict, log: Callable[[str], None]) -> list[dict]:
    """The finished episodes (indices below ``header['episodes']``) of the run in ``out_dir``,
    whose configuration must be ``header``'s but for the episode count; none without a run.
    A last line cut short (an episode being written when the run was killed) is run again."""
    config_path = out_dir / "config.json"
    if not config_path.is_file():
        return []
    old = read_json_object(config_path, "a run's configuration (a JSON object)")
    differ = sorted(key for key in _flat(header).keys() | _flat(old).keys()
                    if key != "episodes" and _flat(header).get(key) != _flat(old).get(key))
    if differ:
        raise InputError("--resume", f"the run in '{out_dir}' has another configuration "
                                     f"({', '.join(differ[:5])}{' ...' if len(differ) > 5 else ''})")
    path = out_dir / "episodes.jsonl"
    episodes, truncated = read_episodes(path) if path.exists() else ([], False)
    if truncated:
        log(f"manipercept: warning: {path}: last line is cut short; its episode runs again")
    return [episode for episode in episodes if episode["episode"] < header["episodes"]]


def _flat(data: Mapping, prefix: str = "") -> dict[str, Any]:
    """Nested dicts as dotted keys."""
    flat: dict[str, Any] = {}
    for key, value in data.items():
        if isinstance(value, Mapping):
            flat.update(_flat(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


@dataclass
class _Caught:
    signal: int | None = None


@contextmanager
def _interrupts() -> Iterator[_Caught]:
    """While open, SIGINT and SIGTERM raise KeyboardInterrupt (the clean end of a run) and are
    remembered; outside the main thread (no handlers can be set there) only SIGINT does."""
    caught = _Caught()
    if threading.current_thread() is not threading.main_thread():
        yield caught
        return

    def interrupt(signum: int, frame: object) -> None:
        caught.signal = signum
        raise KeyboardInterrupt

    previous = {signum: signal.signal(signum, interrupt) for signum in INTERRUPT_SIGNALS}
    try:
        yield caught
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, signal.SIG_DFL if handler is None else handler)  # None: set outside Python


def _is_interrupt(error: BaseException | None) -> bool:
    """Whether ``error`` is a KeyboardInterrupt or was raised while handling one (numba turns
    a KeyboardInterrupt that lands inside a compiled kernel into a SystemError)."""
    seen = set()
    while error is not None and id(error) not in seen:
        if isinstance(error, KeyboardInterrupt):
            return True
        seen.add(id(error))
        error = error.__cause__ or error.__context__
    return False


def _replace_folder(partial: Path, out_dir: Path) -> None:
    """Moves the finished run ``partial`` to ``out_dir``; an old run there is removed only
    once the new one is in its place."""
    if not out_dir.exists():
        os.replace(partial, out_dir)
        return
    old = partial.with_name(f".{out_dir.name}.old-{uuid.uuid4().hex[:8]}")
    os.replace(out_dir, old)
    os.replace(partial, out_dir)
    shutil.rmtree(old)


def _run_episode(experiment: Experiment, config: Any, seed: int, episode: int, episodes: int, record: bool,
                 log: Callable[[str], None]) -> tuple[dict, bytes | None]:
    """One episode (a task of :func:`run_all`'s pool) and, with ``record``, its recording's
    bytes: recorded in the worker's temporary folder, since a worker on another machine cannot
    write into the run folder."""
    with tempfile.TemporaryDirectory(prefix="manipercept-episode-") as folder:
        recorder = Recorder(Path(folder) / "recording.rrd" if record else None)
        try:
            prefix = f"[{experiment.name}] episode {episode + 1}/{episodes}"
            result = experiment.run_episode(config, episode_seed(seed, episode), recorder,
                                            lambda text: log(f"{prefix}: {text}"))
        finally:
            recorder.close()
        recording = (Path(folder) / "recording.rrd").read_bytes() if record else None
    result["episode"] = episode
    return result, recording


def headline_table(experiment: Experiment, metrics: dict[str, float]) -> str:
    """The table printed at the end of eval and demo: each headline figure, its target and
    whether it meets it ("ok", "MISS"; "—" where the row has no target or the run has no such
    metric), and the reference text. A NaN or None value (JSON's null) measured nothing: a miss."""
    rows = []
    for key, target, reference in experiment.headline(metrics):
        value = float("nan") if metrics.get(key) is None else metrics[key]
        check = "—" if target is None or key not in metrics else "ok" if target.met(value) else "MISS"
        rows.append((key, format_number(value), "" if target is None else str(target), check, reference))
    headers = ("metric", "value", "target", "check", "reference")
    widths = [max(len(text) for text in column) for column in zip(headers, *rows)]
    lines = ["  ".join(cell.rjust(width) if column == 1 else cell.ljust(width)
                       for column, (cell, width) in enumerate(zip(line, widths))).rstrip()
             for line in (headers, tuple("-" * width for width in widths), *rows)]
    return "\n".join(lines)

