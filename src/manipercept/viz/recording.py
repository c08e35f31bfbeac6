"""rerun recordings: images, depth, masks, boxes, point clouds and estimates over time.

A :class:`Recorder` with no path records nothing, so pipelines log unconditionally.
Open a recording with ``rerun FILE.rrd``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from manipercept.core.records import Detection, ObjectEstimate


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

    def points(self, entity: str, points: np.ndarray, colors: np.ndarray | None = None, radius: float = 0.002) -> None:
        if self.stream is not None:
            self.stream.log(entity, self.rr.Points3D(np.asarray(points, dtype=np.float32), colors=colors, radii=radius))

    def estimates(self, entity: str, estimates: Sequence[ObjectEstimate]) -> None:
        """Centroids as points and oriented boxes, labelled by class and track."""
        if self.stream is None or not estimates:
            return
        names = [e.label if e.track_id is None else f"{e.label} #{e.track_id}" for e in estimates]
        centroids = self.rr.Points3D([e.centroid for e in estimates], labels=names, radii=0.005)
        self.stream.log(f"{entity}/centroids", centroids)
        boxed = [(e.label, e.obb) for e in estimates if e.obb is not None]
        if boxed:
            from scipy.spatial.transform import Rotation

            self.stream.log(f"{entity}/boxes", self.rr.Boxes3D(
                centers=[obb.center for _, obb in boxed],
                half_sizes=[obb.extent / 2 for _, obb in boxed],
                quaternions=[self.rr.Quaternion(xyzw=Rotation.from_matrix(obb.R).as_quat()) for _, obb in boxed],
                labels=[label for label, _ in boxed]))

    def close(self) -> None:
        if self.stream is not None:
            self.stream.flush()
            self.stream.disconnect()
            self.stream = None
