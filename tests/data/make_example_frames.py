"""Writes ``tests/data/example_frames/``, the worked example of docs/inputs.md.

A 64x48 camera looks straight down at a table 0.55 m away; a 150 x 100 x 60 mm block lies on
it and slides 20 mm along the camera's x axis between the two frames. The depth is ray-cast
(the block's top and the sides the camera sees), the colours are flat, and the folder holds
``detections.json`` for ``manipercept centroids``: frame 000000's block with a mask, frame
000001's with a box only. Run from the project root (the tests compare the folder with what
this script writes): ``PYTHONPATH=src python tests/data/make_example_frames.py``.
"""

import json
import sys
from pathlib import Path

import cv2
import numpy as np

from manipercept.core import CameraIntrinsics, RGBDFrame
from manipercept.io import write_frame_folder

FOLDER = Path(__file__).parent / "example_frames"
INTRINSICS = CameraIntrinsics(np.array([[60.0, 0.0, 31.5], [0.0, 60.0, 23.5], [0.0, 0.0, 1.0]]), 64, 48)
TABLE_DEPTH = 0.55  # metres along the optical axis
BLOCK_SIZE = np.array([0.15, 0.10, 0.06])  # x, y, height in metres
BLOCK_CENTERS_XY = {"000000": (-0.01, 0.0), "000001": (0.01, 0.0)}  # camera frame, metres
TABLE_RGB, TOP_RGB, SIDE_RGB = (176, 164, 140), (200, 40, 40), (140, 28, 28)


def block_bounds(center_xy: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """The block's corners (low, high) in the camera frame: it stands on the table, z toward it."""
    low = np.array([center_xy[0] - BLOCK_SIZE[0] / 2, center_xy[1] - BLOCK_SIZE[1] / 2, TABLE_DEPTH - BLOCK_SIZE[2]])
    return low, low + BLOCK_SIZE


def render(center_xy: tuple[float, float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Colour (H, W, 3) uint8, depth (H, W) float32 metres and the block's (H, W) bool mask."""
    columns, rows = np.meshgrid(np.arange(INTRINSICS.width), np.arange(INTRINSICS.height))
    # z = 1: a ray's parameter is its depth. No ray is parallel to a side (cx, cy are half-pixels).
    rays = np.stack([(columns - INTRINSICS.cx) / INTRINSICS.fx, (rows - INTRINSICS.cy) / INTRINSICS.fy,
                     np.ones(columns.shape)], axis=-1)
    low, high = block_bounds(center_xy)
    near, far = low / rays, high / rays  # slab method: where each ray crosses the box's planes
    entry = np.minimum(near, far).max(axis=-1)
    exit_ = np.maximum(near, far).min(axis=-1)
    hit = entry <= exit_
    depth = np.where(hit, entry, TABLE_DEPTH).astype(np.float32)
    top = hit & np.isclose(entry, low[2])  # the face nearest the camera is the block's top
    color = np.empty(depth.shape + (3,), np.uint8)
    color[:] = TABLE_RGB
    color[hit] = SIDE_RGB
    color[top] = TOP_RGB
    return color, depth, hit


def write_example_frames(folder: Path) -> None:
    """Writes the frame folder, the mask and ``detections.json`` into ``folder``."""
    frames, detections = [], {}
    for name, center_xy in BLOCK_CENTERS_XY.items():
        color, depth, mask = render(center_xy)
        frames.append(RGBDFrame(color, depth, INTRINSICS, name=name))
        rows, columns = np.nonzero(mask)
        detections[name] = [{"label": "block", "box": [int(columns.min()), int(rows.min()),
                                                        int(columns.max()) + 1, int(rows.max()) + 1], "score": 0.9}]
        if name == "000000":
            (folder / "masks").mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(folder / "masks" / f"{name}_block.png"), mask.astype(np.uint8) * 255)
            detections[name][0]["mask"] = f"masks/{name}_block.png"
    write_frame_folder(folder, frames, depth_scale=1000.0)
    lines = ",\n".join(f"  {json.dumps(name)}: {json.dumps(items)}" for name, items in detections.items())
    (folder / "detections.json").write_text(f"{{\n{lines}\n}}\n")


if __name__ == "__main__":
    write_example_frames(Path(sys.argv[1]) if len(sys.argv) > 1 else FOLDER)
