"""Immutable records that flow between stages. Arrays are numpy; frames are said in names."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from manipercept.core.camera import CameraIntrinsics


@dataclass(frozen=True)
class RGBDFrame:
    """One registered colour + depth image.

    Attributes:
        color: (H, W, 3) uint8 RGB.
        depth: (H, W) float32 metres; 0 or NaN = no reading. None for a colour camera without
            depth (the pellet bin's photo: its depth comes from the laser scan).
        intrinsics: camera model shared by colour and depth.
        stamp: time in seconds.
        name: stem of the frame (file name without extension, or a sequence number).
        T_world_camera: camera pose when known (simulation, robot kinematics), else None.
    """

    color: np.ndarray
    depth: np.ndarray | None
    intrinsics: CameraIntrinsics
    stamp: float = 0.0
    name: str = ""
    T_world_camera: np.ndarray | None = None

    def depth_image(self) -> np.ndarray:
        """The depth image; a ValueError naming the frame for a colour-only frame."""
        if self.depth is None:
            raise ValueError(f"frame {self.name!r} has no depth image")
        return self.depth


@dataclass(frozen=True)
class StereoFrame:
    """A stereo pair; ``T_left_right`` maps right-camera coordinates to the left camera."""

    left: np.ndarray
    right: np.ndarray
    intrinsics_left: CameraIntrinsics
    intrinsics_right: CameraIntrinsics
    T_left_right: np.ndarray
    stamp: float = 0.0
    name: str = ""

    @property
    def baseline(self) -> float:
        return float(np.linalg.norm(self.T_left_right[:3, 3]))


@dataclass(frozen=True)
class StereoKeypoints:
    """Keypoints of one rectified stereo pair (``stereo/keypoints.py``).

    Attributes:
        pixels: (N, 2) float64 (u, v) in the rectified left image.
        points_camera: (N, 3) float64 triangulated points in the rectified left camera frame,
            NaN where the right image gave no match.
        descriptors: (N, D) uint8 binary descriptors (ORB 32 bytes, AKAZE 61).
        intrinsics: the rectified left camera, which pixels and points agree with.
        T_left_camera: (4, 4) maps rectified-left coordinates into the original left camera.
        image: (H, W) uint8 the rectified left image (the next frame's matching tracks its patches).
    """

    pixels: np.ndarray
    points_camera: np.ndarray
    descriptors: np.ndarray
    intrinsics: CameraIntrinsics
    T_left_camera: np.ndarray
    image: np.ndarray

    @property
    def has_point(self) -> np.ndarray:
        """(N,) bool: the keypoint was triangulated."""
        return np.isfinite(self.points_camera[:, 0])


@dataclass(frozen=True)
class Correspondences:
    """2D-3D correspondences between two frames: 3-D points of frame k-1 (its camera frame)
    with their pixels in frame k.

    Attributes:
        points_prev: (N, 3) float64 points of frame k-1.
        pixels_curr: (N, 2) float64 their pixels in frame k.
        index_prev: (N,) int64 keypoint indices in frame k-1's ``StereoKeypoints``.
        index_curr: (N,) int64 keypoint indices in frame k's.
    """

    points_prev: np.ndarray
    pixels_curr: np.ndarray
    index_prev: np.ndarray
    index_curr: np.ndarray


@dataclass(frozen=True)
class RangeScan:
    """Points measured by a range sensor.

    Attributes:
        points_sensor: (N, 3) float64 points in the sensor frame at measurement time.
        T_world_sensor: (N, 4, 4) pose per point (a swept profile scanner), or (4, 4) for all.
        stamp: time of the first point in seconds.
    """

    points_sensor: np.ndarray
    T_world_sensor: np.ndarray
    stamp: float = 0.0

    def points_world(self) -> np.ndarray:
        """(N, 3) points in the world frame."""
        T = self.T_world_sensor
        if T.ndim == 2:
            return self.points_sensor @ T[:3, :3].T + T[:3, 3]
        return np.einsum("nij,nj->ni", T[:, :3, :3], self.points_sensor) + T[:, :3, 3]


@dataclass(frozen=True)
class Detection:
    """A detector's output for one object in one image.

    Attributes:
        box: (4,) float64 pixels x0, y0, x1, y1 (x1, y1 exclusive).
        label: class name.
        score: confidence in [0, 1].
        mask: optional (H, W) bool instance mask.
    """

    box: np.ndarray
    label: str
    score: float = 1.0
    mask: np.ndarray | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "box", np.asarray(self.box, dtype=np.float64).reshape(4))


@dataclass(frozen=True)
class OrientedBox:
    """Box with center, full side lengths and rotation (columns = box axes) in some frame."""

    center: np.ndarray
    extent: np.ndarray
    R: np.ndarray


@dataclass(frozen=True)
class ObjectEstimate:
    """What the estimate stage says about one object in one frame, in ``frame_id`` coordinates.

    Attributes:
        label: class name.
        centroid: (3,) metres.
        num_points: points the estimate used.
        obb: oriented bounding box of the points, when computed.
        track_id: identity given by a tracker, None before tracking.
        frame_id: coordinate frame of the numbers ("camera" or "world").
        extras: named arrays a later stage adds (axis, approach normal, ...).
    """

    label: str
    centroid: np.ndarray
    num_points: int
    obb: OrientedBox | None = None
    track_id: int | None = None
    frame_id: str = "camera"
    extras: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass(frozen=True)
class JointHypothesis:
    """A front's joint as another reading of the same cues (the next one a robot tries), world frame.

    Attributes:
        kind: "prismatic" or "revolute".
        axis_point, axis_direction: (3,) the axis, as in :class:`FrontEstimate`.
        hinge_side: the hinge edge (revolute), None for a drawer.
    """

    kind: str
    axis_point: np.ndarray
    axis_direction: np.ndarray
    hinge_side: str | None = None


@dataclass(frozen=True)
class FrontEstimate:
    """One cabinet front's articulation, world frame (the camera frame when the pose is unknown).

    Attributes:
        detection: index of the front's detection in the frame's list.
        label: its class ("front_translational" or "front_rotational").
        kind: "prismatic" (a drawer) or "revolute" (a door or flap).
        plane_point, plane_normal: (3,) the front's outer face, the normal toward the camera;
            None when skipped before the plane.
        size: (width, height) of the front's rectangle in metres, or None.
        axis_point, axis_direction: (3,) the joint axis (unit direction; a drawer's opening
            direction out of the front, a door's signed so a positive angle opens it), or None.
        hinge_side: "left", "right", "bottom" or "top" as the camera sees it (revolute only).
        limits_guess: (lower, upper) in metres or radians, or None.
        handle_position: (3,) the handle's grasped center, or None.
        handle_direction: (3,) unit in-plane long direction of the handle (a bar's axis), or None.
        handle_detection: index of the handle's detection, or None.
        grasp_pose: (4, 4) T_world_grasp (z the approach, y the fingers' closing), or None.
        skip_reason: None, or why the front got no joint ("too few points", "no plane", ...);
            "no handle" keeps the joint but no grasp; "hinge edge at the image border" keeps
            the joint, whose axis lies on the image's edge rather than the front's.
        timings_ms: milliseconds per stage of this front ("plane", "axis", "handle", "total").
        source: "detected" (a front detection) or "recovered" (a handle detection no front held:
            the front recovered from depth around it; ``detection`` is then the handle's).
        label_conflict: the detector's class contradicted strong geometric cues (a bar's
            orientation and position), and ``kind`` is the cues' (``KitchenFrontsConfig.relabel_by_cues``).
        alternatives: the next joint hypotheses, best first (a door's other hinge edge, the
            other joint kind): what a robot tries when the first pull fails.
        handle_cue: where the handle came from: "detection", "depth" (a blob standing out of
            the front), "grip" (a groove's pixels: dark, or behind the front), None without one.
        hinge_visible: False when the chosen hinge edge lies on the image border (the front is
            cut there: the edge seen is the image's, the axis position a guess).
    """

    detection: int
    label: str
    kind: str
    plane_point: np.ndarray | None = None
    plane_normal: np.ndarray | None = None
    size: tuple[float, float] | None = None
    axis_point: np.ndarray | None = None
    axis_direction: np.ndarray | None = None
    hinge_side: str | None = None
    limits_guess: tuple[float, float] | None = None
    handle_position: np.ndarray | None = None
    handle_direction: np.ndarray | None = None
    handle_detection: int | None = None
    grasp_pose: np.ndarray | None = None
    skip_reason: str | None = None
    timings_ms: dict[str, float] = field(default_factory=dict)
    source: str = "detected"
    label_conflict: bool = False
    alternatives: tuple[JointHypothesis, ...] = ()
    handle_cue: str | None = None
    hinge_visible: bool = True


@dataclass(frozen=True)
class EnvironmentModel:
    """The articulated fronts of one frame and its scene cloud, world frame.

    Attributes:
        frame: the frame's name.
        fronts: one estimate per front detection, in detection order.
        scene_points: (N, 3) float32 the frame's points (subsampled).
        scene_colors: (N, 3) uint8 RGB of those points.
        frame_id: "world" when the frame had a camera pose, else "camera".
    """

    frame: str
    fronts: list[FrontEstimate]
    scene_points: np.ndarray
    scene_colors: np.ndarray
    frame_id: str = "world"
