"""Writes a small articulated model in the PartNet-Mobility layout, for tests.

The folder holds ``mobility.urdf`` and ``textured_objs/*.obj``, as PartNet-Mobility models do:
a carcass, a door (revolute, hinge on its left edge seen from the front, a visual named
"handle") and a drawer above it (prismatic, a horizontal bar visual named "handle", as most
real PartNet-Mobility drawers have; ``drawer_handle=False`` leaves it out: the limitation case of
a flat drawer front, nothing to grasp). Sizes are normalised to a height
of 1, the front faces +x, z is up. ``DOOR`` and ``DRAWER`` give the truth in those units.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

# Truth in model units (height 1): joint origin, axis, limits, panel size (width, height).
DOOR = {"joint": "joint_0", "origin": (0.02, -0.49, 0.35), "axis": (0.0, 0.0, -1.0), "limits": (0.0, 1.57),
        "size": (0.98, 0.68), "center": (0.02, 0.0, 0.35), "handle_center": (0.02 + 0.02, -0.49 + 0.875, 0.35)}
DRAWER = {"joint": "joint_1", "origin": (0.02, 0.0, 0.85), "axis": (1.0, 0.0, 0.0), "limits": (0.0, 0.4),
          "size": (0.98, 0.28), "center": (0.02, 0.0, 0.85), "handle_center": (0.02 + 0.02, 0.0, 0.85)}


def _box_obj(low, high) -> str:
    """OBJ text of an axis-aligned box, faces counter-clockwise seen from outside."""
    (x0, y0, z0), (x1, y1, z1) = low, high
    corners = [(x, y, z) for x in (x0, x1) for y in (y0, y1) for z in (z0, z1)]
    faces = [(1, 2, 4), (1, 4, 3), (5, 7, 8), (5, 8, 6), (1, 5, 6), (1, 6, 2),
             (3, 4, 8), (3, 8, 7), (1, 3, 7), (1, 7, 5), (2, 6, 8), (2, 8, 4)]
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in corners] + [f"f {a} {b} {c}" for a, b, c in faces]
    return "\n".join(lines) + "\n"


def _visual(name: str, mesh: str) -> str:
    geometry = f'<geometry><mesh filename="textured_objs/{mesh}"/></geometry>'
    return (f'<visual name="{name}"><origin xyz="0 0 0"/>{geometry}</visual>'
            f'<collision><origin xyz="0 0 0"/>{geometry}</collision>')


def write_partnet_model(folder: Path, door_flipped: bool = False, drawer_handle: bool = True) -> Path:
    """Writes the model into ``folder`` (created); returns it. ``door_flipped``: the door's
    joint has axis +z and limits (-1.57, 0), the same motion as ``DOOR`` with the closed state
    at its upper limit, as some PartNet-Mobility models have. ``drawer_handle``: the drawer
    carries its bar (20 cm x 3 cm, 4 cm deep in model units)."""
    meshes = folder / "textured_objs"
    meshes.mkdir(parents=True, exist_ok=True)
    boxes = {
        "original-1.obj": ((-0.6, -0.5, 0.0), (0.0, 0.5, 1.0)),  # carcass
        "original-2.obj": ((-0.02, 0.0, -0.34), (0.0, 0.98, 0.34)),  # door panel, hinge edge at y = 0
        "original-3.obj": ((0.0, 0.86, -0.08), (0.04, 0.89, 0.08)),  # door handle
        "original-4.obj": ((-0.02, -0.49, -0.14), (0.0, 0.49, 0.14)),  # drawer front
        "original-5.obj": ((0.0, -0.1, -0.015), (0.04, 0.1, 0.015)),  # drawer handle
    }
    for name, (low, high) in boxes.items():
        (meshes / name).write_text(_box_obj(low, high))

    def joint(name, kind, parent, child, origin, axis, limits) -> str:
        xyz = " ".join(f"{v:g}" for v in origin)
        return (f'<joint name="{name}" type="{kind}"><origin xyz="{xyz}" rpy="0 0 0"/>'
                f'<axis xyz="{" ".join(f"{v:g}" for v in axis)}"/><child link="{child}"/><parent link="{parent}"/>'
                f'<limit lower="{limits[0]:g}" upper="{limits[1]:g}"/></joint>')

    urdf = "\n".join([
        '<?xml version="1.0" ?>', '<robot name="partnet_test_cabinet">', '<link name="base"/>',
        f'<link name="link_2">{_visual("cabinet_body-1", "original-1.obj")}</link>',
        '<joint name="joint_2" type="fixed"><origin rpy="0 0 0" xyz="0 0 0"/><child link="link_2"/>'
        '<parent link="base"/></joint>',
        f'<link name="link_0">{_visual("door-2", "original-2.obj")}{_visual("handle-3", "original-3.obj")}</link>',
        joint("joint_0", "revolute", "link_2", "link_0", DOOR["origin"],
              np.negative(DOOR["axis"]) if door_flipped else DOOR["axis"],
              (-DOOR["limits"][1], -DOOR["limits"][0]) if door_flipped else DOOR["limits"]),
        f'<link name="link_1">{_visual("drawer_front-4", "original-4.obj")}'
        f'{_visual("handle-5", "original-5.obj") if drawer_handle else ""}</link>',
        joint("joint_1", "prismatic", "link_2", "link_1", DRAWER["origin"], DRAWER["axis"], DRAWER["limits"]),
        "</robot>",
    ])
    (folder / "mobility.urdf").write_text(urdf)
    return folder

