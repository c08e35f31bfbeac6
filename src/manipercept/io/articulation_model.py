"""The kitchen-fronts environment model on disk: JSON (joints, handles, grasps) and PLY (the cloud).

JSON: :func:`model_record` per frame (docs/kitchen-fronts.md lists every key). PLY: one binary
file of the scene cloud (fronts coloured by class, handles, from the pipeline) with each
joint axis and handle as extra coloured vertices (points every few millimetres, for viewers
that show only points) and each axis as an edge between its two end points (for those that
draw edges, as MeshLab and CloudCompare do).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from manipercept.core.files import atomic_path
from manipercept.core.records import EnvironmentModel, FrontEstimate

AXIS_COLORS = {"prismatic": (255, 200, 0), "revolute": (255, 0, 255)}
"""RGB of a drawer's translation axis and of a door's rotation axis in the PLY."""
HANDLE_COLOR = (255, 0, 0)
AXIS_SAMPLE_M = 0.005
HANDLE_MARK_M = 0.02


def front_record(front: FrontEstimate) -> dict:
    """One front as plain JSON values (None where not estimated)."""
    return {
        "detection": front.detection,
        "label": front.label,
        "joint_type": front.kind,
        "skip_reason": front.skip_reason,
        "plane": None if front.plane_point is None else {"point": front.plane_point, "normal": front.plane_normal},
        "size": front.size,
        "axis": None if front.axis_point is None else {"origin": front.axis_point, "direction": front.axis_direction},
        "hinge_side": front.hinge_side,
        "hinge_visible": front.hinge_visible,
        "limits_guess": front.limits_guess,
        "handle": None if front.handle_position is None else {
            "detection": front.handle_detection, "position": front.handle_position,
            "direction": front.handle_direction, "cue": front.handle_cue},
        "grasp_pose": front.grasp_pose,
        "source": front.source,
        "label_conflict": front.label_conflict,
        "alternatives": [{"joint_type": a.kind, "origin": a.axis_point, "direction": a.axis_direction,
                          "hinge_side": a.hinge_side} for a in front.alternatives],
        "timings_ms": front.timings_ms,
    }


def model_record(model: EnvironmentModel) -> dict:
    """One frame's environment model as plain JSON values."""
    return {"frame": model.frame, "frame_id": model.frame_id, "fronts": [front_record(f) for f in model.fronts]}


def _axis_ends(front: FrontEstimate) -> tuple[np.ndarray, np.ndarray]:
    """A door's hinge along its edge (the front's height or width), a drawer's slide over its travel."""
    assert front.axis_point is not None and front.axis_direction is not None and front.size is not None
    if front.kind == "prismatic":
        travel = front.limits_guess[1] if front.limits_guess else 0.3
        return front.axis_point, front.axis_point + travel * front.axis_direction
    length = front.size[1] if front.hinge_side in ("left", "right") else front.size[0]
    half = length / 2 * front.axis_direction
    return front.axis_point - half, front.axis_point + half


def model_geometry(model: EnvironmentModel) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(vertices (N, 3), colours (N, 3) uint8, edges (M, 2) vertex indices, edge colours (M, 3) uint8)."""
    points, colors = [model.scene_points.astype(np.float64)], [model.scene_colors.astype(np.uint8)]
    edges, edge_colors = [], []
    count = len(model.scene_points)
    for front in model.fronts:
        if front.axis_point is not None:
            start, end = _axis_ends(front)
            steps = max(int(np.linalg.norm(end - start) / AXIS_SAMPLE_M), 1)
            line = start + np.linspace(0.0, 1.0, steps + 1)[:, None] * (end - start)
            color = AXIS_COLORS[front.kind]
            points.append(line)
            colors.append(np.tile(np.array(color, np.uint8), (len(line), 1)))
            edges.append((count, count + len(line) - 1))
            edge_colors.append(color)
            count += len(line)
        if front.handle_position is not None:
            offsets = np.linspace(-HANDLE_MARK_M, HANDLE_MARK_M, 9)[:, None]
            mark = np.concatenate([front.handle_position + offsets * axis for axis in np.eye(3)])
            points.append(mark)
            colors.append(np.tile(np.array(HANDLE_COLOR, np.uint8), (len(mark), 1)))
            count += len(mark)
    return (np.concatenate(points), np.concatenate(colors), np.array(edges, dtype=np.int32).reshape(-1, 2),
            np.array(edge_colors, dtype=np.uint8).reshape(-1, 3))


def write_model_ply(path: str | Path, model: EnvironmentModel) -> None:
    """Writes the model as a binary little-endian PLY with vertices (x, y, z float64, RGB) and
    edges (two vertex indices, RGB), atomically."""
    vertices, colors, edges, edge_colors = model_geometry(model)
    vertex_rows = np.empty(len(vertices), dtype=[("xyz", "<f8", 3), ("rgb", "u1", 3)])
    vertex_rows["xyz"], vertex_rows["rgb"] = vertices, colors
    edge_rows = np.empty(len(edges), dtype=[("ends", "<i4", 2), ("rgb", "u1", 3)])
    edge_rows["ends"], edge_rows["rgb"] = edges, edge_colors
    header = ("ply\nformat binary_little_endian 1.0\ncomment manipercept kitchen-fronts environment model\n"
              f"element vertex {len(vertices)}\nproperty double x\nproperty double y\nproperty double z\n"
              "property uchar red\nproperty uchar green\nproperty uchar blue\n"
              f"element edge {len(edges)}\nproperty int vertex1\nproperty int vertex2\n"
              "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n")
    with atomic_path(path) as tmp:
        tmp.write_bytes(header.encode("ascii") + vertex_rows.tobytes() + edge_rows.tobytes())
