"""tabletop: objects on a table, oracle detections, centroids by point mean and minimal OBB.

Errors are per axis in the camera frame (x right, y down, z forward), as seed 000's tables
give them, and in 3-D; both centroid methods run on the same frames and detections. The
primary method also runs on the same detections with their masks stripped (boxes only, as a
box detector gives them): ``box_only_*`` metrics (see ``docs/tabletop.md``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from manipercept.core.se3 import apply, invert
from manipercept.core.stats import summary
from manipercept.core.timing import StageTimer
from manipercept.detect.base import Detector
from manipercept.detect.geometric import GeometricConfig, GeometricDetector
from manipercept.detect.learned import LearnedDetector
from manipercept.detect.oracle import OracleConfig, OracleDetector, fixed_truth
from manipercept.estimate.centroid import CENTROID_METHODS
from manipercept.eval.matching import match_detections
from manipercept.eval.metrics import per_axis_error
from manipercept.eval.report import Headline, Report, Target
from manipercept.experiments.base import Experiment
from manipercept.pipelines.tabletop import TabletopPipeline, TabletopPipelineConfig
from manipercept.sim.noise import DepthNoiseConfig, ImageNoiseConfig
from manipercept.sim.scenarios.tabletop import TabletopSceneConfig, simulate_views
from manipercept.viz.recording import Recorder

RECALL_RADIUS_M = 0.05
"""An estimate within this 3-D distance of its object's true centroid counts as recalled."""

WARMUP_FRAMES = 1
"""Frames of each method left out of the report's runtime table and plot: the first also compiles numba's kernels."""

GEOMETRIC_MATCH_IOU = 0.5
"""A geometric detection finds an object when its box overlaps the object's true box by this IoU."""


@dataclass(frozen=True)
class TabletopConfig:
    """Attributes:
    scene: the table, objects and views.
    depth_noise / image_noise: the RGB-D camera's noise.
    detector: where the boxes and masks come from: "oracle" (the truth, with the errors of
        ``oracle``), "geometric" (``detect/geometric.py`` on the depth image, with ``geometric``)
        or "learned" (the built-in model of ``detect/learned.py`` on the colour image).
    oracle: the oracle's errors.
    geometric: the geometric detector's settings.
    pipeline: segmentation and centroid.
    """

    scene: TabletopSceneConfig = field(default_factory=TabletopSceneConfig)
    depth_noise: DepthNoiseConfig = field(default_factory=DepthNoiseConfig)
    image_noise: ImageNoiseConfig = field(default_factory=ImageNoiseConfig)
    detector: Literal["oracle", "geometric", "learned"] = "oracle"
    oracle: OracleConfig = field(default_factory=OracleConfig)
    geometric: GeometricConfig = field(default_factory=GeometricConfig)
    pipeline: TabletopPipelineConfig = field(default_factory=TabletopPipelineConfig)


class TabletopExperiment(Experiment):
    """tabletop: centroids of primitives on a table from rendered RGB-D views, each centroid method on the same frames.
    """

    name = "tabletop"
    summary = "centroids of primitives on a table from one RGB-D camera"

    def default_config(self) -> TabletopConfig:
        """The scenario's default configuration (every field documented on its dataclass)."""
        return TabletopConfig()

    def run_episode(self, config: TabletopConfig, seed: int, recorder: Recorder, progress) -> dict:
        """One simulated episode of seed ``seed`` through the pipeline; its record is a line of ``episodes.jsonl``."""
        pipelines = {method: TabletopPipeline(dataclasses.replace(config.pipeline, centroid_method=method))
                     for method in CENTROID_METHODS}
        rows, timer = [], StageTimer()
        counts = dict.fromkeys(("visible", "detections", "found", "false_positives", "label_errors", "skipped",
                                "box_only_skipped"), 0)
        box_only_rows: list[dict] = []
        mask_ious: list[tuple[float, float]] = []  # against the object's pixels, and those with depth
        detector: Detector | None = (GeometricDetector(config.geometric) if config.detector == "geometric"
                                     else LearnedDetector() if config.detector == "learned" else None)
        detector_rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(2)[1])
        for view, world, frame, capture, labels in simulate_views(config.scene, config.depth_noise,
                                                                  config.image_noise, seed):
            mask = capture.instance_mask
            assert mask is not None and frame.T_world_camera is not None  # simulated views have both
            if detector is None:
                # One detector rng across the views: the oracle's draws follow the views' order.
                detections = OracleDetector(fixed_truth(mask, labels), detector_rng, config.oracle).detect(frame)
                matched = match_detections(detections, mask, labels)
            else:
                with timer.stage("detector"):
                    detections = detector.detect(frame)
                matched = match_detections(detections, mask, labels, min_iou=GEOMETRIC_MATCH_IOU)
                has_depth = frame.depth_image() > 0  # False for NaN too
                mask_ious += [(_mask_iou(d.mask, mask == body), _mask_iou(d.mask, (mask == body) & has_depth))
                              for d, body in zip(detections, matched) if body is not None and d.mask is not None]
            T_camera_world = invert(frame.T_world_camera)
            visible = {b for b in labels
                       if np.count_nonzero(mask == b) >= config.oracle.min_visible_pixels}
            counts["visible"] += len(visible)
            counts["detections"] += len(detections)
            counts["found"] += len({m for m in matched if m is not None} & visible)
            counts["false_positives"] += sum(m is None for m in matched)
            if config.detector != "geometric":  # the geometric detector's label is "object", never a class
                counts["label_errors"] += sum(m is not None and d.label != labels[m]
                                              for d, m in zip(detections, matched))
            for method, pipeline in pipelines.items():
                with timer.stage(method):
                    result = pipeline.process(frame, detections)
                if method == config.pipeline.centroid_method:
                    counts["skipped"] += len(result.skipped)
                    self._record(recorder, world.time + view, frame, capture, detections, result, world, labels)
                rows += _rows(result, matched, visible, world, T_camera_world, view, method)
            # The same detections without their masks: the boxes (and their jitter) are the same.
            boxes_only = [dataclasses.replace(detection, mask=None) for detection in detections]
            with timer.stage("box_only"):
                result = pipelines[config.pipeline.centroid_method].process(frame, boxes_only)
            counts["box_only_skipped"] += len(result.skipped)
            box_only_rows += _rows(result, matched, visible, world, T_camera_world, view,
                                   config.pipeline.centroid_method)
            progress(f"view {view + 1}/{config.scene.views}, {len(detections)} detections")
        frame_ms = {method: timer.samples_ms[method] for method in [*pipelines, "box_only"]}
        return {"rows": rows, "box_only_rows": box_only_rows, "frame_ms": frame_ms, "counts": counts,
                "frames": config.scene.views, "primary_method": config.pipeline.centroid_method,
                "detector": config.detector, "detector_ms": timer.samples_ms.get("detector", []),
                "mask_ious": mask_ious}

    @staticmethod
    def _record(recorder: Recorder, t: float, frame, capture, detections, result, world, labels) -> None:
        """The view with its camera model; estimates in the camera frame, the true centroids in the world's."""
        if not recorder.enabled:
            return
        recorder.set_time(t, frame=int(frame.name))
        recorder.rgbd("world/camera", frame)
        recorder.segmentation("world/camera/image/instances", capture.instance_mask + 1)
        recorder.detections("world/camera/image/detections", detections)
        recorder.estimates("world/camera/estimate", result.estimates)
        recorder.truth_points("world/truth/centroids", np.array([world.centroid_world(b) for b in labels]),
                              [labels[b] for b in labels])

    def metrics(self, episodes: list[dict]) -> dict[str, float]:
        """The flat metrics of finished episodes (``metrics.json``), with the papers' definitions."""
        primary = episodes[0]["primary_method"]
        metrics: dict[str, float] = {"frames": sum(e["frames"] for e in episodes)}
        for method in CENTROID_METHODS:
            errors = _errors(episodes, method)
            stats = per_axis_error(errors[0], errors[1]) if len(errors[0]) else None
            for key in ("mean", "median", "max"):
                value = stats["3d"][key] * 1000 if stats else float("nan")
                metrics[f"centroid_error_3d_mm_{key}_{method}"] = value
                if method == primary:
                    metrics[f"centroid_error_3d_mm_{key}"] = value
        times = np.concatenate([e["frame_ms"][primary] for e in episodes])
        metrics["frame_time_ms_median"] = float(np.median(times))
        metrics["frame_time_ms_p95"] = float(np.percentile(times, 95))
        counts = {key: sum(e["counts"][key] for e in episodes) for key in episodes[0]["counts"]}
        metrics["estimates"] = len(_errors(episodes, primary)[0])
        metrics["detection_recall"] = counts["found"] / max(counts["visible"], 1)
        metrics["false_positives_per_frame"] = counts["false_positives"] / max(metrics["frames"], 1)
        metrics["label_error_rate"] = counts["label_errors"] / max(counts["detections"], 1)
        if episodes[0].get("detector") in ("geometric", "learned"):
            if episodes[0]["detector"] == "geometric":
                metrics["label_error_rate"] = float("nan")  # class-agnostic: every label is "object"
            metrics["detection_precision"] = 1 - counts["false_positives"] / max(counts["detections"], 1)
            ious = np.array([iou for e in episodes for iou in e["mask_ious"]]).reshape(-1, 2)
            metrics["detection_mask_iou_mean"] = float(np.mean(ious[:, 0])) if len(ious) else float("nan")
            metrics["detection_mask_iou_median"] = float(np.median(ious[:, 0])) if len(ious) else float("nan")
            # The sensor gives no depth on some of an object's pixels (edges, dropouts): no
            # depth-only detector can claim those.
            metrics["detection_mask_iou_with_depth_mean"] = float(np.mean(ious[:, 1])) if len(ious) else float("nan")
            metrics["detector_time_ms_median"] = float(np.median([ms for e in episodes for ms in e["detector_ms"]]))
        metrics["skipped_detections"] = counts["skipped"]
        # Recall of estimates: of the visible objects the detector found, the share whose
        # estimate lies within RECALL_RADIUS_M of the true centroid (detector misses excluded:
        # detection_recall counts those).
        for prefix, key in (("mask_", "rows"), ("box_only_", "box_only_rows")):
            rows = [r for e in episodes for r in e.get(key, []) if r["method"] == primary]
            errors_mm = np.array([np.linalg.norm(np.subtract(r["estimate"], r["truth"])) * 1e3 for r in rows])
            recalled = sum(bool(r.get("visible", True)) and e <= RECALL_RADIUS_M * 1e3 for r, e in zip(rows, errors_mm))
            metrics[f"{prefix}recall"] = recalled / max(counts["found"], 1)
            if prefix == "box_only_":
                metrics["box_only_estimates"] = len(rows)
                metrics["box_only_skipped_detections"] = counts.get("box_only_skipped", 0)
                for stat in ("mean", "median", "max"):
                    value = float(getattr(np, stat)(errors_mm)) if len(errors_mm) else float("nan")
                    metrics[f"box_only_centroid_error_3d_mm_{stat}"] = value
        box_times = [ms for e in episodes for ms in e["frame_ms"].get("box_only", [])]
        metrics["box_only_frame_time_ms_median"] = float(np.median(box_times)) if box_times else float("nan")
        return metrics

    def headline(self, metrics: dict[str, float]) -> list[Headline]:
        """(metric key, target and paper figure) rows of the printed results table."""
        kind = _detector_kind(metrics)
        geometric = kind != "oracle"  # a real detector: issue 15's figures and targets
        detector = f"{kind} detector, box IoU >= {GEOMETRIC_MATCH_IOU}" if geometric else "oracle detector"
        return [("centroid_error_3d_mm_mean", None, "mean 3-D error, primary method (camera frame)"),
                ("centroid_error_3d_mm_max", None, "worst 3-D error"),
                ("centroid_error_3d_mm_mean_mean", None, "point mean (surface-biased)"),
                ("centroid_error_3d_mm_mean_obb", None, "minimal-OBB center (seed 000's method)"),
                ("detection_recall", Target(">=", 0.95) if geometric else None,
                 detector if geometric else "oracle detector with misses"),
                ("mask_recall", None, f"found objects estimated within {RECALL_RADIUS_M * 1e3:.0f} mm, masks"),
                ("box_only_recall", Target(">=", 0.97), "... boxes only"),
                ("box_only_centroid_error_3d_mm_median", Target("<=", 15, "mm"), "median 3-D error, boxes only"),
                ("false_positives_per_frame", None, f"{detector} false positives"),
                *([("detection_precision", Target(">=", 0.95), detector),
                   ("detection_mask_iou_mean", None, f"{kind} masks against the true visible pixels"),
                   ("detection_mask_iou_with_depth_mean", None, "... those with a depth reading"),
                   ("detector_time_ms_median", Target("<=", 15 if kind == "geometric" else 30, "ms"),
                    f"{kind} detector per frame")]
                  if geometric else []),
                ("frames", None, ""), ("estimates", None, ""),
                ("frame_time_ms_median", None, "perception per frame, detector excluded"),
                ("frame_time_ms_p95", None, "")]

    def write_report(self, report: Report, episodes: list[dict], metrics: dict[str, float]) -> None:
        """The scenario's sections of ``report.md``: tables beside the paper's, and plots."""
        report.heading("Centroid error per axis (camera frame, mm)")
        report.text("Signed error estimate - truth over every matched object in every frame; z is along the "
                    "optical axis, where surface-only methods are biased toward the camera.")
        rows = []
        for method in CENTROID_METHODS:
            estimates, truths = _errors(episodes, method)
            if not len(estimates):
                continue
            stats = per_axis_error(estimates, truths)
            for axis in ("x", "y", "z", "3d"):
                s = stats[axis]
                rows.append([method, axis, s["mean"] * 1e3, s["std"] * 1e3, s["min"] * 1e3, s["max"] * 1e3])
        report.table(["method", "axis", "mean", "std", "min", "max"], rows)
        groups = {}
        for method in CENTROID_METHODS:
            for shape in ("box", "cylinder", "sphere", "mesh"):
                estimates, truths = _errors(episodes, method, shape)
                errors_mm = np.linalg.norm(estimates - truths, axis=1) * 1e3 if len(estimates) else []
                if len(errors_mm):
                    groups[f"{method}\n{shape}"] = errors_mm
        report.box_plot("centroid_error_by_shape", groups, "3-D error [mm]", "Centroid error by method and shape")
        report.heading("Masks against boxes only (primary method, the same detections)")
        report.text(f"Recall: of the visible objects the detector found, the share estimated within "
                    f"{RECALL_RADIUS_M * 1e3:.0f} mm of the true centroid. Errors over every estimate matched "
                    "to an object (3-D, mm).")
        report.table(["input", "estimates", "skipped", "recall", "median", "mean", "max"],
                     [["masks", metrics["estimates"], metrics["skipped_detections"], metrics["mask_recall"],
                       metrics["centroid_error_3d_mm_median"], metrics["centroid_error_3d_mm_mean"],
                       metrics["centroid_error_3d_mm_max"]],
                      ["boxes only", metrics["box_only_estimates"], metrics["box_only_skipped_detections"],
                       metrics["box_only_recall"], metrics["box_only_centroid_error_3d_mm_median"],
                       metrics["box_only_centroid_error_3d_mm_mean"], metrics["box_only_centroid_error_3d_mm_max"]]])
        kind = _detector_kind(metrics)
        report.heading("Detector (oracle with realistic errors)" if kind == "oracle"
                       else f"Detector ({kind}; found: box IoU >= {GEOMETRIC_MATCH_IOU} with the true box)")
        report.table(["recall", "false positives / frame", "label error rate", "skipped detections"],
                     [[metrics["detection_recall"], metrics["false_positives_per_frame"],
                       metrics["label_error_rate"], metrics["skipped_detections"]]])
        if "detection_precision" in metrics:
            report.table(["precision", "mask IoU mean", "mask IoU median", "mask IoU mean, pixels with depth",
                          "ms per frame (median)"],
                         [[metrics["detection_precision"], metrics["detection_mask_iou_mean"],
                           metrics["detection_mask_iou_median"], metrics["detection_mask_iou_with_depth_mean"],
                           metrics["detector_time_ms_median"]]])
        report.heading("Runtime per frame (ms, detector excluded)")
        samples: dict[str, list[float]] = {m: [ms for e in episodes for ms in e["frame_ms"][m]]
                                           for m in CENTROID_METHODS}
        report.table(["method", "frames", "mean", "std", "min", "max", "median"],
                     [[m, len(v) - WARMUP_FRAMES, *(summary(v[WARMUP_FRAMES:])[k]
                                                    for k in ("mean", "std", "min", "max", "median"))]
                      for m, v in samples.items() if len(v) > WARMUP_FRAMES])
        report.timing_plot("frame_time", samples, "Perception time per frame", warmup=WARMUP_FRAMES,
                           warmup_note="That is the first episode's first frame, which also loads numba's and "
                                       "Open3D's code; the table leaves it out too, `metrics.json`'s frame times "
                                       "keep it.")


def _rows(result, matched: list[int | None], visible: set[int], world, T_camera_world: np.ndarray, view: int,
          method: str) -> list[dict]:
    """One row per estimate matched to a true object: estimate and truth in the camera frame."""
    rows = []
    for estimate, index in zip(result.estimates, result.estimate_detection):
        body = matched[index]
        if body is None:
            continue
        truth = apply(T_camera_world, world.centroid_world(body))
        rows.append({"view": view, "method": method, "shape": world.objects[body].shape,
                     "estimate": estimate.centroid.tolist(), "truth": truth.tolist(),
                     "num_points": estimate.num_points, "depth": float(truth[2]), "visible": body in visible})
    return rows


def _mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.count_nonzero(a | b)
    return np.count_nonzero(a & b) / union if union else 0.0


def _errors(episodes: list[dict], method: str, shape: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    rows = [r for e in episodes for r in e["rows"] if r["method"] == method and (shape is None or r["shape"] == shape)]
    estimates = np.array([r["estimate"] for r in rows]).reshape(-1, 3)
    truths = np.array([r["truth"] for r in rows]).reshape(-1, 3)
    return estimates, truths


def _detector_kind(metrics: dict[str, float]) -> str:
    """oracle, geometric (class-agnostic: no label error rate) or learned, from the metrics."""
    if "detection_precision" not in metrics:
        return "oracle"
    return "geometric" if np.isnan(metrics["label_error_rate"]) else "learned"
