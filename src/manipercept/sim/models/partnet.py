"""Articulated objects in the PartNet-Mobility layout: a folder with ``mobility.urdf`` and the
OBJ meshes it references, loaded scaled, with its moving parts' truth read from the URDF.

Every revolute or prismatic joint is a moving part; its front is the joint's child link.
A handle is every visual (or child link) whose name contains "handle": those visuals are moved
into a link of their own, fixed to the front (a rewritten copy of the URDF, the folder itself is
left alone), so segmentation tells the handle from its front. Continuous and fixed joints are
not moving parts. Each joint is set to its limit nearer 0, taken as closed (PartNet models are
modelled closed); where that is the upper limit the part's joint coordinate is flipped, so that
in every :class:`MovingPart` the lower limit is closed and a positive motion opens.
"""

from __future__ import annotations

import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as p
from scipy.spatial.transform import Rotation

from manipercept.core.se3 import apply, make_T
from manipercept.errors import InputError
from manipercept.sim.camera import link_frame_pose
from manipercept.sim.world import T_to_pose, World


@dataclass(frozen=True)
class MovingPart:
    """One revolute or prismatic joint of a loaded model, in its child (front) link's frame.

    Attributes:
        joint_name, joint_index: as in the URDF / PyBullet.
        kind: "revolute" or "prismatic".
        limits: (lower = closed, upper) in radians or metres (prismatic limits scaled with the
            model), in the part's joint coordinate: ``sign`` times PyBullet's joint position.
        sign: +1, or -1 where the URDF's upper limit is the closed state.
        axis_link: (3,) unit joint axis in the front link's frame (= the joint frame), times
            ``sign``: a positive motion in the part's coordinate opens it.
        front_link_index: PyBullet link index of the front.
        handle_link_index: link index of its handle, None when it has none.
        front_points_link: (N, 3) mesh vertices of the front (handle excluded), link frame, metres.
        handle_points_link: (M, 3) mesh vertices of the handle, (0, 3) when there is none.
    """

    joint_name: str
    joint_index: int
    kind: str
    limits: tuple[float, float]
    sign: float
    axis_link: np.ndarray
    front_link_index: int
    handle_link_index: int | None
    front_points_link: np.ndarray
    handle_points_link: np.ndarray


@dataclass(frozen=True)
class PartNetModel:
    """A loaded PartNet-Mobility model.

    Attributes:
        body_id: PyBullet body.
        folder: where it was loaded from.
        scale: the global scale it was loaded with.
        parts: its moving parts.
        link_points: link index (-1 = base) -> (N, 3) its mesh vertices in its link frame,
            metres (for the model's true extent: PyBullet's AABB adds collision margins).
    """

    body_id: int
    folder: Path
    scale: float
    parts: tuple[MovingPart, ...]
    link_points: dict[int, np.ndarray]

    def points_world(self, world: World) -> np.ndarray:
        """(N, 3) every mesh vertex of the model in the world, now."""
        return np.concatenate([apply(link_frame_pose(world, self.body_id, index), points)
                               for index, points in self.link_points.items()])


def _origin(element: ET.Element | None) -> np.ndarray:
    """4x4 of a URDF <origin> (identity when absent)."""
    if element is None:
        return np.eye(4)
    xyz = [float(v) for v in element.get("xyz", "0 0 0").split()]
    rpy = [float(v) for v in element.get("rpy", "0 0 0").split()]
    return make_T(Rotation.from_euler("xyz", rpy).as_matrix(), xyz)


def _obj_vertices(path: Path) -> np.ndarray:
    """(V, 3) vertices of an OBJ file (its "v" lines)."""
    if not path.is_file():
        raise InputError(str(path), "mesh referenced by mobility.urdf not found")
    rows = [line.split()[1:4] for line in path.read_text(errors="replace").splitlines() if line.startswith("v ")]
    return np.asarray(rows, dtype=np.float64).reshape(-1, 3)


def _visual_points(visual: ET.Element, folder: Path) -> np.ndarray:
    """Vertices of a visual's mesh in its link frame (unscaled model units)."""
    mesh = visual.find("geometry/mesh")
    if mesh is None:
        return np.zeros((0, 3))
    scale = np.array([float(v) for v in mesh.get("scale", "1 1 1").split()])
    return apply(_origin(visual.find("origin")), _obj_vertices(folder / mesh.get("filename", "")) * scale)


def _is_handle(name: str) -> bool:
    return "handle" in name.lower()


def _rewrite(root: ET.Element, folder: Path) -> dict[str, tuple[str, np.ndarray, np.ndarray]]:
    """Makes mesh paths absolute, gives links without one an inertial (PyBullet warns), and
    moves each moving link's handle visuals into a fixed child link "<link>_handle". Returns, by
    front link name, (handle link name or "", front vertices, handle vertices) in the front link
    frame (unscaled)."""
    links = {link.get("name", ""): link for link in root.findall("link")}
    for element in links.values():
        if element.find("inertial") is None:
            inertial = ET.SubElement(element, "inertial")
            ET.SubElement(inertial, "mass", {"value": "1"})
            ET.SubElement(inertial, "inertia", {k: "0.01" if k[1] == k[2] else "0" for k in
                                                ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")})
    moving = [j for j in root.findall("joint") if j.get("type") in ("revolute", "prismatic")]
    fronts: dict[str, tuple[str, np.ndarray, np.ndarray]] = {}
    for joint in moving:
        child = joint.find("child")
        name = "" if child is None else child.get("link", "")
        link = links.get(name)
        if link is None:
            raise InputError(str(folder / "mobility.urdf"), f"joint {joint.get('name')!r} has no child link {name!r}")
        visuals = link.findall("visual")
        handle_visuals = [v for v in visuals if _is_handle(v.get("name", ""))]
        front_points = [_visual_points(v, folder) for v in visuals if not _is_handle(v.get("name", ""))]
        handle_points = [_visual_points(v, folder) for v in handle_visuals]
        handle_name = ""
        # A child link named like a handle, fixed to the front, is its handle as it stands.
        for fixed in root.findall("joint"):
            parent, grandchild = fixed.find("parent"), fixed.find("child")
            if (fixed.get("type") == "fixed" and parent is not None and grandchild is not None
                    and parent.get("link") == name and _is_handle(grandchild.get("link", ""))):
                handle_name = grandchild.get("link", "")
                T_front_handle = _origin(fixed.find("origin"))
                handle_points += [apply(T_front_handle, _visual_points(v, folder))
                                  for v in links[handle_name].findall("visual")]
        if handle_visuals and not handle_name:
            handle_name = f"{name}_handle"
            new_link = ET.SubElement(root, "link", {"name": handle_name})
            inertial = ET.SubElement(new_link, "inertial")
            ET.SubElement(inertial, "mass", {"value": "0.05"})
            ET.SubElement(inertial, "inertia", {"ixx": "1e-4", "ixy": "0", "ixz": "0", "iyy": "1e-4", "iyz": "0",
                                                "izz": "1e-4"})
            for visual in handle_visuals:
                link.remove(visual)
                new_link.append(visual)
            fix = ET.SubElement(root, "joint", {"name": f"{handle_name}_fix", "type": "fixed"})
            ET.SubElement(fix, "parent", {"link": name})
            ET.SubElement(fix, "child", {"link": handle_name})
        fronts[name] = (handle_name, _stack(front_points), _stack(handle_points))
    for mesh in root.iter("mesh"):
        mesh.set("filename", str((folder / mesh.get("filename", "")).resolve()))
    return fronts


def _stack(points: list[np.ndarray]) -> np.ndarray:
    return np.concatenate(points) if points else np.zeros((0, 3))


def load_partnet(world: World, folder: str | Path, scale: float, T_world_base: np.ndarray) -> PartNetModel:
    """Loads ``folder/mobility.urdf`` with a fixed base, scaled by ``scale``, at ``T_world_base``.

    Raises:
        InputError: no mobility.urdf, a mesh it names is missing, or it has no moving joint.
    """
    folder = Path(folder)
    urdf = folder / "mobility.urdf"
    if not urdf.is_file():
        raise InputError(str(folder), "not a PartNet-Mobility folder: no mobility.urdf")
    try:
        root = ET.parse(urdf).getroot()
    except ET.ParseError as error:
        raise InputError(str(urdf), f"not valid XML: {error}") from None
    fronts = _rewrite(root, folder)
    if not fronts:
        raise InputError(str(urdf), "no revolute or prismatic joint")
    with tempfile.TemporaryDirectory(prefix="manipercept-partnet-") as tmp:
        path = Path(tmp) / "mobility.urdf"
        ET.ElementTree(root).write(path)
        position, quat = T_to_pose(T_world_base)
        body = p.loadURDF(str(path), position, quat, useFixedBase=True, globalScaling=float(scale),
                          physicsClientId=world.client)
    link_index = {}
    parts = []
    infos = [p.getJointInfo(body, j, physicsClientId=world.client) for j in range(p.getNumJoints(body,
                                                                                                 physicsClientId=world.client))]
    for info in infos:
        link_index[info[12].decode()] = info[0]
    for info in infos:
        name, child = info[1].decode(), info[12].decode()
        if child not in fronts or info[2] not in (p.JOINT_REVOLUTE, p.JOINT_PRISMATIC):
            continue
        handle_name, front_points, handle_points = fronts[child]
        kind = "revolute" if info[2] == p.JOINT_REVOLUTE else "prismatic"
        axis = np.asarray(info[13], dtype=np.float64)
        lower, upper = float(info[8]), float(info[9])  # PyBullet scales prismatic limits with the model
        sign = -1.0 if abs(upper) < abs(lower) else 1.0
        p.resetJointState(body, info[0], upper if sign < 0 else lower, 0.0, physicsClientId=world.client)
        limits = (-upper, -lower) if sign < 0 else (lower, upper)
        parts.append(MovingPart(name, info[0], kind, limits, sign, sign * axis / np.linalg.norm(axis), info[0],
                                link_index.get(handle_name) if handle_name else None,
                                front_points * scale, handle_points * scale))
    elements = {link.get("name", ""): link for link in root.findall("link")}
    children = {child.get("link", "") for child in root.iter("child")}
    names = {-1: next(name for name in elements if name not in children)}
    names.update({index: name for name, index in link_index.items()})
    link_points = {index: _stack([_visual_points(v, folder) for v in elements[name].findall("visual")]) * scale
                   for index, name in names.items() if name in elements}
    return PartNetModel(body, folder, float(scale), tuple(parts), {k: v for k, v in link_points.items() if len(v)})
