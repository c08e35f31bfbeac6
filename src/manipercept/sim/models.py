"""Models generated in code: articulated objects with ground-truth joints and parts, and bodies
that move on a prescribed path (belts, turntables, conveyors).

Articulated models are URDFs of labelled primitive parts, written to a temporary folder, loaded
and deleted again (PyBullet keeps what it needs in memory). Every part keeps its name, label and
pose in its link, so ground truth (per-part volumetric centroids, joint axes in the world) is
exact rather than measured.
"""

from __future__ import annotations

import tempfile
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np
import pybullet as p
from scipy.spatial.transform import Rotation, Slerp

from manipercept.core.se3 import apply, make_T, rotation_from_axis_angle
from manipercept.sim.world import T_to_pose, World, pose_to_T

# Cylinders in URDF and PyBullet have their axis along z; these turn it onto x or y.
_Z_TO_X = rotation_from_axis_angle([0.0, 1.0, 0.0], np.pi / 2)
_Z_TO_Y = rotation_from_axis_angle([1.0, 0.0, 0.0], -np.pi / 2)


# -- articulated models -----------------------------------------------------------------------
@dataclass(frozen=True)
class Part:
    """One labelled primitive shape of a link (its visual and its collision shape).

    Attributes:
        name: unique name in the model ("rod_left", "bearing_right", ...).
        label: class a detector should report ("rod", "bearing", "block", "handle", ...).
        kind: "box" or "cylinder".
        size: box: full extents (x, y, z); cylinder: (radius, length), axis along the part's z.
        T_link_part: pose of the part's centre in its link frame (4x4).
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

    def inertia_about_centre(self, mass: float) -> np.ndarray:
        """3x3 inertia tensor of the solid part about its centre, in the link frame."""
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


@dataclass(frozen=True)
class JointAxis:
    """A joint's ground-truth axis in the world frame.

    Attributes:
        point_world: (3,) a point on the axis (the joint frame origin; for a prismatic joint it
            moves with the joint, the direction does not).
        direction_world: (3,) unit direction.
        kind: "prismatic" or "revolute".
    """

    point_world: np.ndarray
    direction_world: np.ndarray
    kind: str


@dataclass(frozen=True)
class PartTruth:
    """Ground truth of one part at the time it was read.

    Attributes:
        name, label: as in :class:`Part`.
        link: name of the link the part belongs to.
        T_world_part: pose of the part's centre.
        centroid_world: (3,) volumetric centroid (the centre of the primitive).
    """

    name: str
    label: str
    link: str
    T_world_part: np.ndarray
    centroid_world: np.ndarray


@dataclass
class ArticulatedModel:
    """A generated articulated object loaded into a world.

    Attributes:
        body_id: PyBullet body id.
        name: model name.
        links: link specs by name.
        joints: joint specs by name.
        link_index: PyBullet link index by link name (-1 for the base).
        joint_index: PyBullet joint index by joint name.
        urdf: the URDF text it was loaded from.
    """

    body_id: int
    name: str
    links: dict[str, LinkSpec]
    joints: dict[str, JointSpec]
    link_index: dict[str, int]
    joint_index: dict[str, int]
    urdf: str

    def T_world_link(self, world: World, link: str) -> np.ndarray:
        """Pose of a link's frame (the URDF link frame, not its centre of mass)."""
        index = self.link_index[link]
        if index == -1:  # the base's inertial frame is made to coincide with its link frame
            return pose_to_T(*p.getBasePositionAndOrientation(self.body_id, physicsClientId=world.client))
        state = p.getLinkState(self.body_id, index, computeForwardKinematics=True, physicsClientId=world.client)
        return pose_to_T(state[4], state[5])

    def joint_axis_world(self, world: World, joint: str) -> JointAxis:
        """The joint's axis in the world frame, from the child link's frame (= the joint frame)."""
        spec = self.joints[joint]
        T_world_child = self.T_world_link(world, spec.child)
        direction = T_world_child[:3, :3] @ np.asarray(spec.axis, dtype=np.float64)
        return JointAxis(T_world_child[:3, 3].copy(), direction / np.linalg.norm(direction), spec.kind)

    def set_joint(self, world: World, joint: str, position: float) -> None:
        """Teleports a joint to ``position`` (metres or radians) at rest."""
        p.resetJointState(self.body_id, self.joint_index[joint], float(position), 0.0, physicsClientId=world.client)

    def joint_position(self, world: World, joint: str) -> float:
        return float(p.getJointState(self.body_id, self.joint_index[joint], physicsClientId=world.client)[0])

    def parts_world(self, world: World) -> list[PartTruth]:
        """Every part's pose and volumetric centroid in the world, now."""
        truths = []
        for link in self.links.values():
            T_world_link = self.T_world_link(world, link.name)
            for part in link.parts:
                T_world_part = T_world_link @ part.T_link_part
                truths.append(PartTruth(part.name, part.label, link.name, T_world_part, T_world_part[:3, 3].copy()))
        return truths

    def part_centroids_world(self, world: World) -> dict[str, np.ndarray]:
        """(3,) volumetric centroid of each part in the world, by part name."""
        return {truth.name: truth.centroid_world for truth in self.parts_world(world)}

    def link_centroid_world(self, world: World, link: str) -> np.ndarray:
        """(3,) volumetric centroid of a whole link (volume-weighted over its parts)."""
        spec = self.links[link]
        return apply(self.T_world_link(world, link), _centroid_link(spec.parts))


def articulated_model(world: World, name: str, links: list[LinkSpec], joints: list[JointSpec],
                      T_world_base: np.ndarray | None = None, label: str | None = None) -> ArticulatedModel:
    """Writes a URDF for ``links`` and ``joints`` and loads it with a fixed base.

    Args:
        world: the world to load into.
        name: model name (also the registered object's name).
        links: the links; the first is the base.
        joints: joints connecting them (parents before children).
        T_world_base: pose of the base link frame.
        label: when given, the model is registered in ``world.objects`` under this label
            (detectors then see the whole body as one object; its parts are in the record).

    Returns:
        The loaded model with its ground-truth accessors; joints are at position 0.
    """
    urdf = _urdf(name, links, joints)
    with tempfile.TemporaryDirectory(prefix="manipercept-urdf-") as folder:
        path = Path(folder) / f"{name}.urdf"
        path.write_text(urdf)
        position, quat = T_to_pose(np.eye(4) if T_world_base is None else T_world_base)
        body_id = p.loadURDF(str(path), position, quat, useFixedBase=True, physicsClientId=world.client)
    link_index = {links[0].name: -1}
    joint_index = {}
    for j in range(p.getNumJoints(body_id, physicsClientId=world.client)):
        info = p.getJointInfo(body_id, j, physicsClientId=world.client)
        joint_index[info[1].decode()] = j
        link_index[info[12].decode()] = j
    joint_specs = {joint.name: joint for joint in joints}
    for joint in joints:
        if joint.kind != "fixed":
            # The default velocity motor acts as joint friction: holds still, yields to a push.
            p.setJointMotorControl2(body_id, joint_index[joint.name], p.VELOCITY_CONTROL, targetVelocity=0.0,
                                    force=joint.friction, physicsClientId=world.client)
    if label is not None:
        world.register(body_id, label, "urdf", {"model": name}, name, make_T(None, _centroid_link(links[0].parts)))
    return ArticulatedModel(body_id, name, {link.name: link for link in links}, joint_specs, link_index,
                            joint_index, urdf)


def _centroid_link(parts: tuple[Part, ...]) -> np.ndarray:
    volumes = np.array([part.volume for part in parts])
    centres = np.array([part.T_link_part[:3, 3] for part in parts])
    return volumes @ centres / volumes.sum()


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
    centre = np.zeros(3) if is_base else _centroid_link(link.parts)
    inertia = np.zeros((3, 3))
    for part, mass in zip(link.parts, masses):
        offset = part.T_link_part[:3, 3] - centre
        inertia += part.inertia_about_centre(mass) + mass * (offset @ offset * np.eye(3) - np.outer(offset, offset))
    # URDF readers use the diagonal; put the principal axes into the inertial frame instead.
    principal, axes = np.linalg.eigh(inertia)
    if np.linalg.det(axes) < 0:
        axes[:, 0] *= -1
    ixx, iyy, izz = np.maximum(principal, 1e-9)
    return (f"<inertial>{_origin(make_T(axes, centre))}<mass value=\"{link.mass:.9g}\"/>"
            f'<inertia ixx="{ixx:.9g}" ixy="0" ixz="0" iyy="{iyy:.9g}" iyz="0" izz="{izz:.9g}"/></inertial>')


def _urdf(name: str, links: list[LinkSpec], joints: list[JointSpec]) -> str:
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


def _table_pose(position: tuple[float, float, float], yaw_rad: float) -> np.ndarray:
    return make_T(rotation_from_axis_angle([0.0, 0.0, 1.0], yaw_rad), position)


# -- rail block ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class RailBlockConfig:
    """A block sliding on two parallel rods (the seed-000 rig). Lengths in metres.

    The base frame has x along the rail, z up, origin on the table midway between the rods.

    Attributes:
        position: base frame origin in the world (on the table surface).
        rail_yaw_rad: rail direction in the table plane, from the world x axis.
        rod_length, rod_spacing, rod_radius: the two rods (spacing between their axes).
        rod_height: height of the rod axes above the table.
        support_thickness: length along the rail of each end support.
        block_size: (along rail, across, height) of the block.
        bearing_radius, bearing_length: the two linear bearings, coaxial with the rods; their
            upper halves are inside the block, the lower halves show below it (and, when longer
            than the block, their ends stick out in front of and behind it).
        block_mass: kg of the block and its bearings together.
        block_position: initial joint position (block centre from the rail middle, metres).
        friction: force in N that holds the block in place.
        block_rgba, bearing_rgba, rod_rgba, support_rgba: colours.
    """

    position: tuple[float, float, float] = (0.6, 0.0, 0.0)
    rail_yaw_rad: float = 0.0
    rod_length: float = 0.40
    rod_spacing: float = 0.10
    rod_radius: float = 0.006
    rod_height: float = 0.05
    support_thickness: float = 0.02
    block_size: tuple[float, float, float] = (0.08, 0.14, 0.04)
    bearing_radius: float = 0.014
    bearing_length: float = 0.06
    block_mass: float = 0.5
    block_position: float = 0.05
    friction: float = 2.0
    block_rgba: tuple[float, float, float, float] = (0.8, 0.55, 0.3, 1.0)
    bearing_rgba: tuple[float, float, float, float] = (0.25, 0.25, 0.3, 1.0)
    rod_rgba: tuple[float, float, float, float] = (0.75, 0.75, 0.78, 1.0)
    support_rgba: tuple[float, float, float, float] = (0.25, 0.25, 0.3, 1.0)


def rail_block_travel(config: RailBlockConfig) -> float:
    """Largest |joint position| of the block before it or a bearing meets an end support."""
    return config.rod_length / 2 - config.support_thickness - max(config.block_size[0], config.bearing_length) / 2


def rail_block(world: World, config: RailBlockConfig | None = None, name: str = "rail_block") -> ArticulatedModel:
    """Loads the rail-block rig with one link per labelled part.

    PyBullet's segmentation mask tells links apart, not the shapes of a link, so every labelled
    part is a link of its own: base "rails" (the two end supports) with the rods "rod_left" and
    "rod_right" on fixed joints; link "block" on prismatic joint "slide" along the base x axis,
    carrying "bearing_left" and "bearing_right" on fixed joints. Each link is named after its
    only part; :func:`parts_by_link` maps link indices to parts.

    Part labels: "rod", "support", "block", "bearing".
    """
    cfg = config or RailBlockConfig()
    half_spacing, h = cfg.rod_spacing / 2, cfg.rod_height
    support_height = h + 2 * cfg.rod_radius + 0.01
    support_width = cfg.rod_spacing + 2 * cfg.bearing_radius + 0.02
    support_x = cfg.rod_length / 2 - cfg.support_thickness / 2
    base = LinkSpec("rails", (
        Part("support_back", "support", "box", (cfg.support_thickness, support_width, support_height),
             make_T(None, [-support_x, 0, support_height / 2]), cfg.support_rgba),
        Part("support_front", "support", "box", (cfg.support_thickness, support_width, support_height),
             make_T(None, [support_x, 0, support_height / 2]), cfg.support_rgba),
    ), mass=0.0)
    length, width, height = cfg.block_size
    block_volume = length * width * height
    bearing_volume = np.pi * cfg.bearing_radius**2 * cfg.bearing_length
    bearing_mass = cfg.block_mass * bearing_volume / (block_volume + 2 * bearing_volume)
    links, joints = [base], []
    for side, y in (("left", half_spacing), ("right", -half_spacing)):
        # Link frames sit at the part centres, axes as the base's (x along the rail).
        links.append(LinkSpec(f"rod_{side}", (
            Part(f"rod_{side}", "rod", "cylinder", (cfg.rod_radius, cfg.rod_length), make_T(_Z_TO_X), cfg.rod_rgba),
        ), mass=0.1))
        joints.append(JointSpec(f"rod_{side}_mount", "fixed", "rails", f"rod_{side}", make_T(None, [0, y, h])))
    # Block link frame: on the rail centre line at rod-axis height.
    links.append(LinkSpec("block", (
        Part("block", "block", "box", cfg.block_size, make_T(None, [0, 0, height / 2]), cfg.block_rgba),
    ), mass=cfg.block_mass - 2 * bearing_mass))
    travel = rail_block_travel(cfg)
    joints.append(JointSpec("slide", "prismatic", "rails", "block", make_T(None, [0, 0, h]), (1.0, 0.0, 0.0),
                            -travel, travel, cfg.friction))
    for side, y in (("left", half_spacing), ("right", -half_spacing)):
        links.append(LinkSpec(f"bearing_{side}", (
            Part(f"bearing_{side}", "bearing", "cylinder", (cfg.bearing_radius, cfg.bearing_length), make_T(_Z_TO_X),
                 cfg.bearing_rgba),
        ), mass=bearing_mass))
        joints.append(JointSpec(f"bearing_{side}_mount", "fixed", "block", f"bearing_{side}",
                                make_T(None, [0, y, 0])))
    model = articulated_model(world, name, links, joints, _table_pose(cfg.position, cfg.rail_yaw_rad))
    model.set_joint(world, "slide", cfg.block_position)
    return model


def parts_by_link(model: ArticulatedModel) -> dict[int, Part]:
    """PyBullet link index (-1 = base) -> the part of each link that holds exactly one part.

    With :func:`rail_block` this covers every rod, bearing and the block, so a pixel's
    (body, link) from the segmentation mask names the part it shows.
    """
    return {model.link_index[name]: link.parts[0] for name, link in model.links.items() if len(link.parts) == 1}


def rigid_centroid_world(model: ArticulatedModel, world: World, link: str) -> np.ndarray:
    """(3,) volumetric centroid of a link together with every link fixed to it below it.

    For :func:`rail_block`'s "block" this is the moving body: the block and its two bearings.
    """
    names, frontier = [link], [link]
    while frontier:
        parent = frontier.pop()
        children = [j.child for j in model.joints.values() if j.parent == parent and j.kind == "fixed"]
        names += children
        frontier += children
    volumes, centres = [], []
    for name in names:
        T_world_link = model.T_world_link(world, name)
        for part in model.links[name].parts:
            volumes.append(part.volume)
            centres.append(apply(T_world_link, part.T_link_part[:3, 3]))
    return np.asarray(volumes) @ np.asarray(centres) / np.sum(volumes)


# -- cabinets with a drawer or a door -------------------------------------------------------------
@dataclass
class CabinetConfig:
    """A cabinet carcass with one front (drawer or door). Lengths in metres.

    The cabinet frame has x out of the front, z up, origin on the floor below the carcass centre.

    Attributes:
        position: cabinet frame origin in the world.
        yaw_rad: direction the front faces, from the world x axis.
        size: (depth, width, height) of the carcass.
        panel_thickness: of the carcass walls and the front.
        handle_length, handle_radius, handle_standoff: the bar handle on the front (its axis
            across the drawer, along the height of a door) and its distance from the front.
        front_mass: kg of the moving link.
        opening: initial joint position (metres for a drawer, radians for a door).
        drawer_travel: how far a drawer pulls out.
        door_max_angle: largest opening angle of a door in radians.
        hinge_side: door only: "left" or "right" edge seen from the front.
        friction: joint friction (N or N m).
    """

    position: tuple[float, float, float] = (0.8, 0.0, 0.0)
    yaw_rad: float = float(np.pi)
    size: tuple[float, float, float] = (0.40, 0.45, 0.35)
    panel_thickness: float = 0.018
    handle_length: float = 0.14
    handle_radius: float = 0.008
    handle_standoff: float = 0.03
    front_mass: float = 1.5
    opening: float = 0.0
    drawer_travel: float = 0.30
    door_max_angle: float = float(np.radians(110.0))
    hinge_side: str = "left"
    friction: float = 2.0


_CARCASS = (0.85, 0.85, 0.8, 1.0)
_FRONT = (0.55, 0.35, 0.2, 1.0)
_HANDLE = (0.3, 0.3, 0.32, 1.0)


def _carcass(cfg: CabinetConfig) -> LinkSpec:
    depth, width, height = cfg.size
    t = cfg.panel_thickness
    return LinkSpec("cabinet", (
        Part("cabinet_bottom", "cabinet", "box", (depth, width, t), make_T(None, [0, 0, t / 2]), _CARCASS),
        Part("cabinet_top", "cabinet", "box", (depth, width, t), make_T(None, [0, 0, height - t / 2]), _CARCASS),
        Part("cabinet_left", "cabinet", "box", (depth, t, height - 2 * t),
             make_T(None, [0, width / 2 - t / 2, height / 2]), _CARCASS),
        Part("cabinet_right", "cabinet", "box", (depth, t, height - 2 * t),
             make_T(None, [0, -width / 2 + t / 2, height / 2]), _CARCASS),
        Part("cabinet_back", "cabinet", "box", (t, width - 2 * t, height - 2 * t),
             make_T(None, [-depth / 2 + t / 2, 0, height / 2]), _CARCASS),
    ), mass=0.0)


def drawer(world: World, config: CabinetConfig | None = None, name: str = "drawer") -> ArticulatedModel:
    """Loads a cabinet with a drawer: link "drawer" (front, handle, box) on prismatic joint
    "drawer_slide" along the cabinet x axis (out of the front), from 0 (closed) to ``drawer_travel``.

    Part labels: "cabinet", "front", "handle", "drawer_box".
    """
    cfg = config or CabinetConfig()
    depth, width, height = cfg.size
    t, gap = cfg.panel_thickness, 0.003
    inner_width, inner_height = width - 2 * t - 2 * gap, height - 2 * t - 2 * gap
    box_depth, box_height = depth - 2 * t - gap, inner_height * 0.7
    # Drawer frame: centre of the front panel's back face when closed, flush with the carcass.
    box_floor = -inner_height / 2
    parts = (
        Part("drawer_front", "front", "box", (t, inner_width, inner_height), make_T(None, [t / 2, 0, 0]), _FRONT),
        Part("drawer_handle", "handle", "cylinder", (cfg.handle_radius, cfg.handle_length),
             make_T(_Z_TO_Y, [t + cfg.handle_standoff, 0, inner_height * 0.25]), _HANDLE),
        Part("drawer_handle_post_left", "handle", "box", (cfg.handle_standoff, 0.012, 0.012),
             make_T(None, [t + cfg.handle_standoff / 2, cfg.handle_length * 0.4, inner_height * 0.25]), _HANDLE),
        Part("drawer_handle_post_right", "handle", "box", (cfg.handle_standoff, 0.012, 0.012),
             make_T(None, [t + cfg.handle_standoff / 2, -cfg.handle_length * 0.4, inner_height * 0.25]), _HANDLE),
        Part("drawer_bottom", "drawer_box", "box", (box_depth, inner_width, t),
             make_T(None, [-box_depth / 2, 0, box_floor + t / 2]), _CARCASS),
        Part("drawer_side_left", "drawer_box", "box", (box_depth, t, box_height),
             make_T(None, [-box_depth / 2, inner_width / 2 - t / 2, box_floor + box_height / 2]), _CARCASS),
        Part("drawer_side_right", "drawer_box", "box", (box_depth, t, box_height),
             make_T(None, [-box_depth / 2, -inner_width / 2 + t / 2, box_floor + box_height / 2]), _CARCASS),
        Part("drawer_back", "drawer_box", "box", (t, inner_width - 2 * t, box_height),
             make_T(None, [-box_depth + t / 2, 0, box_floor + box_height / 2]), _CARCASS),
    )
    slide = JointSpec("drawer_slide", "prismatic", "cabinet", "drawer", make_T(None, [depth / 2, 0, height / 2]),
                      (1.0, 0.0, 0.0), 0.0, cfg.drawer_travel, cfg.friction)
    model = articulated_model(world, name, [_carcass(cfg), LinkSpec("drawer", parts, cfg.front_mass)], [slide],
                              _table_pose(cfg.position, cfg.yaw_rad))
    model.set_joint(world, "drawer_slide", cfg.opening)
    return model


def door(world: World, config: CabinetConfig | None = None, name: str = "door") -> ArticulatedModel:
    """Loads a cabinet with a door: link "door" (panel, handle) on revolute joint "hinge", a
    vertical axis at the front edge of the ``hinge_side``; positive angles open it outwards.

    Part labels: "cabinet", "front", "handle".
    """
    cfg = config or CabinetConfig()
    if cfg.hinge_side not in ("left", "right"):
        raise ValueError(f"hinge_side must be 'left' or 'right', got {cfg.hinge_side!r}")
    depth, width, height = cfg.size
    t, gap = cfg.panel_thickness, 0.003
    # Seen from the front (looking along -x), "left" is +y.
    side = 1.0 if cfg.hinge_side == "left" else -1.0
    panel_width, panel_height = width - 2 * gap, height - 2 * gap
    # Door frame: on the hinge axis at mid height; the panel extends from it across the front.
    parts = (
        Part("door_panel", "front", "box", (t, panel_width, panel_height),
             make_T(None, [t / 2, -side * panel_width / 2, 0]), _FRONT),
        Part("door_handle", "handle", "cylinder", (cfg.handle_radius, cfg.handle_length),
             make_T(None, [t + cfg.handle_standoff, -side * (panel_width - 0.05), 0]), _HANDLE),
        Part("door_handle_post_top", "handle", "box", (cfg.handle_standoff, 0.012, 0.012),
             make_T(None, [t + cfg.handle_standoff / 2, -side * (panel_width - 0.05), cfg.handle_length * 0.4]),
             _HANDLE),
        Part("door_handle_post_bottom", "handle", "box", (cfg.handle_standoff, 0.012, 0.012),
             make_T(None, [t + cfg.handle_standoff / 2, -side * (panel_width - 0.05), -cfg.handle_length * 0.4]),
             _HANDLE),
    )
    hinge_origin = make_T(None, [depth / 2, side * (width / 2 - gap), height / 2])
    # About +z on the left, -z on the right: either way a positive angle swings the door out.
    hinge = JointSpec("hinge", "revolute", "cabinet", "door", hinge_origin, (0.0, 0.0, side), 0.0,
                      cfg.door_max_angle, cfg.friction)
    model = articulated_model(world, name, [_carcass(cfg), LinkSpec("door", parts, cfg.front_mass)], [hinge],
                              _table_pose(cfg.position, cfg.yaw_rad))
    model.set_joint(world, "hinge", cfg.opening)
    return model


# -- bodies on prescribed paths --------------------------------------------------------------------
PathFunction = Callable[[float], tuple[np.ndarray, np.ndarray, np.ndarray]]
"""t -> (T_world_body, v_world of the body origin (3,), omega_world (3,))."""


@dataclass(frozen=True)
class LinearPath:
    """Constant velocity along a line from ``T_world_start`` at time ``t0``."""

    T_world_start: np.ndarray
    velocity: np.ndarray
    t0: float = 0.0

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        velocity = np.asarray(self.velocity, dtype=np.float64)
        T = self.T_world_start.copy()
        T[:3, 3] += velocity * (t - self.t0)
        return T, velocity, np.zeros(3)


@dataclass(frozen=True)
class RotationPath:
    """Rotation at ``angular_speed`` (rad/s) about the axis through ``axis_point`` along ``axis``."""

    T_world_start: np.ndarray
    axis_point: np.ndarray
    axis: np.ndarray
    angular_speed: float
    t0: float = 0.0

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        axis = np.asarray(self.axis, dtype=np.float64) / np.linalg.norm(self.axis)
        centre = np.asarray(self.axis_point, dtype=np.float64)
        R = rotation_from_axis_angle(axis, self.angular_speed * (t - self.t0))
        T_rotation = make_T(R, centre - R @ centre)  # rotation about the axis line
        T = T_rotation @ self.T_world_start
        omega = self.angular_speed * axis
        return T, np.cross(omega, T[:3, 3] - centre), omega


@dataclass(frozen=True)
class WaypointPath:
    """Piecewise-linear positions and slerped rotations through timed poses; holds at the ends.

    Attributes:
        times: (n,) increasing times in seconds.
        poses: (n, 4, 4) T_world_body at those times.
    """

    times: np.ndarray
    poses: np.ndarray

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        times, poses = np.asarray(self.times, dtype=np.float64), np.asarray(self.poses, dtype=np.float64)
        if t <= times[0] or t >= times[-1]:
            return (poses[0] if t <= times[0] else poses[-1]).copy(), np.zeros(3), np.zeros(3)
        i = int(np.searchsorted(times, t, side="right")) - 1
        dt = times[i + 1] - times[i]
        s = (t - times[i]) / dt
        rotations = Rotation.from_matrix(poses[i:i + 2, :3, :3])
        R = Slerp([0.0, 1.0], rotations)([s]).as_matrix()[0]
        velocity = (poses[i + 1, :3, 3] - poses[i, :3, 3]) / dt
        omega = (rotations[1] * rotations[0].inv()).as_rotvec() / dt
        return make_T(R, poses[i, :3, 3] + s * dt * velocity), velocity, omega


class KinematicBody:
    """A body whose pose follows ``path(t)`` and that carries what rests on it.

    PyBullet ignores the velocity of static (mass 0) bodies, so the body is dynamic: before
    every step it is put on its path, given the path's velocity (which the contact solver
    passes on to objects on it through friction) and held up against gravity. It does not
    collide with static bodies (floor, tables, fixed bases), so it may overlap them.

    Args:
        world: the world; :meth:`update` runs before each of its steps when ``auto_update``.
        body_id: a body with mass > 0 (heavy, so objects on it do not push it during a step).
        path: the body's pose and velocity as a function of world time.
        auto_update: register :meth:`update` as a before-step hook of ``world``.
    """

    def __init__(self, world: World, body_id: int, path: PathFunction, auto_update: bool = True) -> None:
        self.body_id = body_id
        self.path = path
        self._c = world.client
        dynamics = p.getDynamicsInfo(body_id, -1, physicsClientId=self._c)
        self._mass = dynamics[0]
        if self._mass <= 0.0:
            raise ValueError(f"body {body_id} has mass 0; PyBullet ignores a static body's velocity, give it a mass")
        gravity = p.getPhysicsEngineParameters(physicsClientId=self._c)
        self._gravity = np.array([gravity[f"gravityAcceleration{axis}"] for axis in "XYZ"])
        self._seen_bodies: set[int] = {body_id}
        # The path moves the link frame; PyBullet places and moves the centre of mass.
        self._T_body_com = pose_to_T(dynamics[3], dynamics[4])
        if auto_update:
            world.add_before_step(self.update)
        self.update(world)

    def T_world_body(self, t: float) -> np.ndarray:
        return self.path(t)[0]

    def update(self, world: World) -> None:
        """Puts the body where its path is at ``world.time``, moving with the path's velocity."""
        self._ignore_static_bodies()
        T_world_body, velocity, omega = self.path(world.time)
        T_world_com = T_world_body @ self._T_body_com
        velocity_com = velocity + np.cross(omega, T_world_com[:3, 3] - T_world_body[:3, 3])
        position, quat = T_to_pose(T_world_com)
        p.resetBasePositionAndOrientation(self.body_id, position, quat, physicsClientId=self._c)
        p.resetBaseVelocity(self.body_id, velocity_com.tolist(), omega.tolist(), physicsClientId=self._c)
        p.applyExternalForce(self.body_id, -1, (-self._mass * self._gravity).tolist(), position, p.WORLD_FRAME,
                             physicsClientId=self._c)

    def _ignore_static_bodies(self) -> None:
        """Turns off contacts with fixed bases (mass 0: floor, tables, robot bases), new ones too.

        PyBullet's group/mask filter lets a pair collide if either side accepts the other, and
        static bodies accept everything, so pairs are filtered one by one.
        """
        count = p.getNumBodies(physicsClientId=self._c)
        if count == len(self._seen_bodies):
            return
        for i in range(count):
            other = p.getBodyUniqueId(i, physicsClientId=self._c)
            if other in self._seen_bodies:
                continue
            self._seen_bodies.add(other)
            if p.getDynamicsInfo(other, -1, physicsClientId=self._c)[0] == 0.0:
                p.setCollisionFilterPair(self.body_id, other, -1, -1, 0, physicsClientId=self._c)


@dataclass
class TurntableConfig:
    """A disc rotating about its vertical axis.

    Attributes:
        position: centre of the disc's top face in the world.
        radius, thickness: disc size in metres.
        angular_speed: rad/s, positive counter-clockwise seen from above.
        mass: kg (heavy, so objects on it do not disturb it).
        rgba: colour.
    """

    position: tuple[float, float, float] = (0.6, 0.0, 0.05)
    radius: float = 0.15
    thickness: float = 0.02
    angular_speed: float = 0.5
    mass: float = 50.0
    rgba: tuple[float, float, float, float] = (0.3, 0.3, 0.35, 1.0)


def turntable(world: World, config: TurntableConfig | None = None) -> KinematicBody:
    """Creates a turntable that carries objects placed on it round its axis."""
    cfg = config or TurntableConfig()
    centre = np.asarray(cfg.position, dtype=np.float64) - [0.0, 0.0, cfg.thickness / 2]
    body_id = _dynamic_primitive(world, p.GEOM_CYLINDER, {"radius": cfg.radius, "height": cfg.thickness}, cfg.mass,
                                 cfg.rgba, make_T(None, centre))
    path = RotationPath(make_T(None, centre), centre, np.array([0.0, 0.0, 1.0]), cfg.angular_speed, world.time)
    return KinematicBody(world, body_id, path)


@dataclass
class ConveyorConfig:
    """A belt conveyor: a fixed slab whose top surface moves.

    Attributes:
        position: centre of the belt's top surface in the world.
        yaw_rad: running direction in the table plane, from the world x axis.
        length, width, thickness: slab size in metres.
        speed: belt speed in m/s along the running direction (may be negative or 0).
        friction: lateral friction coefficient of the belt surface.
        mass: kg (heavy, so objects on it do not disturb it).
        rgba: colour.
    """

    position: tuple[float, float, float] = (0.5, 0.0, 0.1)
    yaw_rad: float = 0.0
    length: float = 1.5
    width: float = 0.3
    thickness: float = 0.05
    speed: float = 0.1
    friction: float = 1.0
    mass: float = 100.0
    rgba: tuple[float, float, float, float] = (0.15, 0.15, 0.15, 1.0)


class _BeltPath:
    """A pose that stays put while reporting the belt's surface velocity."""

    def __init__(self, T_world_belt: np.ndarray, speed: float) -> None:
        self.T_world_belt = T_world_belt
        self.speed = speed

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.T_world_belt, self.speed * self.T_world_belt[:3, 0], np.zeros(3)


class Conveyor:
    """A belt that carries objects resting on it at its speed, by friction.

    The slab stays where it is; each step it is given the belt velocity, so the contact solver
    drags objects along (objects accelerate and stop through friction, as on a real belt).

    Attributes:
        body_id: the slab.
        T_world_belt: belt frame: origin at the top surface centre, x the running direction, z up.
    """

    def __init__(self, world: World, config: ConveyorConfig | None = None) -> None:
        cfg = self.config = config or ConveyorConfig()
        self.T_world_belt = _table_pose(cfg.position, cfg.yaw_rad)
        T_world_slab = self.T_world_belt @ make_T(None, [0.0, 0.0, -cfg.thickness / 2])
        half_extents = [cfg.length / 2, cfg.width / 2, cfg.thickness / 2]
        self.body_id = _dynamic_primitive(world, p.GEOM_BOX, {"halfExtents": half_extents}, cfg.mass, cfg.rgba,
                                          T_world_slab)
        p.changeDynamics(self.body_id, -1, lateralFriction=cfg.friction, physicsClientId=world.client)
        self._path = _BeltPath(T_world_slab, cfg.speed)
        self._body = KinematicBody(world, self.body_id, self._path)

    @property
    def speed(self) -> float:
        return self._path.speed

    def set_speed(self, speed: float) -> None:
        """Belt speed in m/s from the next step on (0 stops it)."""
        self._path.speed = float(speed)

    @property
    def direction_world(self) -> np.ndarray:
        """(3,) unit running direction."""
        return self.T_world_belt[:3, 0].copy()

    def surface_point(self, along: float, across: float = 0.0) -> np.ndarray:
        """(3,) point on the belt surface, ``along`` the running direction and ``across`` it."""
        return apply(self.T_world_belt, np.array([along, across, 0.0]))


def _dynamic_primitive(world: World, geometry: int, size: dict, mass: float, rgba: tuple,
                       T_world_body: np.ndarray) -> int:
    kwargs = {"physicsClientId": world.client}
    col = p.createCollisionShape(geometry, **size, **kwargs)
    visual_size = dict(size)
    if "height" in visual_size:  # visual cylinders call their height "length"
        visual_size["length"] = visual_size.pop("height")
    vis = p.createVisualShape(geometry, **visual_size, rgbaColor=rgba, **kwargs)
    position, quat = T_to_pose(T_world_body)
    return p.createMultiBody(mass, col, vis, position, quat, **kwargs)

