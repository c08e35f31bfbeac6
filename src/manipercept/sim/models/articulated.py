"""Articulated models loaded into a world, with their ground truth.

A model's URDF (``urdf.py``) is written to a temporary folder, loaded and deleted again
(PyBullet keeps what it needs in memory). Ground truth (per-part volumetric centroids, joint
axes in the world) comes from the parts' poses in their links, exact rather than measured.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as p

from manipercept.core.se3 import apply, make_T, rotation_from_axis_angle
from manipercept.sim.models.urdf import JointSpec, LinkSpec, Part, link_centroid, urdf_text
from manipercept.sim.world import T_to_pose, World, pose_to_T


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
        T_world_part: pose of the part's center.
        centroid_world: (3,) volumetric centroid (the center of the primitive).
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
        """Pose of a link's frame (the URDF link frame, not its center of mass)."""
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
        return apply(self.T_world_link(world, link), link_centroid(spec.parts))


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
    urdf = urdf_text(name, links, joints)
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
        world.register(body_id, label, "urdf", {"model": name}, name, make_T(None, link_centroid(links[0].parts)))
    return ArticulatedModel(body_id, name, {link.name: link for link in links}, joint_specs, link_index,
                            joint_index, urdf)


def parts_by_link(model: ArticulatedModel) -> dict[int, Part]:
    """PyBullet link index (-1 = base) -> the part of each link that holds exactly one part.

    With :func:`manipercept.sim.models.rail_block.rail_block` this covers every rod, bearing and the block, so a pixel's
    (body, link) from the segmentation mask names the part it shows.
    """
    return {model.link_index[name]: link.parts[0] for name, link in model.links.items() if len(link.parts) == 1}


def rigid_centroid_world(model: ArticulatedModel, world: World, link: str) -> np.ndarray:
    """(3,) volumetric centroid of a link together with every link fixed to it below it.

    For :func:`manipercept.sim.models.rail_block.rail_block`'s "block" this is the moving body: the block
    and its two bearings.
    """
    names, frontier = [link], [link]
    while frontier:
        parent = frontier.pop()
        children = [j.child for j in model.joints.values() if j.parent == parent and j.kind == "fixed"]
        names += children
        frontier += children
    volumes, centers = [], []
    for name in names:
        T_world_link = model.T_world_link(world, name)
        for part in model.links[name].parts:
            volumes.append(part.volume)
            centers.append(apply(T_world_link, part.T_link_part[:3, 3]))
    return np.asarray(volumes) @ np.asarray(centers) / np.sum(volumes)


def table_pose(position: tuple[float, float, float], yaw_rad: float) -> np.ndarray:
    """(4, 4) pose at ``position`` with z up and x at ``yaw_rad`` from the world x axis."""
    return make_T(rotation_from_axis_angle([0.0, 0.0, 1.0], yaw_rad), position)
