"""Episodes on a local Ray cluster (``--ray``): the same metrics as in this process, a worker
killed mid-episode retried with each episode kept once, interrupts and ``--resume``, and a
clear error without Ray installed."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

from manipercept.cli import main
from manipercept.core.parallel import TASKS_PER_WORKER, Workers, open_pool, ordered
from manipercept.experiments.base import episode_seed, run

ray = pytest.importorskip("ray")
ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers cannot import tests/

SRC = Path(__file__).resolve().parents[1] / "src"
ON_RAY = Workers(0, "")  # the cluster of the fixture
# A tabletop episode of a second or two: one small view, no walls.
SMALL = ["--set", "scene.views=1", "--set", "scene.width=160", "--set", "scene.height=120",
         "--set", "scene.background_walls=false"]


@pytest.fixture(scope="module")
def cluster():
    ray.init(num_cpus=2, include_dashboard=False, logging_level="warning")
    yield
    ray.shutdown()


@dataclass(frozen=True)
class CountConfig:
    """A scenario of no work: each episode draws one number from its seed."""

    scale: float = 1.0


@dataclass
class CountExperiment:
    """An experiment whose episode ``die_at`` kills its worker process the first time it runs
    (``marks`` holds a file per first attempt, with its pid) and whose episode 1 sends SIGINT to
    the driver ``interrupt_driver`` (a pid; 0: none)."""

    marks: Path
    die_at: int | None = None
    interrupt_driver: int = 0
    name: str = "count"
    summary: str = "test experiment"
    derived_keys = {}

    def default_config(self) -> CountConfig:
        return CountConfig()

    def resolve_config(self, config: CountConfig) -> CountConfig:
        return config

    def run_episode(self, config, seed, recorder, progress) -> dict:
        import time

        import numpy as np

        mark = self.marks / f"{seed}"
        if not mark.exists():
            mark.write_text(str(os.getpid()))
            if self.die_at is not None and seed == episode_seed(0, self.die_at):
                os._exit(1)  # the worker process dies mid-episode
        if self.interrupt_driver and seed == episode_seed(0, 1):
            os.kill(self.interrupt_driver, signal.SIGINT)
            time.sleep(5)  # still running when the driver stops
        return {"value": float(np.random.default_rng(seed).random()) * config.scale, "pid": os.getpid()}

    def metrics(self, episodes: list[dict]) -> dict[str, float]:
        return {"value_sum": sum(episode["value"] for episode in episodes)}

    def headline(self, metrics):
        return [("value_sum", None, "")]

    def write_report(self, report, episodes, metrics) -> None:
        pass


def square(value: int) -> int:
    return value * value


@pytest.mark.slow  # starts the cluster
def test_a_pool_holds_a_window_of_tasks_and_orders_their_results(cluster):
    drawn = []

    def calls():
        for value in range(40):
            drawn.append(value)
            yield (value,)

    with open_pool(ON_RAY) as pool:
        assert pool.workers == 2
        results = pool.imap_unordered(square, calls())
        first = next(results)
        assert len(drawn) <= TASKS_PER_WORKER * pool.workers + 1  # not all 40 submitted at once
        rest = list(results)
    assert sorted([first, *rest]) == [(value, value * value) for value in range(40)]
    assert list(ordered(iter([(2, "c"), (0, "a"), (1, "b")]))) == ["a", "b", "c"]


def episodes_of(run_dir: Path) -> list[dict]:
    return [json.loads(line) for line in (run_dir / "episodes.jsonl").read_text().splitlines()]


@pytest.mark.slow
def test_ray_gives_the_metrics_of_one_process(cluster, tmp_path, capsys):
    metrics = {}
    for name, option in (("one", ["--jobs", "1"]), ("ray", ["--ray"])):
        out = tmp_path / name
        assert main(["eval", "tabletop", "--episodes", "2", "--seed", "5", "--out", str(out), *SMALL, *option]) == 0
        metrics[name] = json.loads((out / "metrics.json").read_text())
        assert sorted(episode["episode"] for episode in episodes_of(out)) == [0, 1]
        assert (out / "recording.rrd").stat().st_size > 1000  # Ray's: sent back from its worker
    capsys.readouterr()
    same = {key for key in metrics["one"] if "time" not in key}  # every figure but the timings
    assert metrics["one"]["frames"] == 2 and metrics["one"]["detection_recall"] > 0 and len(same) > 10
    assert {key: metrics["one"][key] for key in same} == {key: metrics["ray"][key] for key in same}


@pytest.mark.slow
def test_a_worker_killed_mid_episode_is_retried_and_each_episode_kept_once(cluster, tmp_path):
    (tmp_path / "marks").mkdir()
    (tmp_path / "marks-plain").mkdir()
    killed = run(CountExperiment(tmp_path / "marks", die_at=2), CountConfig(), 5, 0, tmp_path / "killed",
                 record=False, workers=ON_RAY)
    plain = run(CountExperiment(tmp_path / "marks-plain"), CountConfig(), 5, 0, tmp_path / "plain", record=False)
    episodes = episodes_of(tmp_path / "killed")
    assert sorted(episode["episode"] for episode in episodes) == [0, 1, 2, 3, 4]
    assert killed.metrics == plain.metrics and killed.episodes_done == 5
    killed_pid = int((tmp_path / "marks" / str(episode_seed(0, 2))).read_text())
    assert episodes[[episode["episode"] for episode in episodes].index(2)]["pid"] != killed_pid  # ran again


@pytest.mark.slow
def test_an_interrupted_run_resumed_on_ray_gives_the_uninterrupted_metrics(cluster, tmp_path):
    (tmp_path / "marks").mkdir()
    whole = run(CountExperiment(tmp_path / "marks"), CountConfig(), 6, 0, tmp_path / "whole", record=False)
    interrupted = run(CountExperiment(tmp_path / "marks", interrupt_driver=os.getpid()), CountConfig(), 6, 0,
                      tmp_path / "run", record=False, workers=ON_RAY)
    assert interrupted.interrupted_by == signal.SIGINT and interrupted.exit_code == 130
    kept = episodes_of(tmp_path / "run")
    assert len(kept) == interrupted.episodes_done < 6
    assert len({episode["episode"] for episode in kept}) == len(kept)
    resumed = run(CountExperiment(tmp_path / "marks"), CountConfig(), 6, 0, tmp_path / "run", record=False,
                  workers=ON_RAY, mode="resume")
    assert resumed.episodes_done == 6 and resumed.metrics == whole.metrics
    assert sorted(episode["episode"] for episode in episodes_of(tmp_path / "run")) == list(range(6))


def test_ray_options_are_checked_before_anything_runs(tmp_path, capsys, monkeypatch):
    out = tmp_path / "deep" / "run"
    assert main(["eval", "tabletop", "--episodes", "1", "--out", str(out), "--ray", "auto", "--jobs", "2"]) == 2
    assert "--jobs: sizes a local cluster only" in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "ray", None)  # as if not installed: `import ray` raises ImportError
    assert main(["eval", "tabletop", "--episodes", "1", "--out", str(out), "--ray"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines == ["manipercept: error: --ray: Ray is not installed; install it with "
                     "`pip install manipercept[ray]`"]
    assert not (tmp_path / "deep").exists()


def test_the_command_line_never_imports_ray():
    code = ("import sys; from manipercept.cli import build_parser; build_parser().parse_args(['eval', 'tabletop']); "
            "import manipercept.experiments.base, manipercept.core.parallel; print('ray' in sys.modules)")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                            env={**os.environ, "PYTHONPATH": str(SRC)})
    assert result.stdout.strip() == "False", result.stderr


EXAMPLE = Path(__file__).parent / "data" / "example_frames"


@pytest.mark.slow
def test_centroids_on_workers_writes_what_one_process_writes(cluster, tmp_path, capsys):
    argv = ["centroids", "--frames", str(EXAMPLE), "--detections", str(EXAMPLE / "detections.json")]
    assert main([*argv, "--out", str(tmp_path / "one.json")]) == 0
    assert main([*argv, "--out", str(tmp_path / "ray.json"), "--ray"]) == 0
    one = json.loads((tmp_path / "one.json").read_text())
    assert [frame["frame"] for frame in one["frames"]] == ["000000", "000001"]  # input order
    assert one["frames"][1]["objects"][0]["track_id"] is not None  # tracked across the frames
    assert (tmp_path / "ray.json").read_text() == (tmp_path / "one.json").read_text()
    capsys.readouterr()


@pytest.mark.slow
def test_bin_scan_of_a_folder_writes_each_scan_as_one_scan_does(cluster, tmp_path, capsys):
    from manipercept.io import write_cloud
    from manipercept.sim.pellet_heap import pellet_heap

    scans = tmp_path / "scans"
    for seed in (0, 1):
        write_cloud(scans / f"heap{seed}.ply", pellet_heap(count=4, seed=seed, spacing=0.001).points_world)
    assert main(["bin-scan", "--cloud", str(scans), "--out", str(tmp_path / "poses"), "--ray"]) == 0
    for seed in (0, 1):
        alone_json = tmp_path / f"{seed}.json"
        assert main(["bin-scan", "--cloud", str(scans / f"heap{seed}.ply"), "--out", str(alone_json)]) == 0
        alone, batch = (json.loads(path.read_text()) for path in (alone_json, tmp_path / "poses" / f"heap{seed}.json"))
        assert len(batch["pellets"]) >= 3
        assert [p["position"] for p in batch["pellets"]] == [p["position"] for p in alone["pellets"]]
    (scans / "heap2.ply").write_text("ply\n")  # the last scan cannot be read: the others are kept
    assert main(["bin-scan", "--cloud", str(scans), "--out", str(tmp_path / "kept")]) == 2
    assert "heap2.ply" in capsys.readouterr().err
    assert sorted(path.name for path in (tmp_path / "kept").iterdir()) == ["heap0.json", "heap1.json"]
