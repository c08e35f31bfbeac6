"""The fuzz test's table: valid inputs for every command, and bad ones derived from them.

``build_inputs`` writes one small valid input of every kind (a frame folder of 64x48 frames, a
TUM folder, an MCAP bag, checkerboard pairs with their calibration, a bin scan, a finished run
folder). Each ``Case`` copies the inputs it names into its own ``in/`` folder, breaks them
(``edit``), and runs ``argv``, where ``{in}`` and ``{out}`` stand for its ``in/`` and ``out/``
folders. ``--set`` cases are generated from the config dataclasses, a sample of fields of each
type per scenario.

A refused case must exit 2 with one line ``manipercept: error: ...`` naming ``mentions``, and
leave its folder as it was; an accepted one (``exit_code`` 0) must write ``output`` as strict
JSON (no NaN / Infinity).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import random
import re
import shutil
import struct
import typing
import zlib
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

Edit = Callable[[Path], None]


@dataclass(frozen=True)
class Case:
    """One command line on one (broken) input.

    Attributes:
        id: the pytest id, ``command-input-problem``.
        cause: the part of issue 16 the case checks (``image-reader``, ``output-path``, ...).
        argv: the arguments; ``{in}`` and ``{out}`` are the case's input and output folders.
        inputs: names in the valid inputs' folder copied into ``in/``.
        edit: what breaks them, given the case's folder (``in/`` and ``out/``).
        exit_code: 2 for a refusal, 0 for an input that is legal.
        mentions: what the error line must name (a file name, an option, a key).
        output: the file an accepted case writes, relative to ``out/``.
        needs: a subcommand that must exist (the case is skipped without it).
        skip: why the case cannot run here ("" when it can).
    """

    id: str
    cause: str
    argv: tuple[str, ...]
    inputs: tuple[str, ...] = ()
    edit: Edit | None = None
    exit_code: int = 2
    mentions: str = ""
    output: str = ""
    needs: str = ""
    skip: str = ""

    @property
    def timeout_s(self) -> float:
        """A simulated run still going after this started work on a bad input; a command on
        recorded data gets time for its first numba compile on a loaded machine."""
        return 15.0 if self.argv[0] in ("demo", "eval", "sweep", "bench") else 60.0

    def command_line(self, folder: Path) -> list[str]:
        """``argv`` with the case folder's paths filled in."""
        return [arg.format(**{"in": folder / "in", "out": folder / "out"}) for arg in self.argv]


# ---------------------------------------------------------------- valid inputs

FRAME_SIZE = (64, 48)  # width, height of the RGB-D frames
PAIR_SIZE = (320, 240)  # of the stereo pairs
PAIRS = 6
K_FRAMES = [[60.0, 0.0, 31.5], [0.0, 60.0, 23.5], [0.0, 0.0, 1.0]]


def build_inputs(folder: Path) -> None:
    """Writes one valid input of every kind the commands read into ``folder``."""
    from manipercept.calibrate import BoardSpec, calibrate_stereo
    from manipercept.core import CameraIntrinsics, RGBDFrame
    from manipercept.core.se3 import invert, make_T
    from manipercept.io import (
        write_bag,
        write_cloud,
        write_color,
        write_depth,
        write_frame_folder,
        write_intrinsics_json,
    )
    from manipercept.sim.calibration_board import random_board_poses, render_board
    from manipercept.sim.pellet_heap import HEAP_BIN, pellet_heap

    rng = np.random.default_rng(16)
    width, height = FRAME_SIZE
    intrinsics = CameraIntrinsics(np.array(K_FRAMES), width, height)
    depth = np.full((height, width), 1.0, np.float32)
    depth[14:30, 20:40] = 0.9  # a block on a table
    frames = [RGBDFrame(rng.integers(0, 255, (height, width, 3), dtype=np.uint8), depth, intrinsics,
                        stamp=1.0 + 0.1 * i, name=f"{i:06d}") for i in range(2)]
    write_frame_folder(folder / "frames", frames)
    write_bag(folder / "take.mcap", frames, intrinsics)
    mask = np.zeros((height, width), np.uint8)
    mask[16:28, 22:38] = 255
    cv2.imwrite(str(folder / "mask.png"), mask)
    _write_json(folder / "dets.json", {
        "000000": [{"label": "block", "box": [20, 14, 40, 30], "score": 0.9}],
        "000001": [{"label": "block", "box": [20, 14, 40, 30], "score": 0.8, "mask": "mask.png"}],
    })
    front = [{"label": "front_translational", "box": [20, 14, 40, 30], "mask": "mask.png"},
             {"label": "handle", "box": [26, 19, 34, 23]}]
    _write_json(folder / "fronts.json", {"000000": front, "000001": front})

    tum = folder / "tum"
    for frame in frames:
        write_color(tum / "rgb" / f"{frame.name}.png", frame.color)
        write_depth(tum / "depth" / f"{frame.name}.png", frame.depth_image(), 5000.0)
    (tum / "rgb.txt").write_text("# timestamp filename\n" + "".join(f"{1 + i}.0 rgb/00000{i}.png\n" for i in range(2)))
    write_intrinsics_json(tum / "intrinsics.json", intrinsics, 5000.0)
    (tum / "depth.txt").write_text("".join(f"{1 + i}.01 depth/00000{i}.png\n" for i in range(2)))

    pair_width, pair_height = PAIR_SIZE
    camera = CameraIntrinsics(np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]]), pair_width, pair_height)
    T_left_right = make_T(np.eye(3), [0.06, 0.0, 0.0])
    board = BoardSpec(6, 5, 0.03)
    poses = random_board_poses(rng, PAIRS, camera, camera, T_left_right, board)
    T_right_left = invert(T_left_right)
    pairs = [(f"L{i}.png", render_board(camera, T, board, rng), render_board(camera, T_right_left @ T, board, rng))
             for i, T in enumerate(poses)]
    stereo = folder / "stereo"
    stereo.mkdir()
    for i, (_, left, right) in enumerate(pairs):
        cv2.imwrite(str(stereo / f"L{i}.png"), left)
        cv2.imwrite(str(stereo / f"R{i}.png"), right)
    calibrate_stereo(pairs, board).to_json(folder / "calib.json")
    _write_json(folder / "locate.json", {"L0": [{"label": "board", "box": [100, 80, 220, 160]}]})

    # Four pellets in a bin, scanned from above (world z up) on a 1 mm grid: a second's run.
    heap = pellet_heap(count=4, seed=0, spacing=0.001)
    write_cloud(folder / "scan.ply", heap.points_world)
    write_cloud(folder / "scan.pcd", heap.points_world)
    write_cloud(folder / "scans" / "scan1.ply", heap.points_world)  # a folder of scans (bin-scan --cloud DIR)
    write_cloud(folder / "scans" / "scan2.pcd", heap.points_world)
    _write_json(folder / "bin.json", {"inner_min": list(HEAP_BIN.inner_min), "inner_max": list(HEAP_BIN.inner_max),
                                      "floor_z": HEAP_BIN.floor_z, "wall_top_z": HEAP_BIN.wall_top_z})
    _write_json(folder / "cam.json", {"width": width, "height": height,
                                      "intrinsic_matrix": np.array(K_FRAMES).ravel(order="F").tolist()})
    _write_json(folder / "pose.json", {"T_world_camera": [[1, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, 0.5], [0, 0, 0, 1]]})
    write_color(folder / "scan_image.png", frames[0].color)

    run = folder / "run"
    run.mkdir()
    _write_json(run / "config.json", {"scenario": "tabletop", "episodes": 1, "seed": 0})
    (run / "episodes.jsonl").write_text('{"episode": 0}\n')
    _write_json(run / "metrics.json", {"episodes": 1})
    (run / "report.md").write_text("# an earlier run\n")


# ---------------------------------------------------------------- edits

def _write_json(path: Path, data: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=1))  # NaN and Infinity as Python writes them


def edits(*steps: Edit) -> Edit:
    """The steps one after the other."""
    def apply(folder: Path) -> None:
        for step in steps:
            step(folder)
    return apply


def zero_byte(name: str) -> Edit:
    return lambda folder: (folder / name).write_bytes(b"")


def truncated(name: str) -> Edit:
    def apply(folder: Path) -> None:
        data = (folder / name).read_bytes()
        (folder / name).write_bytes(data[: len(data) // 2])
    return apply


def random_bytes(name: str) -> Edit:
    return lambda folder: (folder / name).write_bytes(np.random.default_rng(16).bytes(3000))


def png_claiming(name: str, width: int = 100_000, height: int = 100_000, bit_depth: int = 8) -> Edit:
    """A PNG whose header claims ``width`` x ``height`` pixels, with hardly any data."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    colour_type = 2 if bit_depth == 8 else 0
    header = struct.pack(">IIBBBBB", width, height, bit_depth, colour_type, 0, 0, 0)
    data = (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(b"\0" * 64))
            + chunk(b"IEND", b""))
    return lambda folder: (folder / name).write_bytes(data)


def text(name: str, content: str) -> Edit:
    def apply(folder: Path) -> None:
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / name).write_text(content)
    return apply


def json_edit(name: str, change: Callable[[Any], object]) -> Edit:
    """Rewrites the JSON file after ``change`` changed its data in place."""
    def apply(folder: Path) -> None:
        data = json.loads((folder / name).read_text())
        change(data)
        _write_json(folder / name, data)
    return apply


def json_replace(name: str, replacement: Callable[[Any], Any]) -> Edit:
    """Rewrites the JSON file with ``replacement(data)``."""
    def apply(folder: Path) -> None:
        _write_json(folder / name, replacement(json.loads((folder / name).read_text())))
    return apply


def image(name: str, pixels: np.ndarray) -> Edit:
    def apply(folder: Path) -> None:
        if not cv2.imwrite(str(folder / name), pixels):
            raise OSError(f"cannot write {name}")
    return apply


def array(name: str, values: np.ndarray) -> Edit:
    return lambda folder: np.save(folder / name, values)


def removed(name: str) -> Edit:
    def apply(folder: Path) -> None:
        path = folder / name
        shutil.rmtree(path) if path.is_dir() else path.unlink()
    return apply


def folder_at(name: str) -> Edit:
    return lambda folder: (folder / name).mkdir(parents=True)


def earlier_run(name: str) -> Edit:
    """A finished run folder (config, episodes, metrics, report) at ``name``."""
    def apply(folder: Path) -> None:
        shutil.copytree(folder / "in" / "run", folder / name)
    return apply


def read_only(name: str) -> Edit:
    def apply(folder: Path) -> None:
        (folder / name).mkdir(parents=True, exist_ok=True)
        (folder / name).chmod(0o555)
    return apply


ROOT_SKIP = "root writes into read-only folders" if hasattr(os, "geteuid") and os.geteuid() == 0 else ""
# Where not even root can create a file, though os.access says it may: a check must try.
UNWRITABLE = "/proc/manipercept-fuzz"
UNWRITABLE_SKIP = "" if Path("/proc/self").is_dir() else "no /proc here"

# ---------------------------------------------------------------- cases per command

_CORRUPTIONS: dict[str, Callable[[str], Edit]] = {
    "zero-byte": zero_byte, "truncated": truncated, "random-bytes": random_bytes, "huge-header": png_claiming,
}


def _output_cases(prefix: str, argv: tuple[str, ...], inputs: tuple[str, ...], out_name: str) -> Iterator[Case]:
    """``--out`` that is a folder, lies under a file, is in a read-only folder or where nothing
    can be created; ``argv`` ends with ``--out`` and ``{out}/<out_name>`` is where it writes."""
    target = f"out/{out_name}"
    yield Case(f"{prefix}-out-is-a-folder", "output-path", argv + (f"{{out}}/{out_name}",), inputs,
               folder_at(target), mentions=out_name)
    yield Case(f"{prefix}-out-under-a-file", "output-path", argv + (f"{{out}}/file/{out_name}",), inputs,
               text("out/file", "a file, not a folder\n"), mentions="file")
    yield Case(f"{prefix}-out-read-only", "output-path", argv + (f"{{out}}/locked/{out_name}",), inputs,
               read_only("out/locked"), mentions="locked", skip=ROOT_SKIP)
    yield Case(f"{prefix}-out-unwritable", "output-path", argv + (f"{UNWRITABLE}/{out_name}",), inputs,
               mentions=UNWRITABLE, skip=UNWRITABLE_SKIP)


def _intrinsics_breaks(file: str) -> dict[str, tuple[Edit, str]]:
    """name -> (a break of the Open3D intrinsics JSON ``file``, what the error names)."""
    def matrix(change: Callable[[list], object]) -> Callable[[dict], object]:
        return lambda data: change(data["intrinsic_matrix"])

    def setter(key: str, value: Any) -> Callable[[dict], None]:
        return lambda data: data.__setitem__(key, value)

    def transposed(data: dict) -> None:  # row-major: the bottom row becomes cx cy 1
        data["intrinsic_matrix"] = np.array(K_FRAMES).ravel().tolist()

    changes: dict[str, tuple[Callable[[dict], object], str]] = {
        "missing-matrix": (lambda data: data.pop("intrinsic_matrix"), "intrinsic_matrix"),
        "fx-negative": (matrix(lambda m: m.__setitem__(0, -60.0)), ""),
        "fx-zero": (matrix(lambda m: m.__setitem__(0, 0.0)), ""),
        "fy-zero": (matrix(lambda m: m.__setitem__(4, 0.0)), ""),
        "principal-point-far-out": (matrix(lambda m: m.__setitem__(6, 10_000.0)), ""),
        "transposed-matrix": (transposed, ""),
        "null-in-matrix": (matrix(lambda m: m.__setitem__(4, None)), "intrinsic_matrix"),
        "nan-in-matrix": (matrix(lambda m: m.__setitem__(0, float("nan"))), "intrinsic_matrix"),
        "eight-entries": (matrix(lambda m: m.pop()), "intrinsic_matrix"),
        "width-string": (setter("width", "64"), "width"),
        "width-zero": (setter("width", 0), "width"),
        "size-other-than-images": (lambda data: data.update(width=640, height=480), ""),
        "depth-scale-zero": (setter("depth_scale", 0), "depth_scale"),
        "depth-scale-negative": (setter("depth_scale", -1000), "depth_scale"),
        "depth-scale-string": (setter("depth_scale", "mm"), "depth_scale"),
        "depth-encoding-unknown": (setter("depth_encoding", "banana"), "banana"),
        "distortion-strings": (setter("distortion", ["a", "b"]), "distortion"),
    }
    breaks = {name: (json_edit(file, change), mentions or Path(file).name)
              for name, (change, mentions) in changes.items()}
    return breaks | {"not-an-object": (json_replace(file, lambda data: [data]), Path(file).name)}


def _file_breaks(name: str) -> dict[str, Edit]:
    """The JSON file ``name`` empty, cut in half, or random bytes."""
    return {"zero-byte": zero_byte(name), "truncated": truncated(name), "random-bytes": random_bytes(name)}


def frame_cases() -> Iterator[Case]:
    """centroids and info on frame folders, TUM folders and bags."""
    centroids = ("centroids", "--frames", "{in}/frames", "--detections", "{in}/dets.json", "--out", "{out}/OUT.json")
    frame_inputs = ("frames", "dets.json", "mask.png")
    check = ("info", "{in}/frames", "--check")
    yield Case("centroids-valid", "baseline", centroids, frame_inputs, exit_code=0, output="OUT.json")
    # Without --detections a detector runs (issue 15): geometric by default, or a named one.
    detect = ("centroids", "--frames", "{in}/frames", "--out", "{out}/OUT.json")
    yield Case("centroids-geometric-valid", "baseline", detect, ("frames",), exit_code=0, output="OUT.json")
    yield Case("centroids-detector-unknown", "detector", (*detect, "--detector", "banana"), ("frames",),
               mentions="--detector")
    yield Case("centroids-detector-and-detections", "detector", (*centroids, "--detector", "geometric"),
               frame_inputs, mentions="--detector")
    yield Case("centroids-classes-without-model", "detector", (*detect, "--classes", "{in}/names.txt"),
               ("frames",), text("in/names.txt", "block\n"), mentions="--classes")
    for name, edit in {"missing": None, "zero-byte": text("in/model.onnx", ""),
                       "not-onnx": text("in/model.onnx", "not a model")}.items():
        yield Case(f"centroids-onnx-model-{name}", "detector", (*detect, "--detector", "onnx:{in}/model.onnx"),
                   ("frames",), edit, mentions="model.onnx")
    yield Case("info-check-valid", "baseline", check, ("frames",), exit_code=0)
    for name, corrupt in _CORRUPTIONS.items():
        for stream, file in (("colour", "color/000001.png"), ("depth", "depth/000001.png")):
            edit = corrupt(f"in/frames/{file}") if name != "huge-header" else png_claiming(
                f"in/frames/{file}", bit_depth=8 if stream == "colour" else 16)
            yield Case(f"centroids-{stream}-{name}", "image-reader", centroids, frame_inputs, edit,
                       mentions="000001.png")
            yield Case(f"info-check-{stream}-{name}", "image-reader", check, ("frames",), edit, mentions="000001.png")
    colour_jpeg = edits(removed("in/frames/color/000001.png"), image("in/frames/color/000001.jpg",
                                                                       np.full((48, 64, 3), 99, np.uint8)))
    for name, edit in {"jpeg-zero-byte": zero_byte("in/frames/color/000001.jpg"),
                       "jpeg-truncated": truncated("in/frames/color/000001.jpg")}.items():
        yield Case(f"centroids-colour-{name}", "image-reader", centroids, frame_inputs, edits(colour_jpeg, edit),
                   mentions="000001.jpg")
    depth_png, npy = "in/frames/depth/000001.png", "in/frames/depth/000001.npy"
    inconsistent: dict[str, tuple[Edit, str]] = {
        "depth-8-bit": (image(depth_png, np.full((48, 64), 200, np.uint8)), "000001.png"),
        "depth-other-size": (image(depth_png, np.full((24, 32), 1000, np.uint16)), "000001.png"),
        "depth-three-channels": (image(depth_png, np.full((48, 64, 3), 1000, np.uint16)), "000001.png"),
        "depth-npy-float64": (edits(removed(depth_png), array(npy, np.ones((48, 64)))), "000001.npy"),
        "depth-npy-3d": (edits(removed(depth_png), array(npy, np.ones((48, 64, 3), np.float32))), "000001.npy"),
        "depth-npy-truncated": (edits(removed(depth_png), array(npy, np.ones((48, 64), np.float32)),
                                      truncated(npy)), "000001.npy"),
        "colour-other-size": (image("in/frames/color/000001.png", np.zeros((60, 80, 3), np.uint8)), "000001.png"),
        "colour-16-bit": (image("in/frames/color/000001.png", np.zeros((48, 64, 3), np.uint16)), "000001.png"),
    }
    for name, (edit, mentions) in inconsistent.items():
        yield Case(f"centroids-{name}", "image-reader", centroids, frame_inputs, edit, mentions=mentions)
        yield Case(f"info-check-{name}", "image-reader", check, ("frames",), edit, mentions=mentions)
    # No reading anywhere is a legal frame: nothing is located, and the output says so in JSON.
    for name, edit in {"depth-all-zero": image(depth_png, np.zeros((48, 64), np.uint16)),
                       "depth-all-nan": edits(removed(depth_png), array(npy, np.full((48, 64), np.nan, np.float32)))
                       }.items():
        yield Case(f"centroids-{name}", "nan-null", centroids, frame_inputs, edit, exit_code=0, output="OUT.json")
        yield Case(f"info-check-{name}", "nan-null", check, ("frames",), edit, exit_code=0)

    for name, (edit, mentions) in _intrinsics_breaks("in/frames/intrinsics.json").items():
        if name == "size-other-than-images":
            mentions = "000000.png"  # the first frame that does not fit
        yield Case(f"info-check-intrinsics-{name}", "intrinsics", check, ("frames",), edit, mentions=mentions)
        yield Case(f"centroids-intrinsics-{name}", "intrinsics", centroids, frame_inputs, edit, mentions=mentions)
        if name != "size-other-than-images":  # the listing reads no pixels
            yield Case(f"info-intrinsics-{name}", "intrinsics", ("info", "{in}/frames"), ("frames",), edit,
                       mentions=mentions)
    for name, edit in _file_breaks("in/frames/intrinsics.json").items():
        yield Case(f"info-intrinsics-{name}", "intrinsics", ("info", "{in}/frames"), ("frames",), edit,
                   mentions="intrinsics.json")

    structure: dict[str, tuple[Edit, str]] = {
        "no-color-folder": (removed("in/frames/color"), "color"),
        "depth-file-missing": (removed("in/frames/depth/000001.png"), "000001"),
        "no-frames": (edits(*(removed(f"in/frames/{s}/00000{i}.png") for s in ("color", "depth") for i in (0, 1))),
                      "color"),
        "two-files-one-stem": (image("in/frames/color/000001.jpg", np.zeros((48, 64, 3), np.uint8)), "000001"),
    }
    for name, (edit, mentions) in structure.items():
        yield Case(f"centroids-frames-{name}", "frame-folder", centroids, frame_inputs, edit, mentions=mentions)
    yield Case("centroids-frames-missing", "frame-folder", centroids, ("dets.json",), mentions="frames")
    yield Case("centroids-frames-a-plain-file", "frame-folder", centroids, ("dets.json",),
               text("in/frames", "not a folder\n"), mentions="frames")

    tum = ("centroids", "--frames", "{in}/tum", "--detections", "{in}/dets.json", "--out", "{out}/OUT.json")
    tum_breaks: dict[str, tuple[Edit, str]] = {
        "rgb-txt-line-without-file": (text("in/tum/rgb.txt", "1.0\n2.0 rgb/000001.png\n"), "rgb.txt"),
        "rgb-txt-random-bytes": (random_bytes("in/tum/rgb.txt"), "rgb.txt"),
        "rgb-txt-zero-byte": (zero_byte("in/tum/rgb.txt"), "tum"),
        "depth-txt-missing": (removed("in/tum/depth.txt"), "depth.txt"),
        "listed-image-missing": (removed("in/tum/rgb/000001.png"), "000001.png"),
        "listed-image-zero-byte": (zero_byte("in/tum/rgb/000001.png"), "000001.png"),
        "no-pair-in-time": (text("in/tum/depth.txt", "100.0 depth/000000.png\n"), "tum"),
        "stamp-nan": (text("in/tum/rgb.txt", "nan rgb/000000.png\n2.0 rgb/000001.png\n"), "rgb.txt"),
    }
    yield Case("centroids-tum-valid", "baseline", tum, ("tum", "dets.json", "mask.png"), exit_code=0,
               output="OUT.json")
    for name, (edit, mentions) in tum_breaks.items():
        yield Case(f"centroids-tum-{name}", "frame-folder", tum, ("tum", "dets.json", "mask.png"), edit,
                   mentions=mentions)

    bag = ("centroids", "--frames", "{in}/take.mcap", "--detections", "{in}/dets.json", "--out", "{out}/OUT.json")
    bag_inputs = ("take.mcap", "dets.json", "mask.png")
    yield Case("centroids-bag-valid", "baseline", bag, bag_inputs, exit_code=0, output="OUT.json")
    for name, edit in _file_breaks("in/take.mcap").items():
        yield Case(f"centroids-bag-{name}", "bag", bag, bag_inputs, edit, mentions="take.mcap")
        yield Case(f"info-check-bag-{name}", "bag", ("info", "{in}/take.mcap", "--check"), ("take.mcap",), edit,
                   mentions="take.mcap")

    bag_folder = ("centroids", "--frames", "{in}/bag", "--detections", "{in}/dets.json", "--out", "{out}/OUT.json")
    metadata = {"metadata-random-bytes": None, "metadata-not-a-bag": "rosbag2_bagfile_information: 5\n"}
    for name, content in metadata.items():
        edit = random_bytes("in/bag/metadata.yaml") if content is None else text("in/bag/metadata.yaml", content)
        yield Case(f"centroids-bag-folder-{name}", "bag", bag_folder, ("dets.json",),
                   edits(folder_at("in/bag"), edit), mentions="bag")
        yield Case(f"info-bag-folder-{name}", "bag", ("info", "{in}/bag"), (), edits(folder_at("in/bag"), edit),
                   mentions="bag")

    yield from detection_cases(centroids, frame_inputs, "centroids", "dets.json", "000001", mask=True)
    labels = {"no-equals": "block", "unknown-role": "wheel=wheel", "empty-label": "block="}
    for name, value in labels.items():
        yield Case(f"centroids-labels-{name}", "options", centroids + ("--labels", value), frame_inputs,
                   mentions="--labels")
    for value in ("0", "-1000", "nan", "inf"):
        yield Case(f"centroids-depth-scale-{value}", "options", centroids + ("--depth-scale", value), frame_inputs,
                   mentions="--depth-scale")
    yield from _output_cases("centroids", centroids[:-1], frame_inputs, "OUT.json")


def detection_cases(argv: tuple[str, ...], inputs: tuple[str, ...], command: str, file: str, stem: str,
                    mask: bool) -> Iterator[Case]:
    """Broken detection records in ``in/<file>`` (the entry of frame ``stem``)."""
    path = f"in/{file}"

    def first(change: Callable[[dict], None]) -> Edit:
        return json_edit(path, lambda data: change(data[stem][0]))

    def setter(key: str, value: Any) -> Callable[[dict], None]:
        return lambda item: item.__setitem__(key, value)

    box = {"reversed": [40, 30, 20, 14], "three-numbers": [1, 2, 3], "strings": ["0", "0", "9", "9"],
           "nan": [float("nan"), 0, 9, 9], "infinite": [0, 0, float("inf"), 9], "booleans": [True, 0, 9, 9]}
    breaks: dict[str, Edit] = {
        "score-high": first(setter("score", "high")),
        "score-nan": first(setter("score", float("nan"))),
        "score-null": first(setter("score", None)),
        "score-negative": first(setter("score", -0.5)),
        "label-missing": first(lambda item: item.pop("label")),
        "entry-not-a-list": json_edit(path, lambda data: data.__setitem__(stem, {"label": "block"})),
        "not-an-object": json_replace(path, lambda data: [data]),
        **{f"box-{name}": first(setter("box", value)) for name, value in box.items()},
        **{f"file-{name}": edit for name, edit in _file_breaks(path).items()},
    }
    if mask:
        mask_path = "in/mask.png"
        breaks |= {
            "mask-other-size": image(mask_path, np.full((24, 32), 255, np.uint8)),
            "mask-missing": removed(mask_path),
            "mask-zero-byte": zero_byte(mask_path),
            "mask-random-bytes": random_bytes(mask_path),
            "mask-huge-header": png_claiming(mask_path),
            "mask-not-a-string": first(setter("mask", 5)),
        }
    for name, edit in breaks.items():
        # A mask of another size is named by its detection in the file (the record keeps no path).
        mentions = "mask.png" if name.startswith("mask-") and name not in ("mask-not-a-string", "mask-other-size") \
            else file
        yield Case(f"{command}-detections-{name}", "detections", argv, inputs, edit, mentions=mentions)
    legal = {
        "unknown-label": first(setter("label", "teapot")),
        "empty-list": json_edit(path, lambda data: data.__setitem__(stem, [])),
        "box-outside-image": first(setter("box", [500, 500, 600, 600])),
        # A zero-width box holds no pixel: the pipeline reports it as skipped (a real detector's
        # degenerate output, not a malformed file).
        "box-empty": first(setter("box", [20, 14, 20, 30])),
    }
    for name, edit in legal.items():
        yield Case(f"{command}-detections-{name}", "detections", argv, inputs, edit, exit_code=0,
                   output=argv[-1].removeprefix("{out}/"))


def _calibration_breaks() -> dict[str, tuple[Edit, str]]:
    """Broken ``in/calib.json`` (and its maps), and what the error names."""
    def setter(key: str, value: Callable[[Any], Any]) -> Edit:
        return json_edit("in/calib.json", lambda data: data.__setitem__(key, value(data[key])))

    def entry(key: str, row: int, column: int, value: Any) -> Edit:
        return json_edit("in/calib.json", lambda data: data[key][row].__setitem__(column, value))

    return {
        "null-in-K": (entry("K_left", 0, 0, None), "calib.json"),
        "nan-in-K": (entry("K_left", 0, 0, float("nan")), "calib.json"),
        "string-in-P1": (entry("P1", 0, 0, "f"), "calib.json"),
        "zero-baseline": (setter("T", lambda T: [0.0, 0.0, 0.0]), "calib.json"),
        "K-not-a-camera": (setter("K_right", lambda K: [[0, 0, 0], [0, 0, 0], [0, 0, 0]]), "calib.json"),
        "R-not-a-rotation": (setter("R1", lambda R: [[2, 0, 0], [0, 2, 0], [0, 0, 2]]), "calib.json"),
        "missing-key": (json_edit("in/calib.json", lambda data: data.pop("Q")), "calib.json"),
        # The maps beside the file may be named instead: they no longer fit.
        "image-size-other": (setter("image_size", lambda size: [640, 480]), "calib"),
        "image-size-negative": (setter("image_size", lambda size: [-320, 240]), "calib"),
        "maps-zero-byte": (zero_byte("in/calib.maps.npz"), "calib.maps.npz"),
        "maps-truncated": (truncated("in/calib.maps.npz"), "calib.maps.npz"),
        **{f"file-{name}": (edit, "calib.json") for name, edit in _file_breaks("in/calib.json").items()},
    }


def stereo_cases() -> Iterator[Case]:
    """stereo disparity and stereo locate."""
    pair = ("--left", "{in}/stereo/L0.png", "--right", "{in}/stereo/R0.png")
    disparity = ("stereo", "disparity", *pair, "--max-disparity", "32", "--out", "{out}/D.npy")
    calibrated = ("stereo", "disparity", *pair, "--calib", "{in}/calib.json", "--max-disparity", "32",
                  "--out", "{out}/D.npy")
    inputs = ("stereo", "calib.json", "calib.maps.npz")
    yield Case("stereo-disparity-valid", "baseline", disparity, inputs, exit_code=0, output="D.npy")
    yield Case("stereo-disparity-calibrated-valid", "baseline", calibrated, inputs, exit_code=0, output="D.npy")
    for name, corrupt in _CORRUPTIONS.items():
        for side, file in (("left", "L0.png"), ("right", "R0.png")):
            yield Case(f"stereo-disparity-{side}-{name}", "image-reader", disparity, inputs,
                       corrupt(f"in/stereo/{file}"), mentions=file)
    yield Case("stereo-disparity-sizes-differ", "image-reader", disparity, inputs,
               image("in/stereo/R0.png", np.zeros((120, 160), np.uint8)), mentions="R0.png")
    for value in ("0", "-16", "320", "1000", str(10**12)):
        yield Case(f"stereo-disparity-max-disparity-{value}", "stereo-range",
                   ("stereo", "disparity", *pair, "--max-disparity", value, "--out", "{out}/D.npy"), inputs,
                   mentions="--max-disparity")
    yield Case("stereo-disparity-out-suffix-txt", "output-path", disparity[:-1] + ("{out}/D.txt",), inputs,
               mentions="--out")
    yield from _output_cases("stereo-disparity", disparity[:-1], inputs, "D.npy")
    yield from _output_cases("stereo-disparity-pfm", disparity[:-1], inputs, "D.pfm")
    for name, (edit, mentions) in _calibration_breaks().items():
        yield Case(f"stereo-disparity-calib-{name}", "calibration-file", calibrated, inputs, edit, mentions=mentions)

    locate = ("stereo", "locate", *pair, "--calib", "{in}/calib.json", "--detections", "{in}/locate.json",
              "--out", "{out}/POS.json")
    locate_inputs = (*inputs, "locate.json")
    yield Case("stereo-locate-valid", "baseline", locate, locate_inputs, exit_code=0, output="POS.json")
    yield from detection_cases(locate, locate_inputs, "stereo-locate", "locate.json", "L0", mask=False)
    yield Case("stereo-locate-detections-no-entry-for-the-image", "detections", locate, locate_inputs,
               json_replace("in/locate.json", lambda data: {"L9": data["L0"]}), mentions="locate.json")
    for name in ("null-in-K", "zero-baseline", "K-not-a-camera", "image-size-other", "file-zero-byte"):
        edit, mentions = _calibration_breaks()[name]
        yield Case(f"stereo-locate-calib-{name}", "calibration-file", locate, locate_inputs, edit, mentions=mentions)
    yield Case("stereo-locate-left-zero-byte", "image-reader", locate, locate_inputs, zero_byte("in/stereo/L0.png"),
               mentions="L0.png")
    yield from _output_cases("stereo-locate", locate[:-1], locate_inputs, "POS.json")


def calibrate_cases() -> Iterator[Case]:
    """calibrate stereo."""
    calibrate = ("calibrate", "stereo", "--left", "{in}/stereo/L*.png", "--right", "{in}/stereo/R*.png",
                 "--board", "6x5", "--square", "0.03", "--out", "{out}/CALIB.json")
    inputs = ("stereo",)
    yield Case("calibrate-stereo-valid", "baseline", calibrate, inputs, exit_code=0, output="CALIB.json")
    for name, corrupt in _CORRUPTIONS.items():
        yield Case(f"calibrate-stereo-left-{name}", "image-reader", calibrate, inputs, corrupt("in/stereo/L2.png"),
                   mentions="L2.png")
    yield Case("calibrate-stereo-sizes-differ", "image-reader", calibrate, inputs,
               image("in/stereo/R2.png", np.zeros((120, 160), np.uint8)), mentions="R2.png")
    same = calibrate[:5] + ("{in}/stereo/L*.png",) + calibrate[6:]
    yield Case("calibrate-stereo-same-images-left-and-right", "calibration-file", same, inputs, mentions="L0.png")
    yield Case("calibrate-stereo-no-board-in-view", "calibration-file", calibrate, inputs,
               edits(*(image(f"in/stereo/{side}{i}.png", np.full((240, 320), 128, np.uint8))
                       for side in "LR" for i in range(PAIRS))), mentions="")
    yield Case("calibrate-stereo-counts-differ", "options", calibrate, inputs, removed("in/stereo/R5.png"),
               mentions="--left/--right")
    yield Case("calibrate-stereo-glob-matches-nothing", "options",
               calibrate[:3] + ("{in}/stereo/none*.png",) + calibrate[4:], inputs, mentions="--left")
    board_at, square_at = calibrate.index("6x5"), calibrate.index("0.03")
    for value in ("9x", "2x2", "0x0", "6x5x4"):
        yield Case(f"calibrate-stereo-board-{value}", "options",
                   calibrate[:board_at] + (value,) + calibrate[board_at + 1:], inputs, mentions="--board")
    for value in ("0", "-0.03", "nan", "inf"):
        yield Case(f"calibrate-stereo-square-{value}", "options",
                   calibrate[:square_at] + (value,) + calibrate[square_at + 1:], inputs, mentions="--square")
    yield from _output_cases("calibrate-stereo", calibrate[:-1], inputs, "CALIB.json")


def bin_scan_cases() -> Iterator[Case]:
    """bin-scan, and info on clouds."""
    scan = ("bin-scan", "--cloud", "{in}/scan.ply", "--bin", "{in}/bin.json", "--out", "{out}/POSES.json")
    with_image = scan[:-2] + ("--image", "{in}/scan_image.png", "--camera", "{in}/cam.json", "--calib",
                              "{in}/pose.json", "--out", "{out}/POSES.json")
    inputs = ("scan.ply", "scan.pcd", "bin.json", "cam.json", "pose.json", "scan_image.png")
    yield Case("bin-scan-valid", "baseline", scan, inputs, exit_code=0, output="POSES.json")
    yield Case("bin-scan-with-image-valid", "baseline", with_image, inputs, exit_code=0, output="POSES.json")
    pcd = ("bin-scan", "--cloud", "{in}/scan.pcd") + scan[3:]
    nan_points = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n" \
                 "end_header\nnan nan nan\nnan 0 0\n0 nan 0\n"
    clouds: dict[str, tuple[tuple[str, ...], Edit, str]] = {
        **{f"ply-{name}": (scan, edit, "scan.ply") for name, edit in _file_breaks("in/scan.ply").items()},
        **{f"pcd-{name}": (pcd, edit, "scan.pcd") for name, edit in _file_breaks("in/scan.pcd").items()},
        "ply-header-only": (scan, text("in/scan.ply", nan_points.split("nan nan")[0]), "scan.ply"),
        "ply-all-nan": (scan, text("in/scan.ply", nan_points), "scan.ply"),
        "pcd-claims-a-billion-points": (pcd, text("in/scan.pcd", "VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\n"
                                                  "COUNT 1 1 1\nWIDTH 1000000000\nHEIGHT 1\nPOINTS 1000000000\n"
                                                  "DATA ascii\n0 0 0\n"), "scan.pcd"),
    }
    for name, (argv, edit, mentions) in clouds.items():
        yield Case(f"bin-scan-cloud-{name}", "cloud", argv, inputs, edit, mentions=mentions)
        # info describes a cloud without finite points (it says "0 finite").
        legal = name == "ply-all-nan"
        yield Case(f"info-cloud-{name}", "cloud", ("info", argv[2]), inputs, edit, exit_code=0 if legal else 2,
                   mentions=mentions)
    radius_at = len(scan) - 2
    for value in ("0", "-0.006", "nan", "inf"):
        yield Case(f"bin-scan-radius-{value}", "options", scan[:radius_at] + ("--radius", value) + scan[radius_at:],
                   inputs, mentions="--radius")
    for name, value in {"words": "abc", "reversed": "0.02:0.01", "zero": "0:0.01", "nan": "nan:0.01"}.items():
        yield Case(f"bin-scan-height-{name}", "options", scan[:radius_at] + ("--height", value) + scan[radius_at:],
                   inputs, mentions="--height")
    bins: dict[str, Edit] = {
        "missing-key": json_edit("in/bin.json", lambda data: data.pop("floor_z")),
        "inner-reversed": json_edit("in/bin.json", lambda data: data.update(inner_min=data["inner_max"],
                                                                            inner_max=data["inner_min"])),
        "floor-above-walls": json_edit("in/bin.json", lambda data: data.update(floor_z=0.1, wall_top_z=0.05)),
        "nan-floor": json_edit("in/bin.json", lambda data: data.update(floor_z=float("nan"))),
        "misses-the-cloud": json_edit("in/bin.json", lambda data: data.update(inner_min=[5, 5], inner_max=[6, 6])),
        **_file_breaks("in/bin.json"),
    }
    for name, edit in bins.items():
        yield Case(f"bin-scan-bin-{name}", "options", scan, inputs, edit,
                   mentions="scan.ply" if name == "misses-the-cloud" else "bin.json")
    for name, (edit, mentions) in _intrinsics_breaks("in/cam.json").items():
        if name.startswith("depth-") or name == "size-other-than-images":
            continue
        yield Case(f"bin-scan-camera-{name}", "intrinsics", with_image, inputs, edit, mentions=mentions)
    poses: dict[str, Edit] = {
        "not-rigid": json_edit("in/pose.json", lambda data: data["T_world_camera"][0].__setitem__(0, 2)),
        "null-entry": json_edit("in/pose.json", lambda data: data["T_world_camera"][0].__setitem__(3, None)),
        "missing-key": text("in/pose.json", "{}"),
        **_file_breaks("in/pose.json"),
    }
    for name, edit in poses.items():
        yield Case(f"bin-scan-pose-{name}", "options", with_image, inputs, edit, mentions="pose.json")
    for name, corrupt in _CORRUPTIONS.items():
        yield Case(f"bin-scan-image-{name}", "image-reader", with_image, inputs, corrupt("in/scan_image.png"),
                   mentions="scan_image.png")
    yield Case("bin-scan-image-other-size", "image-reader", with_image, inputs,
               image("in/scan_image.png", np.zeros((60, 80, 3), np.uint8)), mentions="scan_image.png")
    yield Case("bin-scan-image-without-camera", "options", scan[:-2] + ("--image", "{in}/scan_image.png") + scan[-2:],
               inputs, mentions="--image")
    yield from _output_cases("bin-scan", scan[:-1], inputs, "POSES.json")


def usage_cases() -> Iterator[Case]:
    """Options argparse refuses (a word for a number, a required option left out): one line
    too, not argparse's usage block."""
    usage = {
        "stereo-disparity-max-disparity-word": ("stereo", "disparity", "--left", "{in}/stereo/L0.png", "--right",
                                                "{in}/stereo/R0.png", "--max-disparity", "abc", "--out",
                                                "{out}/D.npy"),
        "bench-repeats-word": ("bench", "obb", "--repeats", "abc", "--out", "{out}/bench"),
        "eval-episodes-word": ("eval", "tabletop", "--episodes", "x", "--out", "{out}/run"),
        "centroids-no-out": ("centroids", "--frames", "{in}/frames", "--detections", "{in}/dets.json"),
        "info-depth-encoding-unknown": ("info", "{in}/frames", "--depth-encoding", "banana"),
    }
    for name, argv in usage.items():
        yield Case(f"{name}", "argparse", argv, ("frames", "dets.json", "stereo"))


def run_cases() -> Iterator[Case]:
    """demo, eval, bench and report: counts, names and run folders (no episode may start)."""
    quick = ("--episodes", "1", "--no-record")
    yield Case("eval-print-config-valid", "baseline", ("eval", "tabletop", "--print-config"), exit_code=0)
    yield Case("eval-list-valid", "baseline", ("eval", "--list"), exit_code=0)
    yield Case("eval-unknown-scenario", "names", ("eval", "banana", "--out", "{out}/run"), mentions="banana")
    yield Case("eval-no-scenario", "names", ("eval", "--out", "{out}/run"), mentions="scenario")
    for value in ("0", "-1"):
        yield Case(f"eval-episodes-{value}", "counts", ("eval", "tabletop", "--episodes", value, "--out", "{out}/run"),
                   mentions="--episodes")
    yield Case("eval-jobs-0", "counts", ("eval", "tabletop", *quick, "--jobs", "0", "--out", "{out}/run"),
               mentions="--jobs")
    yield Case("eval-seed-negative", "counts", ("eval", "tabletop", *quick, "--seed", "-1", "--out", "{out}/run"),
               mentions="--seed")
    yield Case("eval-no-out", "output-path", ("eval", "tabletop", *quick), mentions="--out")
    yield Case("eval-out-is-a-file", "output-path", ("eval", "tabletop", *quick, "--out", "{out}/run"),
               edit=text("out/run", "a file\n"), mentions="run")
    yield Case("eval-out-under-a-file", "output-path", ("eval", "tabletop", *quick, "--out", "{out}/file/run"),
               edit=text("out/file", "a file\n"), mentions="file")
    yield Case("eval-out-read-only", "output-path", ("eval", "tabletop", *quick, "--out", "{out}/locked/run"),
               edit=read_only("out/locked"), mentions="locked", skip=ROOT_SKIP)
    yield Case("eval-out-unwritable", "output-path", ("eval", "tabletop", *quick, "--out", f"{UNWRITABLE}/run"),
               mentions=UNWRITABLE, skip=UNWRITABLE_SKIP)
    yield Case("eval-existing-run-folder", "run-folder", ("eval", "tabletop", *quick, "--out", "{out}/run"),
               ("run",), earlier_run("out/run"), mentions="run")
    yield Case("demo-episodes-0", "counts", ("demo", "tabletop", "--episodes", "0", "--out", "{out}/demo"),
               mentions="--episodes")
    yield Case("demo-episodes-negative", "counts", ("demo", "tabletop", "--episodes", "-1", "--out", "{out}/demo"),
               mentions="--episodes")
    yield Case("demo-unknown-scenario", "names", ("demo", "banana", "--out", "{out}/demo"), mentions="banana")
    yield Case("demo-detector-unknown", "names", ("demo", "tabletop", "--detector", "banana", "--out", "{out}/demo"),
               mentions="detector")
    yield Case("demo-detector-not-offered", "names", ("demo", "rail-block", "--detector", "geometric", "--out",
                                                      "{out}/demo"), mentions="--detector")
    yield Case("demo-out-is-a-file", "output-path", ("demo", "tabletop", "--episodes", "1", "--out", "{out}/demo"),
               edit=text("out/demo", "a file\n"), mentions="demo")
    yield Case("demo-existing-run-folder", "run-folder",
               ("demo", "tabletop", "--episodes", "1", "--out", "{out}/demo"), ("run",),
               earlier_run("out/demo/tabletop"), mentions="tabletop")
    for value in ("0", "-1"):
        yield Case(f"bench-repeats-{value}", "counts", ("bench", "obb", "--repeats", value, "--out", "{out}/bench"),
                   mentions="--repeats")
    yield Case("bench-unknown-name", "names", ("bench", "banana", "--out", "{out}/bench"), mentions="banana")
    yield Case("bench-out-is-a-file", "output-path", ("bench", "obb", "--repeats", "1", "--out", "{out}/bench"),
               edit=text("out/bench", "a file\n"), mentions="bench")
    reports: dict[str, Edit] = {
        "folder-missing": removed("in/run"),
        "folder-empty": edits(removed("in/run"), folder_at("in/run")),
        "episodes-truncated": text("in/run/episodes.jsonl", '{"episode": 0, "metr'),
        "episodes-not-json": text("in/run/episodes.jsonl", "not json\n"),
        "episodes-zero-byte": zero_byte("in/run/episodes.jsonl"),
        "config-missing": removed("in/run/config.json"),
        "config-unknown-scenario": json_edit("in/run/config.json", lambda data: data.update(scenario="banana")),
        "config-truncated": truncated("in/run/config.json"),
    }
    for name, edit in reports.items():
        yield Case(f"report-{name}", "report", ("report", "{in}/run"), ("run",), edit, mentions="run", needs="report")


# ---------------------------------------------------------------- --set cases

# Integer fields for which 0 is no value: counts of things that must exist, sizes.
COUNT_NAMES = {"views", "width", "height", "image_size", "num_objects_min", "num_objects_max", "num_assemblies",
               "num_pellets", "plane_iterations", "ik_rounds", "columns", "rows", "calibration_views", "max_scans",
               "max_captures", "scan_profiles", "scan_sweeps", "pellets_per_layer", "num_points_per_profile",
               "camera_width", "camera_height", "window", "block_size", "solver_iterations", "fit_iterations"}
FIELDS_PER_TYPE = {"int": 3, "float": 3, "bool": 1, "choice": 2, "tuple": 2, "optional": 1, "dict": 1}


def config_fields_of(config: Any, prefix: str = "") -> Iterator[tuple[str, Any, Any]]:
    """(dotted key, type, default) of every leaf field of a dataclass config."""
    hints = typing.get_type_hints(type(config))
    for field in dataclasses.fields(config):
        value = getattr(config, field.name)
        if dataclasses.is_dataclass(value):
            yield from config_fields_of(value, f"{prefix}{field.name}.")
        else:
            yield f"{prefix}{field.name}", hints[field.name], value


def declared_fields(config: Any) -> dict[str, Any]:
    """Key -> what ``manipercept.core.config.config_fields`` declares (range, choices), where
    it exists; empty before it does."""
    try:
        from manipercept.core.config import config_fields  # type: ignore[attr-defined]
    except ImportError:
        return {}
    return {_spec(item, "key"): item for item in config_fields(config)}


def _spec(item: Any, name: str) -> Any:
    return item.get(name) if isinstance(item, dict) else getattr(item, name, None)


def _kind(field_type: Any, choices: Any) -> str:
    origin = typing.get_origin(field_type)
    if field_type is bool:
        return "bool"
    if field_type is int:
        return "int"
    if field_type is float:
        return "float"
    if origin is typing.Literal or (field_type is str and choices):
        return "choice"
    if origin is tuple:
        return "tuple"
    if origin is dict:
        return "dict"
    if type(None) in typing.get_args(field_type):
        return "optional"
    return ""


def bad_values(key: str, field_type: Any, default: Any, spec: Any) -> dict[str, str]:
    """label -> ``--set`` text that no field of this type and range may take."""
    kind = _kind(field_type, _spec(spec, "choices") if spec is not None else None)
    minimum = _spec(spec, "minimum") if spec is not None else None
    maximum = _spec(spec, "maximum") if spec is not None else None
    values: dict[str, str] = {}
    if kind == "int":
        values = {"-1": "-1", "1e12": str(10**12), "1.5": "1.5", "abc": "abc"}
        if key.rsplit(".", 1)[-1] in COUNT_NAMES:
            values["0"] = "0"
    elif kind == "float":
        values = {"nan": "nan", "abc": "abc"}
        if maximum != math.inf:  # a declared maximum of inf allows inf (1e999 parses as inf)
            values |= {"1e999": "1e999", "inf": "inf", "-inf": "-inf"}
        elif minimum is not None and minimum > -math.inf:
            values["-inf"] = "-inf"
    elif kind == "bool":
        values = {"maybe": "maybe"}
    elif kind == "choice":
        values = {"banana": "banana"}
    elif kind == "tuple":
        args = typing.get_args(field_type)
        values = {"scalar": "0.5"}
        if Ellipsis not in args:
            values["wrong-length"] = ",".join(["0.5"] * (len(args) + 1))
        if float in args:
            values["nan-element"] = ",".join(["nan"] + ["0.5"] * (max(len(args), 2) - 1))
    elif kind == "optional":
        values = {"abc": "abc"}
    elif kind == "dict":
        values = {"scalar": "1"}
    # -1, 0 and 10**12 are bad guesses only where no range says otherwise.
    if minimum is not None:
        values = {label: value for label, value in values.items() if label not in ("-1", "0") or int(value) < minimum}
    if maximum is not None and maximum >= 10**12:
        values.pop("1e12", None)
    if kind in ("int", "float"):
        for label, bound, sign in (("below-min", minimum, -1), ("above-max", maximum, 1)):
            if bound is not None and np.isfinite(bound):
                value = str(int(bound) + sign if kind == "int" else bound + sign * 1e-6 * max(1.0, abs(bound)))
                if value not in values.values():
                    values[label] = value
    return values


def sampled_fields(name: str, config: Any, derived: Iterable[str]) -> list[tuple[str, Any, Any]]:
    """Up to ``FIELDS_PER_TYPE`` fields of each type, drawn with a seed of the config's name."""
    declared = declared_fields(config)
    by_kind: dict[str, list[tuple[str, Any, Any]]] = {}
    for key, field_type, default in config_fields_of(config):
        if any(key == d or key.startswith(d + ".") for d in derived):
            continue
        by_kind.setdefault(_kind(field_type, _spec(declared.get(key), "choices")), []).append(
            (key, field_type, default))
    draw = random.Random(name)
    return [field for kind, count in FIELDS_PER_TYPE.items() for field in
            draw.sample(by_kind.get(kind, []), min(count, len(by_kind.get(kind, []))))]


def set_cases() -> Iterator[Case]:
    """``--set`` values out of type or range, unknown keys and malformed overrides, for every
    scenario (through ``eval --print-config``: the config is checked when it is built) and the
    centroids pipeline; the issue's own examples run as real evals, which must not start."""
    from manipercept.experiments import registry
    from manipercept.pipelines.rail_block import RailBlockPipelineConfig

    configs = {name: (("eval", name, "--print-config"), experiment.default_config(), experiment.derived_keys)
               for name, experiment in registry().items()}
    configs["centroids"] = (("centroids", "--frames", "{in}/frames", "--detections", "{in}/dets.json",
                             "--out", "{out}/OUT.json"), RailBlockPipelineConfig(), {})
    for name, (argv, config, derived) in configs.items():
        inputs = ("frames", "dets.json", "mask.png") if name == "centroids" else ()
        declared = declared_fields(config)
        for key, field_type, default in sampled_fields(name, config, derived):
            for label, value in bad_values(key, field_type, default, declared.get(key)).items():
                yield Case(f"{name}-set-{key}-{label}", "set-range", argv + ("--set", f"{key}={value}"), inputs,
                           mentions=key)
        for label, override in {"unknown-key": "nosuch=1", "unknown-field": f"{next(iter(valid_sections(config)))}"
                                ".nosuch=1", "no-equals": "novalue", "empty-key": "=3",
                                "section-as-value": f"{next(iter(valid_sections(config)), 'x')}=1"}.items():
            yield Case(f"{name}-set-{label}", "set-range", argv + ("--set", override), inputs,
                       mentions=override.split("=")[0] or "--set")
        for key in derived:
            yield Case(f"{name}-set-derived-{key}", "set-range", argv + ("--set", f"{key}=1"), inputs, mentions=key)
    issue = {"views-0": "scene.views=0", "width-negative": "scene.width=-640",
             "objects-min-above-max": "scene.num_objects_min=9", "area-scalar": "scene.area=0.5",
             "fov-nan": "scene.fov_y_deg=nan", "centroid-method-banana": "pipeline.centroid_method=banana"}
    for label, override in issue.items():
        key = override.split("=")[0]
        yield Case(f"tabletop-set-{label}-eval", "set-range",
                   ("eval", "tabletop", "--episodes", "1", "--no-record", "--out", "{out}/run", "--set", override),
                   mentions=key.rsplit(".", 1)[-1])
        yield Case(f"tabletop-set-{label}-print-config", "set-range",
                   ("eval", "tabletop", "--print-config", "--set", override), mentions=key.rsplit(".", 1)[-1])


def valid_sections(config: Any) -> list[str]:
    """The names of a config's nested sections (``scene``, ``pipeline``, ...)."""
    return [field.name for field in dataclasses.fields(config) if dataclasses.is_dataclass(getattr(config, field.name))]


def dataset_cases() -> Iterator[Case]:
    """``dataset export``: its options and its output folder, refused before any rendering."""
    export = ("dataset", "export", "tabletop", "--images", "1", "--size", "64x48", "--format", "coco", "--out")
    yield Case("dataset-export-valid", "baseline", export + ("{out}/ds",), exit_code=0,
               output="ds/annotations/instances_train.json")
    options = {"scenario-unknown": ("--images", "banana"), "images-zero": ("--images", "0"),
               "images-negative": ("--images", "-3"), "format-unknown": ("--format", "voc"),
               "size-word": ("--size", "big"), "size-zero": ("--size", "0x0"),
               "size-huge": ("--size", "100000x100000")}
    for name, (option, value) in options.items():
        argv = list(export + ("{out}/ds",))
        if name == "scenario-unknown":
            argv[2] = "banana"
        else:
            argv[argv.index(option) + 1] = value
        yield Case(f"dataset-export-{name}", "options", tuple(argv), mentions="banana" if name == "scenario-unknown"
                   else option)
    yield Case("dataset-export-out-is-a-file", "output-path", export + ("{out}/file",),
               edit=text("out/file", "a file, not a folder\n"), mentions="file")
    yield Case("dataset-export-out-not-empty", "run-folder", export + ("{out}/ds",),
               edit=text("out/ds/notes.txt", "someone's notes\n"), mentions="ds")
    yield Case("dataset-export-out-under-a-file", "output-path", export + ("{out}/file/ds",),
               edit=text("out/file", "a file, not a folder\n"), mentions="file")
    yield Case("dataset-export-out-unwritable", "output-path", export + (f"{UNWRITABLE}/ds",), mentions=UNWRITABLE,
               skip=UNWRITABLE_SKIP)


def eval_detector_cases() -> Iterator[Case]:
    """``eval-detector``: its options, its detector and its output folder, refused before any rendering."""
    command = ("eval-detector", "tabletop", "--detector", "geometric", "--images", "1", "--size", "64x48", "--out")
    options = {"scenario-unknown": (1, "banana", "banana"), "images-zero": (5, "0", "--images"),
               "detector-unknown": (3, "yolo", "--detector"), "size-word": (7, "big", "--size")}
    for name, (position, value, mentions) in options.items():
        argv = list(command + ("{out}/ed",))
        argv[position] = value
        yield Case(f"eval-detector-{name}", "options", tuple(argv), mentions=mentions)
    yield Case("eval-detector-out-not-empty", "run-folder", command + ("{out}/ed",),
               edit=text("out/ed/notes.txt", "someone's notes\n"), mentions="ed")
    yield Case("eval-detector-out-is-a-file", "output-path", command + ("{out}/file",),
               edit=text("out/file", "a file, not a folder\n"), mentions="file")


def articulation_cases() -> Iterator[Case]:
    """articulation on a frame folder with a front (the block's top) and its handle."""
    argv = ("articulation", "--frames", "{in}/frames", "--detections", "{in}/fronts.json", "--out", "{out}/MODEL.json")
    inputs = ("frames", "fronts.json", "mask.png")
    yield Case("articulation-valid", "baseline", argv, inputs, exit_code=0, output="MODEL.json")
    yield Case("articulation-ply-valid", "baseline", argv[:-2] + ("--frame", "000000", "--ply", "{out}/M.ply",
                                                                   "--out", "{out}/MODEL.json"),
               inputs, exit_code=0, output="M.ply")
    yield Case("articulation-ply-several-frames", "options", argv + ("--ply", "{out}/M.ply"), inputs, mentions="--ply")
    yield Case("articulation-frame-unknown", "options", argv + ("--frame", "999999"), inputs, mentions="fronts.json")
    # Labels other than the three are refused here (centroids passes them through).
    for case in detection_cases(argv, inputs, "articulation", "fronts.json", "000001", mask=True):
        if case.id != "articulation-detections-unknown-label":
            yield case
    yield Case("articulation-detections-unknown-label", "detections", argv, inputs,
               json_edit("in/fronts.json", lambda data: data["000001"][0].__setitem__("label", "teapot")),
               mentions="fronts.json")
    yield Case("articulation-detections-no-front", "detections", argv, inputs,
               json_replace("in/fronts.json", lambda data: {stem: items[1:] for stem, items in data.items()}),
               mentions="fronts.json")
    # --detector instead of --detections (issue 15): a model with the pipeline's classes.
    detect = ("articulation", "--frames", "{in}/frames", "--out", "{out}/MODEL.json")
    yield Case("articulation-no-detections-nor-detector", "detector", detect, ("frames",), mentions="--detections")
    yield Case("articulation-detector-and-detections", "detector", (*argv, "--detector", "onnx:{in}/model.onnx"),
               inputs, mentions="--detector")
    yield Case("articulation-detector-geometric", "detector", (*detect, "--detector", "geometric"), ("frames",),
               mentions="--detector")
    for name, edit in {"missing": None, "not-onnx": text("in/model.onnx", "not a model")}.items():
        yield Case(f"articulation-onnx-model-{name}", "detector", (*detect, "--detector", "onnx:{in}/model.onnx"),
                   ("frames",), edit, mentions="model.onnx")
    yield from _output_cases("articulation", argv[:-1], inputs, "MODEL.json")


def reconstruct_cases() -> Iterator[Case]:
    """reconstruct on the stereo pairs and their calibration: every refusal comes before the pipeline runs."""
    argv = ("reconstruct", "--left", "{in}/stereo/L*.png", "--right", "{in}/stereo/R*.png",
            "--calib", "{in}/calib.json", "--out", "{out}/model")
    inputs = ("stereo", "calib.json", "calib.maps.npz")
    for name, corrupt in _CORRUPTIONS.items():
        yield Case(f"reconstruct-left-{name}", "image-reader", argv, inputs, corrupt("in/stereo/L2.png"),
                   mentions="L2.png")
    yield Case("reconstruct-sizes-differ", "image-reader", argv, inputs,
               image("in/stereo/R2.png", np.zeros((120, 160), np.uint8)), mentions="R2.png")
    yield Case("reconstruct-counts-differ", "options", argv, inputs, removed("in/stereo/R5.png"),
               mentions="--left/--right")
    yield Case("reconstruct-glob-matches-nothing", "options", argv[:2] + ("{in}/stereo/none*.png",) + argv[3:],
               inputs, mentions="--left")
    for name, (edit, mentions) in _calibration_breaks().items():
        yield Case(f"reconstruct-calib-{name}", "calibration-file", argv, inputs, edit, mentions=mentions)
    yield Case("reconstruct-out-under-a-file", "output-path", argv[:-1] + ("{out}/file/model",), inputs,
               text("out/file", "a file, not a folder\n"), mentions="file")
    yield Case("reconstruct-out-is-a-file", "output-path", argv, inputs, text("out/model", "a file\n"),
               mentions="model")


def train_detector_cases() -> Iterator[Case]:
    """train-detector: options and output paths are refused before training (with or without torch)."""
    argv = ("train-detector", "--data", "{in}/frames", "--out", "{out}/M.onnx")
    inputs = ("frames",)
    for option, value in (("--epochs", "0"), ("--batch", "-1"), ("--threads", "0"), ("--lr", "0"), ("--lr", "nan")):
        yield Case(f"train-detector{option}-{value}", "options", argv + (option, value), inputs, mentions=option)
    yield Case("train-detector-data-not-a-data-set", "options", argv, inputs, mentions="")
    yield Case("train-detector-out-is-a-folder", "output-path", argv, inputs, folder_at("out/M.onnx"),
               mentions="M.onnx")
    yield Case("train-detector-out-under-a-file", "output-path", argv[:-1] + ("{out}/file/M.onnx",), inputs,
               text("out/file", "a file, not a folder\n"), mentions="file")


def scale_out_cases() -> Iterator[Case]:
    """``--jobs`` and ``--ray`` of eval, sweep, centroids and bin-scan; sweep's grid and folder;
    bin-scan on a folder of scans. Every refusal comes before any work or cluster start."""
    quick = ("--episodes", "1", "--no-record")
    eval_run = ("eval", "tabletop", *quick, "--out", "{out}/run")
    sweep = ("sweep", "tabletop", *quick, "--out", "{out}/sw")
    centroids = ("centroids", "--frames", "{in}/frames", "--detections", "{in}/dets.json", "--out", "{out}/OUT.json")
    scans = ("bin-scan", "--cloud", "{in}/scans", "--bin", "{in}/bin.json", "--out", "{out}/poses")
    frame_inputs = ("frames", "dets.json", "mask.png")
    scan_inputs = ("scans", "bin.json", "scan_image.png", "cam.json", "pose.json")
    for name, argv in {"eval": eval_run, "sweep": (*sweep, "--grid", "scene.views=1,2"), "centroids": centroids,
                       "bin-scan": scans}.items():
        inputs = frame_inputs if name == "centroids" else scan_inputs if name == "bin-scan" else ()
        yield Case(f"{name}-jobs-zero", "counts", argv + ("--jobs", "0"), inputs, mentions="--jobs")
        yield Case(f"{name}-ray-address-with-jobs", "options", argv + ("--ray", "auto", "--jobs", "2"), inputs,
                   mentions="--jobs")
        yield Case(f"{name}-ray-address-malformed", "options", argv + ("--ray", "banana"), inputs, mentions="--ray")
        yield Case(f"{name}-ray-nobody-listens", "options", argv + ("--ray", "127.0.0.1:1"), inputs,
                   mentions="127.0.0.1:1")
    yield Case("centroids-jobs-valid", "baseline", centroids + ("--jobs", "2"), frame_inputs, exit_code=0,
               output="OUT.json")
    yield Case("bin-scan-folder-valid", "baseline", scans, scan_inputs, exit_code=0, output="poses/scan2.json")
    yield Case("bin-scan-folder-without-scans", "cloud", scans, scan_inputs,
               edits(removed("in/scans"), folder_at("in/scans")), mentions="scans")
    yield Case("bin-scan-folder-first-scan-bad", "cloud", scans, scan_inputs, text("in/scans/scan0.ply", "ply\n"),
               mentions="scan0.ply")
    yield Case("bin-scan-folder-stem-twice", "cloud", scans, scan_inputs,
               lambda folder: shutil.copy(folder / "in/scans/scan1.ply", folder / "in/scans/scan2.ply"),
               mentions="scan2")
    yield Case("bin-scan-folder-with-image", "options", scans[:-2] + ("--image", "{in}/scan_image.png", "--camera",
                                                                      "{in}/cam.json", "--calib", "{in}/pose.json",
                                                                      "--out", "{out}/poses"),
               scan_inputs, mentions="--image")
    yield Case("bin-scan-folder-out-is-a-file", "output-path", scans, scan_inputs, text("out/poses", "a file\n"),
               mentions="poses")
    grids = {"no-equals": ("scene.views", "--grid"), "no-value": ("scene.views=", "--grid"),
             "unknown-key": ("banana=1,2", "--grid banana"), "value-out-of-range": ("scene.views=0,2", "scene.views"),
             "value-not-a-number": ("scene.views=two", "scene.views"),
             "value-twice": ("scene.views=2,2", "scene.views")}
    for name, (grid, mentions) in grids.items():
        yield Case(f"sweep-grid-{name}", "options", (*sweep, "--grid", grid), mentions=mentions)
    yield Case("sweep-grid-key-twice", "options", (*sweep, "--grid", "scene.views=1", "--grid", "scene.views=2"),
               mentions="scene.views")
    yield Case("sweep-grid-key-also-set", "options", (*sweep, "--grid", "scene.views=1,2", "--set", "scene.views=3"),
               mentions="scene.views")
    yield Case("sweep-set-bad", "options", (*sweep, "--grid", "scene.views=1,2", "--set", "scene.width=0"),
               mentions="--set scene.width")
    yield Case("sweep-no-grid", "argparse", sweep, mentions="--grid")
    yield Case("sweep-unknown-scenario", "names", ("sweep", "banana", *quick, "--grid", "x=1", "--out", "{out}/sw"),
               mentions="banana")
    yield Case("sweep-episodes-0", "counts", ("sweep", "tabletop", "--episodes", "0", "--grid", "scene.views=1",
                                              "--out", "{out}/sw"), mentions="--episodes")
    yield Case("sweep-out-not-empty", "run-folder", (*sweep, "--grid", "scene.views=1"),
               edit=text("out/sw/notes.txt", "someone's notes\n"), mentions="sw")
    yield Case("sweep-resume-not-a-sweep", "run-folder", (*sweep, "--grid", "scene.views=1", "--resume"),
               edit=text("out/sw/notes.txt", "someone's notes\n"), mentions="sw")
    yield Case("sweep-out-is-a-file", "output-path", (*sweep, "--grid", "scene.views=1"),
               edit=text("out/sw", "a file\n"), mentions="sw")


def all_cases() -> list[Case]:
    """Every case, ids unique."""
    cases = [*frame_cases(), *stereo_cases(), *calibrate_cases(), *bin_scan_cases(), *usage_cases(), *run_cases(),
             *set_cases(), *dataset_cases(), *eval_detector_cases(), *articulation_cases(),
             *reconstruct_cases(), *train_detector_cases(), *scale_out_cases()]
    ids = [case.id for case in cases]
    duplicates = sorted({case_id for case_id in ids if ids.count(case_id) > 1})
    if duplicates:
        raise ValueError(f"duplicate case ids: {duplicates}")
    return cases


def safe_id(case_id: str) -> str:
    """A case id as a folder name."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", case_id)
