"""rerun recordings: images, depth, masks, boxes, point clouds and estimates over time.

A :class:`Recorder` with no path records nothing, so pipelines log unconditionally.
Open a recording with ``rerun FILE.rrd``.

Entity layout (world frame at the root): a camera is ``world/<camera>``, posed by a
``Transform3D`` (world from camera), with its ``Pinhole`` (intrinsics, resolution, OpenCV
axes) at ``world/<camera>/image``; images, masks and 2-D detections go under
``world/<camera>/image/`` so that the viewer projects them into the 3-D view and back, and
estimates in the camera frame under ``world/<camera>/``. Simulated runs log ground truth
under ``world/truth/`` beside estimates under ``world/estimate/`` (or the camera's).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from manipercept.core.camera import CameraIntrinsics
from manipercept.core.records import Detection, ObjectEstimate, OrientedBox, RGBDFrame

TRUTH_COLOR = (40, 200, 80)
"""Ground truth is drawn green; estimates keep rerun's colours."""


class Recorder:
    """Logs pipeline stages to a rerun .rrd file (rerun-sdk's RecordingStream.save).

    Args:
        path: .rrd file to write; None disables recording.
        application_id: name shown in the viewer.
    """

    def __init__(self, path: str | Path | None, application_id: str = "manipercept") -> None:
        self.path = Path(path) if path else None
        self.stream = None
        if self.path is not None:
            import rerun as rr

            self.rr = rr
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.stream = rr.RecordingStream(application_id)
            self.stream.save(str(self.path))

    @property
    def enabled(self) -> bool:
        return self.stream is not None

    def set_time(self, seconds: float, frame: int | None = None) -> None:
        if self.stream is None:
            return
        self.stream.set_time("sim_time", duration=float(seconds))
        if frame is not None:
            self.stream.set_time("frame", sequence=int(frame))

    def camera(self, entity: str, intrinsics: CameraIntrinsics, T_world_camera: np.ndarray | None) -> None:
        """The camera model: its pose at ``entity`` (when known) and its pinhole at ``entity/image``.

        Args:
            entity: the camera's entity under ``world/`` ("world/camera").
            intrinsics: K and the image size (distortion is not drawn).
            T_world_camera: (4, 4) camera pose in the world frame, or None (the camera stays at
                the world's origin).
        """
        if self.stream is None:
            return
        if T_world_camera is not None:
            self.stream.log(entity, self.rr.Transform3D(translation=T_world_camera[:3, 3],
                                                        mat3x3=T_world_camera[:3, :3]))
        self.stream.log(f"{entity}/image", self.rr.Pinhole(
            image_from_camera=intrinsics.K, resolution=[intrinsics.width, intrinsics.height],
            camera_xyz=self.rr.ViewCoordinates.RDF))

    def rgbd(self, entity: str, frame: RGBDFrame) -> None:
        """An RGB-D frame with its camera model: colour at ``entity/image/rgb``, depth at ``entity/image/depth``."""
        if self.stream is None:
            return
        self.camera(entity, frame.intrinsics, frame.T_world_camera)
        self.image(f"{entity}/image/rgb", frame.color)
        if frame.depth is not None:
            self.depth(f"{entity}/image/depth", frame.depth)

    # Recordings of whole episodes must stay small: colour as JPEG, depth as 16-bit
    # millimetres, labels as 8 bits when they fit (a raw 640x480 frame is 2.5 MB; this ~0.5).
    def image(self, entity: str, rgb: np.ndarray) -> None:
        if self.stream is not None:
            self.stream.log(entity, self.rr.Image(rgb).compress(jpeg_quality=85))

    def depth(self, entity: str, depth_m: np.ndarray) -> None:
        if self.stream is not None:
            millimetres = np.clip(np.nan_to_num(depth_m, nan=0.0) * 1000.0, 0, 65535).astype(np.uint16)
            self.stream.log(entity, self.rr.DepthImage(millimetres, meter=1000.0))

    def segmentation(self, entity: str, labels: np.ndarray) -> None:
        if self.stream is not None:
            labels = np.asarray(labels)
            image = labels.astype(np.uint8) if labels.max(initial=0) < 256 else labels.astype(np.uint16)
            self.stream.log(entity, self.rr.SegmentationImage(image))

    def detections(self, entity: str, detections: Sequence[Detection]) -> None:
        if self.stream is None:
            return
        boxes = np.array([d.box for d in detections]).reshape(-1, 4)
        labels = [f"{d.label} {d.score:.2f}" for d in detections]
        self.stream.log(entity, self.rr.Boxes2D(array=boxes, array_format=self.rr.Box2DFormat.XYXY, labels=labels))

    def points(self, entity: str, points: np.ndarray, colors=None, radius: float = 0.002,
               labels: Sequence[str] | None = None) -> None:
        """(N, 3) points in the entity's frame, optionally coloured and labelled."""
        if self.stream is not None:
            self.stream.log(entity, self.rr.Points3D(np.asarray(points, dtype=np.float32).reshape(-1, 3),
                                                     colors=colors, radii=radius, labels=labels))

    def boxes(self, entity: str, boxes: Sequence[OrientedBox], labels: Sequence[str], colors=None) -> None:
        """Oriented boxes in the entity's frame."""
        if self.stream is None or not boxes:
            return
        from scipy.spatial.transform import Rotation

        self.stream.log(entity, self.rr.Boxes3D(
            centers=[box.center for box in boxes], half_sizes=[box.extent / 2 for box in boxes],
            quaternions=[self.rr.Quaternion(xyzw=Rotation.from_matrix(box.R).as_quat()) for box in boxes],
            labels=labels, colors=colors))

    def estimates(self, entity: str, estimates: Sequence[ObjectEstimate]) -> None:
        """Centroids as points and oriented boxes, labelled by class and track."""
        if self.stream is None or not estimates:
            return
        names = [e.label if e.track_id is None else f"{e.label} #{e.track_id}" for e in estimates]
        self.points(f"{entity}/centroids", np.array([e.centroid for e in estimates]), radius=0.005, labels=names)
        boxed = [(e.label, e.obb) for e in estimates if e.obb is not None]
        self.boxes(f"{entity}/boxes", [obb for _, obb in boxed], [label for label, _ in boxed])

    def truth_points(self, entity: str, points_world: np.ndarray, labels: Sequence[str]) -> None:
        """Ground-truth centroids (world frame), drawn in :data:`TRUTH_COLOR` beside the estimates."""
        self.points(entity, points_world, colors=TRUTH_COLOR, radius=0.005, labels=labels)

    def close(self) -> None:
        if self.stream is not None:
            self.stream.flush()
            self.stream.disconnect()
            self.stream = None
