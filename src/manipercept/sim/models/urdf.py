"""Articulated models described in code: labelled primitive parts, links, joints, and their URDF.

Every part keeps its name, label and pose in its link, so ground truth (per-part volumetric
centroids, joint axes) is exact rather than measured. Nothing here needs a world: see
``articulated.py`` for loading a model.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from xml.sax.saxutils import quoteattr

import numpy as np
from scipy.spatial.transform import Rotation

from manipercept.core.se3 import make_T, rotation_from_axis_angle

# Cylinders in URDF and PyBullet have their axis along z; these turn it onto x or y.
Z_TO_X = rotation_from_axis_angle([0.0, 1.0, 0.0], np.pi / 2)
Z_TO_Y = rotation_from_axis_angle([1.0, 0.0, 0.0], -np.pi / 2)


@dataclass(frozen=True)
class Part:
    """One labelled primitive shape of a link (its visual and its collision shape).

    Attributes:
        name: unique name in the model ("rod_left", "bearing_right", ...).
        label: class a detector should report ("rod", "bearing", "block", "handle", ...).
        kind: "box" or "cylinder".
        size: box: full extents (x, y, z); cylinder: (radius, length), axis along the part's z.
        T_link_part: pose of the part's center in its link frame (4x4).
        rgba: colour.
    """

    name: str
    label: str
    kind: str
    size: tuple[float, ...]
    T_link_part: np.ndarray = field(default_factory=lambda: np.eye(4))
    rgba: tuple[float, float, float, float] = (0.7, 0.7, 0.7, 1.0)

    @property
    def volume(self) -> float:
        if self.kind == "box":
            return float(np.prod(self.size))
        radius, length = self.size
        return float(np.pi * radius**2 * length)

    def inertia_about_center(self, mass: float) -> np.ndarray:
        """3x3 inertia tensor of the solid part about its center, in the link frame."""
        if self.kind == "box":
            x, y, z = self.size
            diagonal = mass / 12.0 * np.array([y * y + z * z, x * x + z * z, x * x + y * y])
        else:
            radius, length = self.size
            side = mass * (3 * radius**2 + length**2) / 12.0
            diagonal = np.array([side, side, mass * radius**2 / 2.0])
        R = self.T_link_part[:3, :3]
        return R @ np.diag(diagonal) @ R.T


@dataclass(frozen=True)
class LinkSpec:
    """A rigid link made of parts; its mass is spread over the parts by volume."""

    name: str
    parts: tuple[Part, ...]
    mass: float = 1.0


@dataclass(frozen=True)
class JointSpec:
    """A joint between two links.

    Attributes:
        name: joint name.
        kind: "prismatic", "revolute" or "fixed".
        parent, child: link names.
        T_parent_joint: the joint frame in the parent link frame; the child link frame
            coincides with it at joint position 0.
        axis: unit axis in the joint frame (translation or rotation axis).
        lower, upper: limits in metres or radians.
        friction: force (N) or torque (N m) the joint resists motion with, so the object stays
            where it is put but a robot can move it.
    """

    name: str
    kind: str
    parent: str
    child: str
    T_parent_joint: np.ndarray = field(default_factory=lambda: np.eye(4))
    axis: tuple[float, float, float] = (1.0, 0.0, 0.0)
    lower: float = 0.0
    upper: float = 0.0
    friction: float = 1.0


def link_centroid(parts: tuple[Part, ...]) -> np.ndarray:
    """(3,) volumetric centroid of a link's parts, in the link frame."""
    volumes = np.array([part.volume for part in parts])
    centers = np.array([part.T_link_part[:3, 3] for part in parts])
    return volumes @ centers / volumes.sum()


def _origin(T: np.ndarray) -> str:
    # URDF rpy is roll-pitch-yaw about fixed axes: R = Rz(yaw) Ry(pitch) Rx(roll).
    with warnings.catch_warnings():  # pitch +-90 deg (a cylinder along x) is fine for URDF
        warnings.simplefilter("ignore", UserWarning)
        rpy = Rotation.from_matrix(T[:3, :3]).as_euler("xyz")
    return f'<origin xyz="{" ".join(f"{v:.9g}" for v in T[:3, 3])}" rpy="{" ".join(f"{v:.9g}" for v in rpy)}"/>'


def _geometry(part: Part) -> str:
    if part.kind == "box":
        return f'<geometry><box size="{" ".join(f"{v:.9g}" for v in part.size)}"/></geometry>'
    if part.kind == "cylinder":
        return f'<geometry><cylinder radius="{part.size[0]:.9g}" length="{part.size[1]:.9g}"/></geometry>'
    raise ValueError(f"part {part.name!r}: unknown kind {part.kind!r}")


def _inertial(link: LinkSpec, is_base: bool) -> str:
    volumes = np.array([part.volume for part in link.parts])
    masses = link.mass * volumes / volumes.sum()
    # The base's inertial frame stays on its link frame so that the base pose PyBullet reports
    # is the model's pose (a fixed base does not care where its mass is).
    center = np.zeros(3) if is_base else link_centroid(link.parts)
    inertia = np.zeros((3, 3))
    for part, mass in zip(link.parts, masses):
        offset = part.T_link_part[:3, 3] - center
        inertia += part.inertia_about_center(mass) + mass * (offset @ offset * np.eye(3) - np.outer(offset, offset))
    # URDF readers use the diagonal; put the principal axes into the inertial frame instead.
    principal, axes = np.linalg.eigh(inertia)
    if np.linalg.det(axes) < 0:
        axes[:, 0] *= -1
    ixx, iyy, izz = np.maximum(principal, 1e-9)
    return (f"<inertial>{_origin(make_T(axes, center))}<mass value=\"{link.mass:.9g}\"/>"
            f'<inertia ixx="{ixx:.9g}" ixy="0" ixz="0" iyy="{iyy:.9g}" iyz="0" izz="{izz:.9g}"/></inertial>')


def urdf_text(name: str, links: list[LinkSpec], joints: list[JointSpec]) -> str:
    """URDF of ``links`` (the first is the base) and ``joints``; every part is a visual and a collision
    shape of its link, named after the part."""
    lines = [f"<robot name={quoteattr(name)}>"]
    for i, link in enumerate(links):
        lines.append(f"  <link name={quoteattr(link.name)}>")
        lines.append(f"    {_inertial(link, is_base=i == 0)}")
        for part in link.parts:
            colour = " ".join(f"{v:.4g}" for v in part.rgba)
            lines.append(f"    <visual name={quoteattr(part.name)}>{_origin(part.T_link_part)}{_geometry(part)}"
                         f"<material name={quoteattr(part.name + '_colour')}><color rgba=\"{colour}\"/></material>"
                         "</visual>")
            lines.append(f"    <collision>{_origin(part.T_link_part)}{_geometry(part)}</collision>")
        lines.append("  </link>")
    for joint in joints:
        axis = " ".join(f"{v:.9g}" for v in joint.axis)
        lines.append(f"  <joint name={quoteattr(joint.name)} type=\"{joint.kind}\">"
                     f"<parent link={quoteattr(joint.parent)}/><child link={quoteattr(joint.child)}/>"
                     f"{_origin(joint.T_parent_joint)}<axis xyz=\"{axis}\"/>"
                     f'<limit lower="{joint.lower:.9g}" upper="{joint.upper:.9g}" effort="1000" velocity="10"/>'
                     "</joint>")
    lines.append("</robot>")
    return "\n".join(lines)
