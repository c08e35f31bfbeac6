"""The experiment protocol and the episode loop that writes a run folder."""

from __future__ import annotations

import json
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, TypeVar

from manipercept.core.config import to_dict, validate
from manipercept.core.files import atomic_write_json
from manipercept.eval.report import Report, format_number
from manipercept.viz.recording import Recorder

T = TypeVar("T")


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

    def headline(self, metrics: dict[str, float]) -> list[tuple[str, str]]:
        """(metric key, reference text such as the paper's figure) rows of the printed table."""
        ...

    def write_report(self, report: Report, episodes: list[dict], metrics: dict[str, float]) -> None: ...


@dataclass
class RunResult:
    """What ``run`` returns: the metrics, how many episodes finished, whether it was interrupted, the run folder."""

    metrics: dict[str, float]
    episodes_done: int
    interrupted: bool
    out_dir: Path


_PER_PROCESS: dict[str, Any] = {}


def once_per_process(key: str, make: Callable[[], T]) -> T:
    """``make()``'s result, computed once per process for each ``key`` (a repr of what it
    depends on): a cell's calibration serves every episode of a run, and each worker of
    ``--jobs`` calibrates once."""
    if key not in _PER_PROCESS:
        _PER_PROCESS[key] = make()
    return _PER_PROCESS[key]


def episode_seed(seed: int, episode: int) -> int:
    """Independent, reproducible seed per episode."""
    return int(__import__("numpy").random.SeedSequence([seed, episode]).generate_state(1)[0])


def log_to_stderr(line: str) -> None:
    """Progress lines (a module function, so worker processes can be handed it)."""
    print(line, file=sys.stderr, flush=True)


def run(experiment: Experiment, config: Any, episodes: int, seed: int, out_dir: Path, record: bool = True,
        log: Callable[[str], None] = log_to_stderr, jobs: int = 1) -> RunResult:
    """Runs episodes, keeping each finished one; Ctrl-C ends the run with the episodes done.

    Resolves ``config`` (:func:`resolve_config`) and writes that to ``config.json`` first, then
    ``episodes.jsonl`` as episodes finish, then ``metrics.json``, ``report.md`` and plots, and
    ``recording.rrd`` (the first episode).

    Args:
        jobs: episodes run at once, each in its own process (``spawn``: PyBullet and the
            thread pools start clean). The results do not depend on it: each episode has its
            own seed and world; a per-run cache (a calibration) is rebuilt once per process.
            Workers write their progress to stderr, not to ``log``.
    """
    validate(config)
    config = experiment.resolve_config(config)
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out_dir / "config.json", {"scenario": experiment.name, "episodes": episodes, "seed": seed,
                                                **to_dict(config)})
    results: list[dict] = []
    interrupted = False
    episodes_log = out_dir / "episodes.jsonl"
    episodes_log.unlink(missing_ok=True)

    def keep(result: dict) -> None:
        results.append(result)
        with episodes_log.open("a") as stream:
            stream.write(json.dumps(result, default=_plain) + "\n")
        log(f"[{experiment.name}] episode {result['episode'] + 1}/{episodes} done")

    recording = [out_dir / "recording.rrd" if record and episode == 0 else None for episode in range(episodes)]
    try:
        if jobs <= 1:
            for episode in range(episodes):
                keep(_run_episode(experiment, config, seed, episode, episodes, recording[episode], log))
        else:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor, as_completed

            with ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
                futures = [pool.submit(_run_episode, experiment, config, seed, episode, episodes, recording[episode],
                                       log_to_stderr) for episode in range(episodes)]
                try:
                    for future in as_completed(futures):
                        keep(future.result())
                except KeyboardInterrupt:
                    for future in futures:
                        future.cancel()
                    raise
    except KeyboardInterrupt:
        interrupted = True
        log(f"[{experiment.name}] interrupted: keeping {len(results)} finished episode(s)")
    results.sort(key=lambda result: result["episode"])
    metrics = experiment.metrics(results) if results else {}
    metrics["episodes"] = len(results)
    atomic_write_json(out_dir / "metrics.json", metrics)
    report = Report(out_dir, f"{experiment.name}: {experiment.summary}")
    report.text(f"{len(results)} episode(s), seed {seed}{' (interrupted)' if interrupted else ''}. "
                "Configuration in `config.json`, metrics in `metrics.json`.")
    if results:
        experiment.write_report(report, results, metrics)
    report.write()
    return RunResult(metrics, len(results), interrupted, out_dir)


def _run_episode(experiment: Experiment, config: Any, seed: int, episode: int, episodes: int,
                 recording: Path | None, log: Callable[[str], None]) -> dict:
    """One episode with its recorder (``recording`` None: none)."""
    recorder = Recorder(recording)
    try:
        prefix = f"[{experiment.name}] episode {episode + 1}/{episodes}"
        result = experiment.run_episode(config, episode_seed(seed, episode), recorder,
                                        lambda text: log(f"{prefix}: {text}"))
    finally:
        recorder.close()
    result["episode"] = episode
    return result


def headline_table(experiment: Experiment, metrics: dict[str, float]) -> str:
    """The table printed at the end of eval and demo."""
    rows = [(key, format_number(metrics.get(key, float("nan"))), reference)
            for key, reference in experiment.headline(metrics)]
    width_key = max(len(r[0]) for r in rows)
    width_value = max(len(r[1]) for r in rows)
    lines = [f"{'metric'.ljust(width_key)}  {'value'.rjust(width_value)}  reference",
             f"{'-' * width_key}  {'-' * width_value}  ---------"]
    lines += [f"{k.ljust(width_key)}  {v.rjust(width_value)}  {ref}" for k, v, ref in rows]
    return "\n".join(lines)


def _plain(value):
    if hasattr(value, "tolist"):
        return value.tolist()
    raise TypeError(type(value).__name__)
