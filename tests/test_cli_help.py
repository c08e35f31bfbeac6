"""First use: every subcommand explains itself, ``--version``, ``eval`` without a scenario, and the
worked example folder of docs/inputs.md (tests/data/example_frames) through ``info`` and ``centroids``."""

import argparse
import json
import re
import runpy
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from manipercept.cli import build_parser, main, version

DATA = Path(__file__).parent / "data"
EXAMPLE = DATA / "example_frames"
UNITS = ("metres", "pixels", "px", "units per metre", "seconds", "deg", "dimensionless")


def subcommands(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()):
    """(path, parser) of every subcommand, groups (``calibrate``, ``stereo``) included."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, child in action.choices.items():
                yield (*path, name), child
                yield from subcommands(child, (*path, name))


SUBCOMMANDS = dict(subcommands(build_parser()))


def test_every_command_is_walked():
    assert {" ".join(path) for path in SUBCOMMANDS} == {
        "info", "centroids", "calibrate", "calibrate stereo", "stereo", "stereo disparity", "stereo locate",
        "bin-scan", "demo", "eval", "bench", "report", "dataset",
        "dataset export", "eval-detector",
        "articulation", "reconstruct", "train-detector", "sweep"}


@pytest.mark.parametrize("path", list(SUBCOMMANDS), ids=" ".join)
def test_help_has_purpose_option_help_and_example(path, capsys):
    parser = SUBCOMMANDS[path]
    with pytest.raises(SystemExit) as exit_:
        main([*path, "--help"])
    assert exit_.value.code == 0
    text = capsys.readouterr().out
    assert parser.description and parser.description.split()[0] in text
    assert "example" in (parser.epilog or "") and f"manipercept {' '.join(path)}" in parser.epilog
    for action in parser._actions:
        if isinstance(action, (argparse._HelpAction, argparse._SubParsersAction)):
            continue
        name = action.option_strings[-1] if action.option_strings else action.dest
        assert action.help and action.help.strip(), f"{' '.join(path)} {name} has no help"
        if action.type is float:
            assert any(unit in action.help for unit in UNITS), f"{' '.join(path)} {name}: no unit in its help"


@pytest.mark.parametrize("path, shown", [
    (("stereo", "disparity"), "(default: 64)"),
    (("eval",), "(default: 0)"),  # a default of 0 is shown too (0 == False)
    (("bin-scan",), "(default: 0.014:0.017)"),
    (("demo",), "(default: runs/demo)"),
])
def test_help_states_defaults(path, shown, capsys):
    with pytest.raises(SystemExit):
        main([*path, "--help"])
    text = " ".join(capsys.readouterr().out.split())  # unwrapped
    assert shown in text
    assert "(default: None)" not in text and "(default: False)" not in text and "(default: [])" not in text


@pytest.mark.parametrize("group, metavar", [("calibrate", "TARGET"), ("stereo", "TASK")])
def test_a_group_without_its_subcommand_names_it(group, metavar, capsys):
    with pytest.raises(SystemExit) as exit_:
        main([group])
    assert exit_.value.code == 2
    assert capsys.readouterr().err.splitlines() == [
        f"manipercept: error: {group}: the following arguments are required: {metavar} "
        f"(see manipercept {group} --help)"]


def test_help_builds_without_heavy_imports():
    code = ("import sys\nfrom manipercept.cli import main\ntry:\n    main(['centroids', '--help'])\n"
            "except SystemExit:\n    pass\n"
            "print(sorted(m for m in ('numpy', 'cv2', 'open3d', 'numba', 'importlib.metadata') if m in sys.modules))")
    import manipercept

    env = {"PYTHONPATH": str(Path(manipercept.__file__).parents[1]), "PATH": ""}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True).stdout
    assert out.strip().splitlines()[-1] == "[]"


def test_version(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out.strip()
    assert out == f"manipercept {version()}" and re.fullmatch(r"manipercept \d+\.\d+\S*", out)


def test_eval_without_a_scenario_lists_them_and_exits_2(capsys):
    from manipercept.experiments import registry

    assert main(["eval"]) == 2
    captured = capsys.readouterr()
    listed = captured.out.splitlines()
    experiments = registry()
    assert len(listed) == len(experiments)
    for line, (name, experiment) in zip(listed, experiments.items()):
        assert line.split(maxsplit=1) == [name, experiment.summary]
    names = ", ".join(experiments)
    assert captured.err.splitlines() == [f"manipercept: error: scenario: missing; choose one of {names}"]


def test_example_folder_checks_clean(capsys):
    assert main(["info", str(EXAMPLE), "--check"]) == 0
    captured = capsys.readouterr()
    assert "frames: 2" in captured.out and "resolution: 64x48" in captured.out
    assert "check: all 2 frames decode" in captured.out
    assert captured.err == ""  # no depth warning: the table is 0.55 m away, in millimetres


def test_example_folder_through_centroids(tmp_path, capsys):
    """The block's top face (the camera sees no more) is found in both frames: with its mask and from the box."""
    example = runpy.run_path(str(DATA / "make_example_frames.py"))
    out = tmp_path / "OUT.json"
    assert main(["centroids", "--frames", str(EXAMPLE), "--detections", str(EXAMPLE / "detections.json"),
                 "--out", str(out)]) == 0
    assert "2 frames, 2 objects, 0 skipped" in capsys.readouterr().out
    frames = json.loads(out.read_text())["frames"]
    assert [frame["frame"] for frame in frames] == list(example["BLOCK_CENTERS_XY"])
    top_depth = example["TABLE_DEPTH"] - example["BLOCK_SIZE"][2]
    for frame, (x, y) in zip(frames, example["BLOCK_CENTERS_XY"].values()):
        [block] = frame["objects"]
        assert block["label"] == "block" and block["track_id"] == 0 and frame["skipped"] == []
        # The mask is eroded by 2 px and a pixel is 8 mm wide at the top face: within 3 mm in x, y.
        np.testing.assert_allclose(block["centroid"], [x, y, top_depth], atol=0.003)
        assert block["num_points"] > 100


def test_example_folder_is_what_its_script_writes(tmp_path):
    runpy.run_path(str(DATA / "make_example_frames.py"))["write_example_frames"](tmp_path)
    committed = sorted(p.relative_to(EXAMPLE) for p in EXAMPLE.rglob("*") if p.is_file())
    assert committed == sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*") if p.is_file())
    for name in committed:
        if name.suffix == ".png":
            fresh, kept = (cv2.imread(str(folder / name), cv2.IMREAD_UNCHANGED) for folder in (tmp_path, EXAMPLE))
            np.testing.assert_array_equal(fresh, kept, err_msg=str(name))
        else:
            assert json.loads((tmp_path / name).read_text()) == json.loads((EXAMPLE / name).read_text())
