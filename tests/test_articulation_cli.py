"""``manipercept articulation`` end to end on a frame folder written from a rendered door, and its bad input."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from manipercept.bench.kitchen_fronts import render_front
from manipercept.cli import main
from manipercept.core.se3 import angle_between, apply, invert
from manipercept.io import read_cloud, write_frame_folder


@pytest.fixture(scope="module")
def door_folder(tmp_path_factory) -> tuple[Path, object, object]:
    """A frame folder (one door, hinge on the camera's right) with DETS.json and PNG masks."""
    folder = tmp_path_factory.mktemp("door")
    frame, detections, truth = render_front("revolute", "left", view_yaw_deg=15.0, noise=True)
    write_frame_folder(folder / "frames", [frame])
    (folder / "frames" / "masks").mkdir()
    items = []
    for index, detection in enumerate(detections):
        mask_name = f"masks/{frame.name}_{index}.png"
        cv2.imwrite(str(folder / "frames" / mask_name), detection.mask.astype(np.uint8) * 255)
        items.append({"label": detection.label, "box": detection.box.tolist(), "score": 0.9, "mask": mask_name})
    (folder / "frames" / "detections.json").write_text(json.dumps({frame.name: items}))
    return folder, frame, truth


def _run(args: list[str]) -> int:
    return main(["articulation", *map(str, args)])


def test_articulation_writes_the_model_json_and_ply(door_folder, capsys):
    folder, frame, truth = door_folder
    frames = folder / "frames"
    out, ply = folder / "model.json", folder / "model.ply"
    assert _run(["--frames", frames, "--detections", frames / "detections.json", "--out", out, "--ply", ply]) == 0
    assert "1 frame(s), 1 fronts, 1 joints, 1 handles" in capsys.readouterr().out
    record = json.loads(out.read_text())["frames"][0]
    assert record["frame"] == frame.name and record["frame_id"] == "camera"
    front = record["fronts"][0]
    assert front["joint_type"] == "revolute" and front["hinge_side"] == "right" and front["skip_reason"] is None
    # The frame folder has no camera pose: the numbers are in the camera frame.
    T_camera_world = invert(frame.T_world_camera)
    direction = T_camera_world[:3, :3] @ truth.axis_direction
    assert np.degrees(angle_between(front["axis"]["direction"], direction)) < 2.0
    offset = np.array(front["axis"]["origin"]) - apply(T_camera_world, truth.axis_point)
    assert np.linalg.norm(offset - (offset @ direction) * direction) < 0.010
    assert np.linalg.norm(np.array(front["handle"]["position"]) - apply(T_camera_world, truth.handle_position)) < 0.010
    assert np.array(front["grasp_pose"]).shape == (4, 4) and front["limits_guess"][1] > 1.0
    points, colors = read_cloud(ply)
    assert len(points) > 5000 and colors is not None
    assert (np.abs(colors.astype(int) - [255, 0, 255]).sum(axis=1) == 0).sum() > 50  # the hinge's samples
    header = ply.read_bytes().split(b"end_header")[0].decode()
    assert "element edge 1" in header


def test_one_frame_of_a_folder_by_name(door_folder, tmp_path):
    folder, frame, _ = door_folder
    frames = folder / "frames"
    assert _run(["--frames", frames, "--detections", frames / "detections.json", "--frame", frame.name,
                 "--out", tmp_path / "m.json"]) == 0
    assert len(json.loads((tmp_path / "m.json").read_text())["frames"]) == 1


def _write_detections(path: Path, stem: str, items: list[dict]) -> Path:
    path.write_text(json.dumps({stem: items}))
    return path


@pytest.mark.parametrize(("case", "message"), [
    ("missing", "file is missing"),
    ("unknown label", "unknown label 'drawer'"),
    ("no fronts", "no front detections"),
    ("no such frame", "names no frame 'nope'"),
    ("output folder missing", "--out"),
])
def test_bad_input_is_one_line_and_exit_2(door_folder, tmp_path, capsys, case, message):
    folder, frame, _ = door_folder
    frames = folder / "frames"
    detections = frames / "detections.json"
    out = tmp_path / "m.json"
    extra: list[str] = []
    if case == "missing":
        detections = tmp_path / "absent.json"
    elif case == "unknown label":
        detections = _write_detections(tmp_path / "d.json", frame.name, [{"label": "drawer", "box": [0, 0, 9, 9]}])
    elif case == "no fronts":
        detections = _write_detections(tmp_path / "d.json", frame.name, [{"label": "handle", "box": [0, 0, 9, 9]}])
    elif case == "no such frame":
        extra = ["--frame", "nope"]
    else:
        out = tmp_path / "absent" / "deeper" / "m.json"
        (tmp_path / "absent").write_text("a file, not a folder")
    assert _run(["--frames", frames, "--detections", detections, "--out", out, *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("manipercept: error:") and message in err[0]
    assert not out.exists()


def test_ply_needs_one_frame_and_set_reaches_the_hinge_config(door_folder, tmp_path, capsys):
    import dataclasses

    folder, frame, _ = door_folder
    frames = tmp_path / "two"
    write_frame_folder(frames, [dataclasses.replace(frame, name=name) for name in ("a", "b")])
    items = json.loads((folder / "frames" / "detections.json").read_text())[frame.name]
    for item in items:
        item["mask"] = str(folder / "frames" / item["mask"])
    detections = _write_detections(tmp_path / "d.json", "a", items)
    detections.write_text(json.dumps({"a": items, "b": items}))
    out = tmp_path / "m.json"
    assert _run(["--frames", frames, "--detections", detections, "--out", out, "--ply", tmp_path / "m.ply"]) == 2
    assert "2 frames; choose one with --frame" in capsys.readouterr().err
    assert _run(["--frames", frames, "--detections", detections, "--out", out, "--set", "hinge.panel_thickness_m=0",
                 "--set", "hinge.max_angle_rad=1.2"]) == 0
    fronts = [record["fronts"][0] for record in json.loads(out.read_text())["frames"]]
    assert len(fronts) == 2 and all(front["limits_guess"] == [0.0, 1.2] for front in fronts)
    assert _run(["--frames", frames, "--detections", detections, "--out", out, "--set", "hinge.nope=1"]) == 2


def _front_model(path: Path, frame, detections) -> Path:
    """A v8-style ONNX head ([1, 4 + classes, N], xywh in the frame's own 640 x 480 input) that
    always finds the door and its handle of ``detections``, named by its metadata."""
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper, numpy_helper

    names = ["front_rotational", "handle", "plant"]
    head = np.zeros((1, 4 + len(names), 16), np.float32)
    for index, detection in enumerate(detections):
        x0, y0, x1, y1 = detection.box
        head[0, :4, index] = (x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0
        head[0, 4 + names.index(detection.label), index] = 0.9
    height, width = frame.depth.shape
    graph = helper.make_graph(
        [helper.make_node("Constant", [], ["output0"], value=numpy_helper.from_array(head, "output0"))], "yolo",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, height, width])],
        [helper.make_tensor_value_info("output0", TensorProto.FLOAT, list(head.shape))])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    helper.set_model_props(model, {"names": repr(dict(enumerate(names)))})
    onnx.save(model, str(path))
    return path


def test_articulation_runs_the_users_onnx_model_instead_of_detections(door_folder, tmp_path, capsys):
    folder, frame, truth = door_folder
    _, detections, _ = render_front("revolute", "left", view_yaw_deg=15.0, noise=True)
    model = _front_model(tmp_path / "fronts.onnx", frame, detections)
    out = tmp_path / "m.json"
    assert _run(["--frames", folder / "frames", "--detector", f"onnx:{model}", "--out", out]) == 0
    assert "1 frame(s), 1 fronts, 1 joints, 1 handles" in capsys.readouterr().out
    front = json.loads(out.read_text())["frames"][0]["fronts"][0]
    assert front["joint_type"] == "revolute" and front["hinge_side"] == "right"
    direction = invert(frame.T_world_camera)[:3, :3] @ truth.axis_direction
    assert np.degrees(angle_between(front["axis"]["direction"], direction)) < 2.0
    for extra, source, wording in (
            (["--detections", folder / "frames" / "detections.json"], "--detector", "not both"),
            (["--frame", "999"], "--frame", "no frame '999'")):
        assert _run(["--frames", folder / "frames", "--detector", f"onnx:{model}", *extra,
                     "--out", tmp_path / "x.json"]) == 2
        error = capsys.readouterr().err
        assert error.startswith(f"manipercept: error: {source}: ") and wording in error
    assert _run(["--frames", folder / "frames", "--detector", "geometric", "--out", tmp_path / "x.json"]) == 2
    assert "the model detects none of front_translational" in capsys.readouterr().err
    assert _run(["--frames", folder / "frames", "--out", tmp_path / "x.json"]) == 2
    assert "give either --detections or --detector" in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()
