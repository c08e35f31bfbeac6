"""Kitchen fronts (seed 002): an RGB-D frame + front and handle detections -> the environment model.

Per front detection: its points (mask or box), a RANSAC plane with a PCA normal, the front's
rectangle from its mask outline on that plane; a drawer's translation axis along the normal, a
door's hinge edge and 3-D axis (``kinematics/articulation.py``: handle distance, bar
orientation, shape and the surround's gap), its handle's 3-D position and a grasp pose. The
scene cloud carries the fronts coloured by class and the handles, as the paper's environment
model does. See docs/kitchen-fronts.md.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Annotated

import cv2
import numpy as np

from manipercept.core.camera import depth_to_point_map
from manipercept.core.config import Range
from manipercept.core.planes import plane_tolerance
from manipercept.core.records import Detection, EnvironmentModel, FrontEstimate, JointHypothesis, RGBDFrame
from manipercept.core.timing import StageTimer
from manipercept.estimate.front_plane import (
    FrontPlane,
    FrontPlaneConfig,
    FrontRectangle,
    HandleConfig,
    HandleEstimate,
    estimate_grip,
    estimate_handle,
    fit_front_plane,
    front_outline_pixels,
    front_rectangle,
)
from manipercept.kinematics.articulation import (
    HingeConfig,
    JointEstimate,
    edge_at_border,
    grasp_pose,
    kind_from_cues,
    other_hinge,
    prismatic_joint,
    revolute_joint,
    surround_steps,
)
from manipercept.segment.detection_points import ObjectPointsConfig, SkipReason, box_pixels, object_points
from manipercept.segment.fronts import (
    FRONT_KINDS,
    HANDLE_LABEL,
    assign_handles,
    box_overlap,
    dark_blobs,
    front_extent,
    front_points,
    handle_blob,
    proud_blobs,
    recover_front_mask,
)

KIND_LABELS = {kind: label for label, kind in FRONT_KINDS.items()}
"""Joint kind -> its front label."""

PARALLEL_COS = float(np.cos(np.radians(10.0)))
"""A front recovered around a handle seen in depth alone lies within 10 deg of a detected
front's plane; planes this parallel and within 1 cm are one."""

RECOVERED_SIZE_M = (0.08, 1.3)
"""A recovered front's sides lie in this range (metres), else it is no front (a wall, a
false handle detection)."""

CLASS_COLORS = {"prismatic": (40, 90, 230), "revolute": (40, 200, 70), "handle": (230, 40, 40)}
"""RGB of the scene cloud's front points by joint kind, and of handle points."""


@dataclass(frozen=True)
class KitchenFrontsConfig:
    """Attributes:
    seed: seeds the RANSAC draws (each frame from the same seed: reruns agree).
    front_points: how a front's points are taken from its detection (mask edges eroded).
    handle_points: the same for a handle (a thin bar: less erosion).
    plane: the front's RANSAC plane, normal refinement and rectangle.
    handle: the handle's position from its points.
    hinge: a door's hinge edge, axis and the limits guesses.
    min_handle_overlap: a handle belongs to the front holding this share of its box.
    handle_from_depth: a front no handle detection belongs to takes, as its handle, the largest
        handle-sized blob (1.5-35 cm long, at most 6 cm wide, fragments closed by 1 px) of its
        box's pixels standing ``handle_protrusion_m`` out of its plane inside its rectangle (a
        bar or knob the detector missed; ``FrontEstimate.handle_cue`` "depth").
    handle_protrusion_m: (min, max) height of those pixels in front of the plane, metres.
    handle_margin_m: the blob must lie this far inside the front's rectangle (the floor, a counter
        top's overhang or a neighbour stand proud along its edges).
    handle_min_pixels: a smaller blob is noise, not a handle.
    handle_from_grip: without such a blob, the same search on the pixels of a grip: behind the
        plane by more than the RANSAC tolerance (``plane.distance_at_1m_m``, depth-scaled) and
        at most ``grip_depth_m`` (a groove's step into the face), or darker than
        ``grip_dark_ratio`` of the front's median luma (a groove's shadow, a black slot, a dark
        bar whose depth dropped out); its rays meet the plane where the fingers go
        (``estimate/front_plane.estimate_grip``; ``handle_cue`` "grip").
    grip_depth_m: deepest step into the face a grip's pixels may show, metres.
    grip_dark_ratio: a grip's pixels are at most this share of the front's median luma.
    recover_fronts: a handle detection no front holds gets its front recovered from depth
        (``segment/fronts.recover_front_mask``), its kind from ``kinematics/articulation.kind_from_cues``
        (``FrontEstimate.source`` "recovered").
    recover_from_depth_handles: with ``recover_fronts``, so does a handle-like blob standing
        ``handle_protrusion_m`` out of a detected front's plane outside every detection
        (``segment/fronts.proud_blobs``: the front and its handle both missed) and, with
        ``handle_from_grip``, a dark slot on that plane (``segment/fronts.dark_blobs``: a front
        missed with its recessed grip); kept only when the recovered front is within 10 deg of
        that plane and its handle is found by the cue that seeded it (``FrontEstimate.detection`` -1).
    relabel_by_cues: where a front detection's class contradicts a strong cue (a vertical bar:
        a door; a horizontal bar centred on a low wide front: a drawer), the cue's kind is taken
        and ``FrontEstimate.label_conflict`` set; a "handle" detection of a front's size
        (:data:`FRONT_SIZED_HANDLE_M`) is a front, its kind from the cues, its label set to it,
        kept only with a handle of its own (a detector's false positive has none).
    cloud_stride_px: the scene cloud keeps every this-many-th pixel in each direction.
    """

    seed: Annotated[int, Range(0, 2**31 - 1)] = 0
    front_points: ObjectPointsConfig = field(default_factory=ObjectPointsConfig)
    handle_points: ObjectPointsConfig = field(default_factory=lambda: ObjectPointsConfig(mask_erosion_px=1,
                                                                                         min_points=4))
    plane: FrontPlaneConfig = field(default_factory=FrontPlaneConfig)
    handle: HandleConfig = field(default_factory=HandleConfig)
    hinge: HingeConfig = field(default_factory=HingeConfig)
    min_handle_overlap: Annotated[float, Range(0.0, 1.0)] = 0.5
    handle_from_depth: bool = True
    handle_protrusion_m: Annotated[tuple[float, float], Range(0.0, 0.5)] = (0.012, 0.08)
    handle_margin_m: Annotated[float, Range(0.0, 0.2)] = 0.03
    handle_min_pixels: Annotated[int, Range(1, 10_000)] = 8
    handle_from_grip: bool = True
    grip_depth_m: Annotated[float, Range(0.0, 0.2)] = 0.05
    grip_dark_ratio: Annotated[float, Range(0.0, 1.0)] = 0.5
    recover_fronts: bool = True
    recover_from_depth_handles: bool = True
    relabel_by_cues: bool = True
    cloud_stride_px: Annotated[int, Range(1, 64)] = 4


HANDLE_PEAK_M = 0.03
"""A handle seen in depth stands this far out of its front (3/4 of its pixels at least as far as
the depth noise reaches, up to this): bars 3.1-4.5 cm, knobs 2.5-3.5 cm in these kitchens."""

FRONT_SIZED_HANDLE_M = 0.08
"""A "handle" detection whose box's shorter side spans more than this (metres at its median
depth) is a front (bars are up to 2 cm thick, knobs 3.6 cm, grips 2.4 cm)."""


def _front_sized_handles(point_map: np.ndarray, detections: list[Detection], fx: float) -> set[int]:
    """Indices of the "handle" detections with a front's size (:data:`FRONT_SIZED_HANDLE_M`)."""
    found = set()
    for index, detection in enumerate(detections):
        if detection.label != HANDLE_LABEL:
            continue
        pixels = box_pixels(detection.box, *point_map.shape[:2])
        if isinstance(pixels, SkipReason):
            continue
        c0, r0, c1, r1 = pixels
        depth = point_map[r0:r1:4, c0:c1:4, 2]  # a median needs no more
        if np.isfinite(depth).any() and min(c1 - c0, r1 - r0) * float(np.nanmedian(depth)) / fx > FRONT_SIZED_HANDLE_M:
            found.add(index)
    return found


def _to_world(T: np.ndarray, point: np.ndarray) -> np.ndarray:
    return T[:3, :3] @ point + T[:3, 3]


class KitchenFrontsPipeline:
    """RGB-D frame + detections -> :class:`EnvironmentModel`; one instance serves many frames.

    ``timer`` collects the per-object stages "front_plane", "front_axis", "front_handle"
    and "front_total" (milliseconds) over every frame run.
    """

    def __init__(self, config: KitchenFrontsConfig = KitchenFrontsConfig(), timer: StageTimer | None = None):
        self.config = config
        self.timer = timer or StageTimer()
        if config.plane.ransac == "open3d":
            import open3d  # noqa: F401  # loaded here, not inside the first front's timing

    def run(self, frame: RGBDFrame, detections: list[Detection]) -> EnvironmentModel:
        """The environment model of one frame: a :class:`FrontEstimate` per front detection, in order."""
        cfg = self.config
        rng = np.random.default_rng(cfg.seed)
        point_map = depth_to_point_map(frame.depth_image(), frame.intrinsics)
        T = np.eye(4) if frame.T_world_camera is None else np.asarray(frame.T_world_camera, dtype=np.float64)
        up_camera = T[:3, :3].T @ [0.0, 0.0, 1.0] if frame.T_world_camera is not None else np.array([0.0, -1.0, 0.0])
        # A "handle" as large as a front is a front whose label the detector confused.
        relabelled = _front_sized_handles(point_map, detections, frame.intrinsics.fx) if cfg.relabel_by_cues else set()
        work = [dataclasses.replace(d, label="front_rotational") if i in relabelled else d
                for i, d in enumerate(detections)]
        handles = assign_handles(work, cfg.min_handle_overlap)
        fronts = [self._front(frame, point_map, work, work[index], index, handles[index], up_camera, T, rng,
                              relabelled=index in relabelled) for index in sorted(handles)]
        # A relabelled "handle" without a handle of its own is a false positive, not a front.
        fronts = [f for f in fronts if not (f.detection in relabelled and f.handle_position is None)]
        if cfg.recover_fronts:
            fronts += self._recovered(frame, point_map, work, handles, fronts, up_camera, T, rng)
        points, colors = self._scene_cloud(frame, point_map, detections, fronts, T)
        return EnvironmentModel(frame.name, fronts, points, colors, "camera" if frame.T_world_camera is None
                                else "world")

    def _recovered(self, frame: RGBDFrame, point_map: np.ndarray, detections: list[Detection],
                   handles: dict[int, list[int]], fronts: list[FrontEstimate], up_camera: np.ndarray, T: np.ndarray,
                   rng: np.random.Generator) -> list[FrontEstimate]:
        """Fronts recovered from depth (``recover_fronts``) around the handle detections no front
        holds and, with ``recover_from_depth_handles``, around handles standing out of a detected
        front's plane outside every detection (front and handle both missed)."""
        cfg = self.config
        owned = {h for indices in handles.values() for h in indices}
        # (handle detection or -1, handle box, the plane the front lies near or None, the cue
        # that saw the handle: "detection", "depth" or "grip")
        seeds: list[tuple[int, np.ndarray, np.ndarray | None, str]] = [
            (i, d.box, None, "detection") for i, d in enumerate(detections)
            if d.label == HANDLE_LABEL and i not in owned]
        height, width = point_map.shape[:2]
        taken = np.zeros((height, width), bool)
        for index in handles:
            mask = detections[index].mask
            if mask is not None and mask.shape == taken.shape:
                taken |= mask
            else:
                x0, y0, x1, y1 = np.rint(detections[index].box).astype(int)
                taken[max(y0, 0):y1, max(x0, 0):x1] = True
        planes = self._planes(fronts, T) if cfg.recover_from_depth_handles else []
        for plane_point, plane_normal in planes:
            found = [(box, "depth") for box in proud_blobs(point_map, plane_point, plane_normal,
                                                           cfg.handle_protrusion_m, taken, frame.intrinsics.fx,
                                                           cfg.handle_min_pixels)]
            if cfg.handle_from_grip:
                found += [(box, "grip") for box in dark_blobs(frame.color, point_map, plane_point, plane_normal, taken,
                                                              frame.intrinsics, cfg.grip_dark_ratio,
                                                              cfg.handle_min_pixels)]
            # Not a detected front's own handle, nor a detected handle.
            hint = np.append(plane_normal, -plane_normal @ plane_point)
            seeds += [(-1, box, hint, cue) for box, cue in found
                      if all(box_overlap(box, d.box) < 0.5 for d in detections) and not any(
                          np.allclose(box, other) for _, other, _, _ in seeds)]
        recovered = []
        for index, box, plane_hint, cue in seeds:
            mask = recover_front_mask(point_map, box, taken, frame.intrinsics.K, up_camera, rng,
                                      plane_hint=plane_hint)
            if mask is None:
                continue
            x, y, w, h = cv2.boundingRect(mask.view(np.uint8))
            score = detections[index].score if index >= 0 else 0.0
            front = Detection(np.array([x, y, x + w, y + h], float), "front_rotational", score, mask)
            estimate = self._front(frame, point_map, detections, front, index, [index] if index >= 0 else [],
                                   up_camera, T, rng, recovered=True, grip_cue=cue != "depth")
            if estimate.size is None or not all(RECOVERED_SIZE_M[0] <= side <= RECOVERED_SIZE_M[1]
                                                for side in estimate.size):
                continue
            if index < 0 and (estimate.handle_cue != cue or estimate.plane_normal is None or max(
                    abs(float(estimate.plane_normal @ (T[:3, :3] @ normal))) for _, normal in planes) < PARALLEL_COS):
                continue  # a seed without a detection: a front flush with a detected one, its handle seen alike
            recovered.append(estimate)
            taken |= mask
        return recovered

    @staticmethod
    def _planes(fronts: list[FrontEstimate], T: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """The distinct planes (camera frame: point, unit normal) of the estimated fronts with a
        handle (a row of flush fronts shares one; a detector's false positive on a wall has no
        handle, and clutter before the wall is no front's handle)."""
        planes: list[tuple[np.ndarray, np.ndarray]] = []
        for front in fronts:
            if front.plane_point is None or front.plane_normal is None or front.handle_position is None:
                continue
            point, normal = T[:3, :3].T @ (front.plane_point - T[:3, 3]), T[:3, :3].T @ front.plane_normal
            if not any(normal @ other > PARALLEL_COS and abs((point - at) @ other) < 0.01 for at, other in planes):
                planes.append((point, normal))
        return planes

    def _timed(self, name: str, timings: dict[str, float], start_ns: int) -> int:
        now = time.perf_counter_ns()
        timings[name] = (now - start_ns) / 1e6
        self.timer.add(f"front_{name}", timings[name])
        return now

    def _front(self, frame: RGBDFrame, point_map: np.ndarray, detections: list[Detection], detection: Detection,
               index: int, handle_indices: list[int], up_camera: np.ndarray, T: np.ndarray,
               rng: np.random.Generator, recovered: bool = False, relabelled: bool = False,
               grip_cue: bool = True) -> FrontEstimate:
        """One front's estimate; ``recovered``: ``detection`` is a mask recovered around the
        handle detection ``index``; ``relabelled``: a front-sized "handle" detection. Either
        label is provisional: the cues give the kind."""
        cfg = self.config
        kind = FRONT_KINDS[detection.label]
        timings: dict[str, float] = {}
        start = clock = time.perf_counter_ns()
        points, reason = front_points(point_map, detection, cfg.front_points, cfg.plane.refine_points)
        if reason is not None:
            return FrontEstimate(index, detection.label, kind, skip_reason=str(reason))
        plane = fit_front_plane(points, cfg.plane, rng)
        if plane is None:
            return FrontEstimate(index, detection.label, kind, skip_reason="no plane")
        outline = front_outline_pixels(point_map, detection.mask, detection.box, plane, cfg.plane)
        rectangle = front_rectangle(plane, outline, frame.intrinsics, up_camera, cfg.plane.outline_quantile)
        if rectangle is None:
            return FrontEstimate(index, detection.label, kind, skip_reason="no outline")
        clock = self._timed("plane", timings, clock)
        handle: HandleEstimate | None = None
        handle_cue: str | None = None
        if handle_indices:
            handle_detection = detections[handle_indices[0]]
            handle_points, _ = object_points(point_map, handle_detection, cfg.handle_points)
            handle = estimate_handle(handle_points, handle_detection.box, plane, rectangle, frame.intrinsics,
                                     cfg.handle)
            handle_cue = "detection"
        elif found := self._handle_from_cues(frame, point_map, front_extent(detection), plane, rectangle,
                                             grip_cue=grip_cue and not relabelled):
            handle, handle_cue = found
        clock = self._timed("handle", timings, clock)
        label, conflict = detection.label, False
        cue_kind, strong = kind_from_cues(rectangle, handle, cfg.hinge)
        if recovered or relabelled:
            kind, label, conflict = cue_kind, KIND_LABELS[cue_kind], relabelled
        elif cfg.relabel_by_cues and strong and cue_kind != kind:
            kind, conflict = cue_kind, True
        joint: JointEstimate
        if kind == "prismatic":
            joint = prismatic_joint(plane, rectangle, cfg.hinge)
            # The door reading without the gap cue: a drawer's time stays a drawer's (0.2 ms less).
            others = [revolute_joint(plane, rectangle, handle, {}, cfg.hinge)]
        else:
            steps = surround_steps(point_map, frame.intrinsics, plane, rectangle, cfg.hinge.gap_band_m,
                                   cfg.hinge.gap_agree_m)
            joint = revolute_joint(plane, rectangle, handle, steps, cfg.hinge)
            others = [other_hinge(joint, plane, rectangle, cfg.hinge), prismatic_joint(plane, rectangle, cfg.hinge)]
        clock = self._timed("axis", timings, clock)
        grasp = None if handle is None else T @ grasp_pose(handle, plane.normal)
        skip: str | None = None if handle is not None else "no handle"
        hinge_visible = joint.hinge_side is None or not edge_at_border(rectangle, joint.hinge_side, frame.intrinsics)
        if not hinge_visible:
            skip = "hinge edge at the image border"
        self._timed("total", timings, start)
        R = T[:3, :3]
        alternatives = tuple(JointHypothesis(other.kind, _to_world(T, other.axis_point), R @ other.axis_direction,
                                             other.hinge_side) for other in others)
        return FrontEstimate(
            index, label, kind,
            plane_point=_to_world(T, rectangle.center), plane_normal=R @ plane.normal,
            size=(rectangle.width, rectangle.height),
            axis_point=_to_world(T, joint.axis_point), axis_direction=R @ joint.axis_direction,
            hinge_side=joint.hinge_side, limits_guess=joint.limits,
            handle_position=None if handle is None else _to_world(T, handle.position),
            handle_direction=None if handle is None else R @ handle.direction,
            handle_detection=handle_indices[0] if handle_indices else None, grasp_pose=grasp,
            skip_reason=skip, timings_ms=timings, source="recovered" if recovered else "detected",
            label_conflict=conflict, alternatives=alternatives, handle_cue=handle_cue, hinge_visible=hinge_visible)

    def _handle_from_cues(self, frame: RGBDFrame, point_map: np.ndarray, box: np.ndarray, plane: FrontPlane,
                          rectangle: FrontRectangle, grip_cue: bool) -> tuple[HandleEstimate, str] | None:
        """(handle, cue) of a front no handle detection belongs to, or None: the largest
        handle-sized blob (``segment/fronts.handle_blob``) of its box's pixels inside its
        rectangle that stand out of its plane (``handle_from_depth``: a bar or knob, cue
        "depth"), else of those that are a grip (``handle_from_grip``, cue "grip"): behind the
        plane (a groove's step into the face) or dark against the front (a groove's shadow,
        an unlit slot; a dark bar whose depth was lost). ``grip_cue`` False: the depth alone (a
        front whose handle must prove it: a depth-seeded recovery, a relabelled "handle")."""
        cfg = self.config
        pixels = box_pixels(box, *point_map.shape[:2])
        if isinstance(pixels, SkipReason):
            return None
        c0, r0, c1, r1 = pixels
        shape = (r1 - r0, c1 - c0)
        region = point_map[r0:r1, c0:c1].reshape(-1, 3)
        half_w, half_h = rectangle.width / 2 - cfg.handle_margin_m, rectangle.height / 2 - cfg.handle_margin_m
        if half_w <= 0 or half_h <= 0:
            return None
        with np.errstate(invalid="ignore"):  # NaN pixels (no depth) compare False
            height = (region - plane.point.astype(np.float32)) @ plane.normal.astype(np.float32)
        metres_per_px = float(rectangle.center[2]) / frame.intrinsics.fx
        # The depth noise's reach, the RANSAC tolerance (6 mm at 1 m, depth-scaled: 24 mm at 2 m,
        # where the 1/8 px disparity steps alone are 13 mm and a whole patch of the face may
        # read one step proud).
        noise = plane_tolerance(float(rectangle.center[2]), cfg.plane.distance_at_1m_m)
        if cfg.handle_from_depth:
            low, high = cfg.handle_protrusion_m
            with np.errstate(invalid="ignore"):
                band = np.flatnonzero((height >= low) & (height <= high))
            # Inside by the points themselves: a bar stands out, its pixels' rays meet the plane
            # beside it (2.5 cm for 3.5 cm proud seen at 35 deg).
            flat = np.abs(rectangle.coordinates(region[band]))
            proud = np.zeros(len(region), bool)
            proud[band[(flat[:, 0] <= half_w) & (flat[:, 1] <= half_h)]] = True
            # A bar's outer surface stands 3 cm or more out; farther than 2 m the noise reaches as
            # far, and only a blob's shape tells (the peak capped there).
            peak = min(max(2.0 * low, 0.75 * noise), HANDLE_PEAK_M)

            def stands_out(blob: np.ndarray) -> bool:  # a bar's outer surface, not a patch one step proud
                return float(np.quantile(height[blob.reshape(-1) & proud], 0.75)) >= peak

            blob = handle_blob(proud.reshape(shape), metres_per_px, cfg.handle_min_pixels, accept=stands_out)
            if blob is not None:
                chosen = blob.reshape(-1) & proud
                rows, cols = np.nonzero(blob)
                blob_box = np.array([c0 + cols.min(), r0 + rows.min(), c0 + cols.max() + 1, r0 + rows.max() + 1], float)
                return estimate_handle(region[chosen], blob_box, plane, rectangle, frame.intrinsics,
                                       cfg.handle), "depth"
        if not (cfg.handle_from_grip and grip_cue):
            return None
        # A grip lies on (or in) the face, and its dark pixels may have no depth: inside by the
        # rectangle's corners less the margin, projected, as a filled polygon.
        corners = rectangle.center + np.outer([-1, 1, 1, -1], half_w * rectangle.right) + np.outer(
            [-1, -1, 1, 1], half_h * rectangle.up)
        inside_image = np.zeros(shape, np.uint8)
        cv2.fillConvexPoly(inside_image, np.rint(frame.intrinsics.project(corners) - [c0, r0]).astype(np.int32), 1)
        inside = inside_image.reshape(-1).view(bool)
        if not inside.any():
            return None
        luma = cv2.cvtColor(np.ascontiguousarray(frame.color[r0:r1, c0:c1]), cv2.COLOR_RGB2GRAY).reshape(-1)
        face = float(np.median(luma[inside]))
        with np.errstate(invalid="ignore"):
            behind = (-height >= max(noise, cfg.handle.min_protrusion_m)) & (-height <= cfg.grip_depth_m)
        grip = inside & (behind | (luma <= cfg.grip_dark_ratio * face))
        blob = handle_blob(grip.reshape(shape), metres_per_px, cfg.handle_min_pixels)
        if blob is None:
            return None
        rows, cols = np.nonzero(blob & grip.reshape(shape))
        handle = estimate_grip(np.column_stack([c0 + cols, r0 + rows]), plane, rectangle, frame.intrinsics, cfg.handle)
        return None if handle is None else (handle, "grip")

    def _scene_cloud(self, frame: RGBDFrame, point_map: np.ndarray, detections: list[Detection],
                     fronts: list[FrontEstimate], T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every ``cloud_stride_px``-th point, fronts in their class colour and handles in theirs."""
        step = self.config.cloud_stride_px
        colors = frame.color[::step, ::step].copy()
        for front in fronts:
            mask = detections[front.detection].mask if front.detection >= 0 else None
            if mask is not None and front.axis_point is not None:
                colors[mask[::step, ::step]] = CLASS_COLORS[front.kind]
            handle_mask = None if front.handle_detection is None else detections[front.handle_detection].mask
            if handle_mask is not None:
                colors[handle_mask[::step, ::step]] = CLASS_COLORS["handle"]
        points, colors = point_map[::step, ::step].reshape(-1, 3), colors.reshape(-1, 3)
        valid = np.isfinite(points[:, 2])
        points = (points[valid].astype(np.float64) @ T[:3, :3].T + T[:3, 3]).astype(np.float32)
        return points, colors[valid]
