"""``manipercept sweep``: the cartesian grid, a run folder per point, the summary table and plots,
``--resume``, and bad grids refused before anything runs."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from manipercept.cli import main
from manipercept.errors import InputError
from manipercept.experiments.sweep import parse_grid, point_name
from manipercept.experiments.tabletop import TabletopExperiment


def fake_episodes(monkeypatch) -> list[tuple[int, int]]:
    """Tabletop episodes that take no time: ``frames`` is the point's view count, ``found`` its
    object count. Returns the (views, seed) of each call."""
    calls: list[tuple[int, int]] = []

    def run_episode(self, config, seed, recorder, progress):
        calls.append((config.scene.views, seed))
        return {"rows": [], "frame_ms": {"mean": [1.0], "obb": [2.0]}, "frames": config.scene.views,
                "primary_method": "obb",
                "counts": {"visible": 4, "detections": 4, "found": config.scene.num_objects_max, "false_positives": 0,
                           "label_errors": 0, "skipped": 0}}

    monkeypatch.setattr(TabletopExperiment, "run_episode", run_episode)
    return calls


def rows(path: Path) -> list[dict]:
    return list(csv.DictReader(path.open()))


@pytest.mark.slow  # the points' reports and the plots: seconds
def test_a_two_key_grid_runs_each_point_and_summarises_it(tmp_path, monkeypatch, capsys):
    calls = fake_episodes(monkeypatch)
    out = tmp_path / "sweep"
    assert main(["sweep", "tabletop", "--grid", "scene.views=1,3", "--grid", "scene.num_objects_max=2,4",
                 "--episodes", "2", "--seed", "7", "--out", str(out), "--no-record"]) == 0
    assert len(calls) == 8 and {seed for _, seed in calls} == {seed for views, seed in calls if views == 1}
    table = rows(out / "summary.csv")
    assert [(row["scene.views"], row["scene.num_objects_max"]) for row in table] == \
        [("1", "2"), ("1", "4"), ("3", "2"), ("3", "4")]
    for row in table:
        views, objects = int(row["scene.views"]), int(row["scene.num_objects_max"])
        assert row["episodes"] == "2" and float(row["frames"]) == 2 * views
        assert float(row["detection_recall"]) == pytest.approx(objects / 4)
        point = out / f"scene.views={views},scene.num_objects_max={objects}"
        assert json.loads((point / "config.json").read_text())["scene"]["views"] == views
        assert json.loads((point / "metrics.json").read_text())["episodes"] == 2
    assert (out / "detection_recall.png").stat().st_size > 1000 and (out / "frames.png").is_file()
    summary = (out / "summary.md").read_text()
    assert "| scene.views | scene.num_objects_max | episodes |" in summary and "![detection_recall]" in summary
    assert "detection_recall" in capsys.readouterr().out
    sweep = json.loads((out / "sweep.json").read_text())
    assert sweep["grid"] == {"scene.views": ["1", "3"], "scene.num_objects_max": ["2", "4"]}


@pytest.mark.slow
def test_resume_runs_only_the_missing_episodes_of_each_point(tmp_path, monkeypatch):
    calls = fake_episodes(monkeypatch)
    argv = ["sweep", "tabletop", "--grid", "scene.views=1,2", "--out", str(tmp_path / "sweep"), "--no-record"]
    assert main([*argv, "--episodes", "1"]) == 0
    assert main([*argv, "--episodes", "2"]) == 2  # a new sweep refuses the folder
    assert main([*argv, "--episodes", "3", "--resume"]) == 0
    assert len(calls) == 2 + 4
    assert [row["episodes"] for row in rows(tmp_path / "sweep" / "summary.csv")] == ["3", "3"]


@pytest.mark.parametrize("grid, source", [
    (["banana=1,2"], "--grid banana"),
    (["scene.views=0,2"], "--grid scene.views"),
    (["scene.views"], "--grid scene.views"),
    (["scene.views=1", "scene.views=2"], "--grid scene.views"),
])
def test_a_bad_grid_is_refused_before_anything_runs(grid, source, tmp_path, monkeypatch, capsys):
    calls = fake_episodes(monkeypatch)
    argv = ["sweep", "tabletop", "--out", str(tmp_path / "deep" / "sweep")]
    for item in grid:
        argv += ["--grid", item]
    assert main(argv) == 2
    assert capsys.readouterr().err.startswith(f"manipercept: error: {source}")
    assert not calls and not (tmp_path / "deep").exists()


def test_grid_values_split_outside_brackets_and_point_names_are_safe():
    assert parse_grid(["scene.area=[0.2,0.1],[0.3,0.2]", "detector=oracle"]) == \
        {"scene.area": ["[0.2,0.1]", "[0.3,0.2]"], "detector": ["oracle"]}
    assert point_name([("scene.area", "[0.2,0.1]"), ("detector", "a/b c")]) == "scene.area=_0.2,0.1_,detector=a_b_c"
    with pytest.raises(InputError, match="names a value twice"):
        parse_grid(["detector=oracle,oracle"])
