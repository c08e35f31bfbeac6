"""Output paths checked before the work, run folders that are never mixed nor lost, strict
JSON results, clean interrupts (SIGINT, SIGTERM, numba's wrapped KeyboardInterrupt), and
``manipercept report``."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from manipercept.cli import main
from manipercept.core.files import atomic_write_json, check_output_file, check_output_folder, json_text
from manipercept.errors import InputError
from manipercept.experiments.tabletop import TabletopExperiment

SRC = Path(__file__).resolve().parents[1] / "src"
# A tabletop episode of a second or two: one small view, no walls.
SMALL = ["--set", "scene.views=1", "--set", "scene.width=160", "--set", "scene.height=120",
         "--set", "scene.background_walls=false"]
AS_ROOT = hasattr(os, "geteuid") and os.geteuid() == 0


def one_error_line(capsys, source: str) -> str:
    """The single stderr line of a refused command, checked to name ``source``."""
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in captured.err, captured.err
    assert lines[0].startswith(f"manipercept: error: {source}: "), lines[0]
    return lines[0]


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` (and its siblings' names), to show that nothing changed."""
    files = {str(path.relative_to(folder.parent)): path.read_bytes()
             for path in folder.parent.rglob("*") if path.is_file()}
    return files | {f"dir:{path.name}": b"" for path in folder.parent.iterdir()}


def fake_episodes(monkeypatch, fail_at: int | None = None, error: BaseException | None = None) -> list[int]:
    """Tabletop episodes that take no time; episode call ``fail_at`` (0-based) raises ``error``.
    Returns the list the calls' seeds are appended to."""
    calls: list[int] = []

    def run_episode(self, config, seed, recorder, progress):
        if len(calls) == fail_at:
            raise error
        calls.append(seed)
        return {"rows": [], "frame_ms": {"mean": [1.0], "obb": [2.0 + len(calls)]}, "frames": 1,
                "primary_method": "obb", "nan_field": float("nan"),
                "counts": dict.fromkeys(("visible", "detections", "found", "false_positives", "label_errors",
                                         "skipped"), 0)}

    monkeypatch.setattr(TabletopExperiment, "run_episode", run_episode)
    return calls


# --- output paths -----------------------------------------------------------------------------

def test_output_file_refuses_a_folder_a_path_under_a_file_and_a_read_only_folder(tmp_path):
    (tmp_path / "file.txt").write_text("x")
    assert check_output_file(tmp_path / "new" / "out.json", "--out") == tmp_path / "new" / "out.json"
    with pytest.raises(InputError, match="is a folder; expected a file name"):
        check_output_file(tmp_path, "--out")
    with pytest.raises(InputError, match="file.txt' is a file") as raised:
        check_output_file(tmp_path / "file.txt" / "sub" / "out.json", "--out")
    assert raised.value.source == "--out"
    assert not (tmp_path / "new").exists()  # checked, not created


def test_output_folder_refuses_a_file_and_a_path_under_a_file(tmp_path):
    (tmp_path / "file.txt").write_text("x")
    assert check_output_folder(tmp_path / "run", "--out") == tmp_path / "run"
    with pytest.raises(InputError, match="is a file; expected a folder"):
        check_output_folder(tmp_path / "file.txt", "--out")
    with pytest.raises(InputError, match="is a file"):
        check_output_folder(tmp_path / "file.txt" / "run", "--out")


@pytest.mark.skipif(AS_ROOT, reason="root writes in read-only folders")
def test_output_paths_in_a_read_only_folder_are_refused(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o555)
    try:
        with pytest.raises(InputError, match="permission denied"):
            check_output_file(locked / "out.json", "--out")
        with pytest.raises(InputError, match="permission denied"):
            check_output_folder(locked / "run", "--out")
        with pytest.raises(InputError, match="permission denied"):
            check_output_folder(locked, "--out")
    finally:
        locked.chmod(0o755)


# Every command that writes, with inputs that do not exist: the --out check must come first.
WRITERS = {
    "calibrate stereo": ["calibrate", "stereo", "--left", "L*.png", "--right", "R*.png", "--board", "9x7",
                         "--square", "0.02", "--out", "{out}/CALIB.json"],
    "stereo disparity": ["stereo", "disparity", "--left", "l.png", "--right", "r.png", "--out", "{out}/D.pfm"],
    "stereo locate": ["stereo", "locate", "--left", "l.png", "--right", "r.png", "--calib", "c.json",
                      "--detections", "d.json", "--out", "{out}/POS.json"],
    "centroids": ["centroids", "--frames", "frames", "--detections", "d.json", "--out", "{out}/OUT.json"],
    "bin-scan": ["bin-scan", "--cloud", "scan.ply", "--out", "{out}/POSES.json"],
    "bench": ["bench", "obb", "--out", "{out}/bench"],
    "eval": ["eval", "tabletop", "--episodes", "1", "--out", "{out}/run"],
    "demo": ["demo", "tabletop", "--out", "{out}/demo"],
}


@pytest.mark.parametrize("command", WRITERS)
def test_every_writing_command_checks_out_before_the_work(command, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "file.txt").write_text("x")
    argv = [arg.replace("{out}", "file.txt/sub") for arg in WRITERS[command]]
    assert main(argv) == 2
    assert "file.txt' is a file" in one_error_line(capsys, "--out")
    assert sorted(path.name for path in tmp_path.iterdir()) == ["file.txt"]


def test_a_folder_where_a_file_is_needed(tmp_path, capsys):
    (tmp_path / "D.pfm").mkdir()
    assert main(["stereo", "disparity", "--left", "l.png", "--right", "r.png", "--out", str(tmp_path / "D.pfm")]) == 2
    assert "is a folder" in one_error_line(capsys, "--out")


# --- JSON that is JSON ------------------------------------------------------------------------

def test_json_writes_non_finite_numbers_as_null(tmp_path):
    data = {"nan": float("nan"), "inf": -math.inf, "f32": np.float32("nan"), "array": np.array([1.5, np.inf]),
            "ints": np.arange(2), "nested": ({"x": np.float64(2.0)}, None, True), "text": "NaN"}
    strict = {"parse_constant": lambda name: pytest.fail(f"{name} written")}
    expected = {"nan": None, "inf": None, "f32": None, "array": [1.5, None], "ints": [0, 1],
                "nested": [{"x": 2.0}, None, True], "text": "NaN"}
    assert json.loads(json_text(data, indent=None), **strict) == expected
    path = atomic_write_json(tmp_path / "metrics.json", data)
    assert json.loads(path.read_text(), **strict) == expected
    with pytest.raises(TypeError, match="Path is not JSON serialisable"):
        json_text({"path": tmp_path})


def test_run_results_hold_null_not_nan(tmp_path, monkeypatch):
    fake_episodes(monkeypatch)
    assert main(["eval", "tabletop", "--episodes", "2", "--out", str(tmp_path / "run"), "--no-record"]) == 0
    strict = {"parse_constant": lambda name: pytest.fail(f"{name} written")}
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text(), **strict)
    assert metrics["centroid_error_3d_mm_mean"] is None and metrics["episodes"] == 2
    lines = (tmp_path / "run" / "episodes.jsonl").read_text().splitlines()
    assert [json.loads(line, **strict)["nan_field"] for line in lines] == [None, None]


# --- counts that must be at least one, names that must exist ----------------------------------

@pytest.mark.parametrize("argv, source, wording", [
    (["bench", "obb", "--repeats", "0"], "--repeats", "must be at least 1, got 0"),
    (["bench", "obb", "--repeats", "-3"], "--repeats", "must be at least 1, got -3"),
    (["bench", "obb", "banana", "kiwi"], "bench", "unknown benchmarks 'banana', 'kiwi'; choose from tabletop, obb"),
    (["demo", "tabletop", "--episodes", "0"], "--episodes", "must be at least 1, got 0"),
    (["demo", "banana"], "scenario", "unknown scenario 'banana'; choose from"),
])
def test_counts_and_names_are_refused_before_any_work(argv, source, wording, tmp_path, capsys):
    assert main([*argv, "--out", str(tmp_path / "out")]) == 2
    assert wording in one_error_line(capsys, source)
    assert not (tmp_path / "out").exists()


# --- run folders ------------------------------------------------------------------------------

def test_a_run_folder_is_refused_unless_overwrite_and_then_replaced(tmp_path, monkeypatch, capsys):
    calls = fake_episodes(monkeypatch)
    out = tmp_path / "run"
    assert main(["eval", "tabletop", "--episodes", "2", "--out", str(out), "--no-record"]) == 0
    before = snapshot(out)
    capsys.readouterr()
    assert main(["eval", "tabletop", "--episodes", "3", "--out", str(out), "--no-record"]) == 2
    assert "is not empty; give --overwrite to replace its run or --resume" in one_error_line(capsys, "--out")
    assert snapshot(out) == before and len(calls) == 2
    assert main(["eval", "tabletop", "--episodes", "3", "--out", str(out), "--no-record", "--overwrite"]) == 0
    assert json.loads((out / "metrics.json").read_text())["episodes"] == 3 and len(calls) == 5
    assert json.loads((out / "config.json").read_text())["episodes"] == 3
    assert sorted(path.name for path in tmp_path.iterdir()) == ["run"]  # no partial or old folder left


def test_a_folder_that_holds_no_run_is_never_replaced(tmp_path, monkeypatch, capsys):
    fake_episodes(monkeypatch)
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "thesis.tex").write_text("precious")
    for flag in ("--overwrite", "--resume"):
        assert main(["eval", "tabletop", "--episodes", "1", "--out", str(tmp_path / "notes"), flag]) == 2
        assert "holds no run (no config.json)" in one_error_line(capsys, "--out")
    assert [path.name for path in (tmp_path / "notes").iterdir()] == ["thesis.tex"]


def test_a_failed_run_leaves_the_old_run_as_it_was(tmp_path, monkeypatch):
    fake_episodes(monkeypatch)
    out = tmp_path / "run"
    assert main(["eval", "tabletop", "--episodes", "2", "--out", str(out), "--no-record"]) == 0
    before = snapshot(out)
    fake_episodes(monkeypatch, fail_at=1, error=RuntimeError("the simulator broke"))
    with pytest.raises(RuntimeError, match="the simulator broke"):
        main(["eval", "tabletop", "--episodes", "3", "--out", str(out), "--no-record", "--overwrite"])
    assert snapshot(out) == before


def test_a_failed_new_run_keeps_its_finished_episodes_for_resume(tmp_path, monkeypatch, capsys):
    fake_episodes(monkeypatch, fail_at=2, error=RuntimeError("the simulator broke"))
    out = tmp_path / "run"
    with pytest.raises(RuntimeError, match="the simulator broke"):
        main(["eval", "tabletop", "--episodes", "4", "--out", str(out), "--no-record"])
    assert [json.loads(line)["episode"] for line in (out / "episodes.jsonl").read_text().splitlines()] == [0, 1]
    assert json.loads((out / "metrics.json").read_text())["episodes"] == 2
    assert "failed: 2 finished episode(s) kept" in capsys.readouterr().err
    resumed = fake_episodes(monkeypatch)
    assert main(["eval", "tabletop", "--episodes", "4", "--out", str(out), "--no-record", "--resume"]) == 0
    assert len(resumed) == 2 and json.loads((out / "metrics.json").read_text())["episodes"] == 4
    assert not list(tmp_path.glob(".run.partial-*"))


def test_resume_runs_only_the_missing_episodes_of_the_same_configuration(tmp_path, monkeypatch, capsys):
    calls = fake_episodes(monkeypatch, fail_at=1, error=KeyboardInterrupt())
    out = tmp_path / "run"
    assert main(["eval", "tabletop", "--episodes", "3", "--seed", "4", "--out", str(out), "--no-record"]) == 130
    assert json.loads((out / "metrics.json").read_text())["episodes"] == 1
    capsys.readouterr()
    assert main(["eval", "tabletop", "--episodes", "3", "--seed", "5", "--out", str(out), "--resume"]) == 2
    assert "has another configuration (seed)" in one_error_line(capsys, "--resume")
    assert main(["eval", "tabletop", "--episodes", "3", "--seed", "4", "--out", str(out), "--resume",
                 "--set", "scene.views=2"]) == 2
    assert "has another configuration (scene.views)" in one_error_line(capsys, "--resume")
    resumed = fake_episodes(monkeypatch)
    assert main(["eval", "tabletop", "--episodes", "3", "--seed", "4", "--out", str(out), "--no-record",
                 "--resume"]) == 0
    assert len(calls) == 1 and len(resumed) == 2 and calls[0] not in resumed
    assert "resuming: 1 finished episode(s) kept, 2 to run" in capsys.readouterr().err
    episodes = [json.loads(line)["episode"] for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert episodes == [0, 1, 2] and json.loads((out / "metrics.json").read_text())["episodes"] == 3
    assert "3 of 3 episode(s) finished, seed 4" in (out / "report.md").read_text()


def test_resume_runs_again_the_episode_whose_line_was_cut_short(tmp_path, monkeypatch, capsys):
    fake_episodes(monkeypatch)
    out = tmp_path / "run"
    assert main(["eval", "tabletop", "--episodes", "3", "--out", str(out), "--no-record"]) == 0
    episodes = out / "episodes.jsonl"
    episodes.write_text(episodes.read_text()[:-40])
    capsys.readouterr()
    resumed = fake_episodes(monkeypatch)
    assert main(["eval", "tabletop", "--episodes", "3", "--out", str(out), "--no-record", "--resume"]) == 0
    assert "last line is cut short; its episode runs again" in capsys.readouterr().err and len(resumed) == 1
    assert [json.loads(line)["episode"] for line in episodes.read_text().splitlines()] == [0, 1, 2]


def test_demo_replaces_an_earlier_run_only_with_overwrite(tmp_path, monkeypatch, capsys):
    calls = fake_episodes(monkeypatch)
    assert main(["demo", "tabletop", "--episodes", "1", "--out", str(tmp_path)]) == 0
    before = (tmp_path / "tabletop" / "episodes.jsonl").read_bytes()
    capsys.readouterr()
    assert main(["demo", "tabletop", "--episodes", "1", "--out", str(tmp_path)]) == 2
    assert "is not empty; give --overwrite" in capsys.readouterr().err
    assert (tmp_path / "tabletop" / "episodes.jsonl").read_bytes() == before
    assert main(["demo", "tabletop", "--episodes", "1", "--out", str(tmp_path), "--overwrite"]) == 0
    assert len(calls) == 2 and json.loads((tmp_path / "tabletop" / "metrics.json").read_text())["episodes"] == 1
    assert sorted(path.name for path in tmp_path.iterdir()) == ["tabletop"]


def test_progress_says_how_long_is_left(tmp_path, monkeypatch, capsys):
    fake_episodes(monkeypatch)
    assert main(["eval", "tabletop", "--episodes", "2", "--out", str(tmp_path / "run"), "--no-record"]) == 0
    err = capsys.readouterr().err
    assert "episode 1/2 done (1/2 finished, about 0 s left)" in err
    assert "episode 2/2 done (2/2 finished)" in err


# --- interrupts -------------------------------------------------------------------------------

def test_a_keyboard_interrupt_wrapped_by_numba_ends_the_run_cleanly(tmp_path, monkeypatch, capsys):
    try:
        raise KeyboardInterrupt
    except KeyboardInterrupt:
        try:
            raise SystemError("<numba.core.dispatcher> returned a result with an exception set")
        except SystemError as wrapped:
            error = wrapped
    fake_episodes(monkeypatch, fail_at=1, error=error)
    out = tmp_path / "run"
    assert main(["eval", "tabletop", "--episodes", "3", "--out", str(out), "--no-record"]) == 130
    assert json.loads((out / "metrics.json").read_text())["episodes"] == 1
    assert "interrupted (SIGINT): keeping 1 finished episode(s)" in capsys.readouterr().err


def test_a_system_error_that_is_no_interrupt_is_not_swallowed(tmp_path, monkeypatch):
    fake_episodes(monkeypatch, fail_at=0, error=SystemError("a real bug"))
    with pytest.raises(SystemError, match="a real bug"):
        main(["eval", "tabletop", "--episodes", "2", "--out", str(tmp_path / "run"), "--no-record"])
    assert list(tmp_path.iterdir()) == []


def test_sigterm_ends_a_real_run_like_sigint(tmp_path):
    out = tmp_path / "run"
    process = subprocess.Popen([sys.executable, "-m", "manipercept.cli", "eval", "tabletop", "--episodes", "3",
                                "--out", str(out), *SMALL], stderr=subprocess.PIPE, stdout=subprocess.PIPE,
                               text=True, env={**os.environ, "PYTHONPATH": str(SRC)})
    assert process.stderr is not None
    err = []
    for line in process.stderr:
        err.append(line)
        if "episode 1/3 done" in line:
            process.send_signal(signal.SIGTERM)
            break
    _, rest = process.communicate(timeout=60)
    err.append(rest)
    stderr = "".join(err)
    assert process.returncode == 143, stderr
    assert "Traceback" not in stderr and "interrupted (SIGTERM)" in stderr
    finished = len((out / "episodes.jsonl").read_text().splitlines())
    assert 1 <= finished < 3
    assert json.loads((out / "metrics.json").read_text())["episodes"] == finished
    assert f"{finished} of 3 episode(s) finished" in (out / "report.md").read_text()
    assert sorted(path.name for path in tmp_path.iterdir()) == ["run"]


# --- manipercept report -----------------------------------------------------------------------

def test_report_rebuilds_the_metrics_of_a_small_run(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["eval", "tabletop", "--episodes", "2", "--seed", "1", "--out", str(out), "--no-record", *SMALL]) == 0
    metrics = (out / "metrics.json").read_text()
    (out / "metrics.json").unlink()
    (out / "report.md").unlink()
    capsys.readouterr()
    assert main(["report", str(out)]) == 0
    assert (out / "metrics.json").read_text() == metrics
    assert "2 of 2 episode(s) finished, seed 1" in (out / "report.md").read_text()
    assert "rebuilt from 2 episode(s)" in capsys.readouterr().out


def test_report_keeps_the_complete_lines_of_a_cut_episodes_file(tmp_path, monkeypatch, capsys):
    fake_episodes(monkeypatch)
    out = tmp_path / "run"
    assert main(["eval", "tabletop", "--episodes", "3", "--out", str(out), "--no-record"]) == 0
    episodes = out / "episodes.jsonl"
    text = episodes.read_text()
    episodes.write_text(text[:-40])
    capsys.readouterr()
    assert main(["report", str(out)]) == 0
    assert "last line is cut short; kept the 2 complete episode(s)" in capsys.readouterr().err
    assert json.loads((out / "metrics.json").read_text())["episodes"] == 2
    assert "2 of 3 episode(s) finished" in (out / "report.md").read_text()


@pytest.mark.parametrize("damage, source, wording", [
    (lambda run: (run / "episodes.jsonl").unlink(), "episodes.jsonl", "file is missing"),
    (lambda run: (run / "episodes.jsonl").write_text('{"episode": 0}\n{"epis\n{"episode": 2}\n'),
     "episodes.jsonl", "line 2 is not valid JSON"),
    (lambda run: (run / "episodes.jsonl").write_text("[1, 2]\n"), "episodes.jsonl", "line 1 is not an episode"),
    (lambda run: (run / "episodes.jsonl").write_text(""), "episodes.jsonl", "holds no finished episode"),
    (lambda run: (run / "episodes.jsonl").write_bytes(b"\xff\xfe\n"), "episodes.jsonl", "not text"),
    (lambda run: (run / "config.json").write_text("{"), "config.json", "not valid JSON"),
    (lambda run: (run / "config.json").write_text('{"scenario": "banana"}'), "config.json", "names no known scenario"),
    (lambda run: (run / "config.json").write_text('{"scenario": "tabletop", "seed": 0}'), "config.json",
     "needs the integers 'episodes' and 'seed'"),
])
def test_report_refuses_a_damaged_run_folder(damage, source, wording, tmp_path, monkeypatch, capsys):
    fake_episodes(monkeypatch)
    out = tmp_path / "run"
    assert main(["eval", "tabletop", "--episodes", "3", "--out", str(out), "--no-record"]) == 0
    damage(out)
    metrics = (out / "metrics.json").read_text()
    capsys.readouterr()
    assert main(["report", str(out)]) == 2
    assert wording in one_error_line(capsys, str(out / source))
    assert (out / "metrics.json").read_text() == metrics


def test_report_needs_a_folder(tmp_path, capsys):
    assert main(["report", str(tmp_path / "nowhere")]) == 2
    assert "not a folder" in one_error_line(capsys, str(tmp_path / "nowhere"))


@pytest.mark.parametrize("command", ["eval", "demo"])
def test_a_negative_seed_is_a_usage_error(command, tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        main([command, "tabletop", "--seed", "-1", "--out", str(tmp_path / "run")])
    assert exit_.value.code == 2
    assert capsys.readouterr().err.splitlines() == [
        f"manipercept: error: {command}: argument --seed: invalid seed value: '-1' (see manipercept {command} --help)"]
    assert not (tmp_path / "run").exists()


def test_eval_detector_is_the_config_field(capsys):
    assert main(["eval", "tabletop", "--detector", "geometric", "--print-config"]) == 0
    assert json.loads(capsys.readouterr().out)["detector"] == "geometric"
    assert main(["eval", "tabletop", "--detector", "banana", "--print-config"]) == 2
    assert capsys.readouterr().err.splitlines() == [
        "manipercept: error: --set detector: expected one of oracle, geometric, learned, got 'banana'"]
    assert main(["eval", "rail-block", "--detector", "geometric", "--print-config"]) == 2
    assert capsys.readouterr().err.splitlines() == [
        "manipercept: error: --detector: rail-block takes its boxes from the oracle only"]


def test_demo_detector_reaches_the_scenarios_that_offer_one(tmp_path, monkeypatch, capsys):
    configs = []

    def fake_run(experiment, config, episodes, seed, out_dir, **kwargs):
        configs.append((experiment.name, getattr(config, "detector", None)))
        raise KeyboardInterrupt  # stop the tour at its first scenario

    monkeypatch.setattr("manipercept.experiments.base.run", fake_run)
    with pytest.raises(KeyboardInterrupt):
        main(["demo", "--detector", "geometric", "--out", str(tmp_path / "demo")])
    assert configs == [("tabletop", "geometric")]
    assert main(["demo", "rail-block", "--detector", "geometric", "--out", str(tmp_path / "d2")]) == 2
    assert "rail-block takes its boxes from the oracle only" in capsys.readouterr().err
    assert main(["demo", "tabletop", "--detector", "banana", "--out", str(tmp_path / "d3")]) == 2
    assert "expected one of oracle, geometric, learned" in capsys.readouterr().err
