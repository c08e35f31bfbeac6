"""rail-block (seed 000): a block on two rods, seen by a wrist camera from three views.

Every frame goes through several pipeline variants side by side (same frames, same
detections, each with its own tracks): the default, the paper's method, the default with one
and two classes active, and single-stage variants (segmentation, centroid method), so the
report can put each beside the paper's figures. Errors are in the robot base frame and, as
the paper's Tables II and III, per axis as absolute values (its minima are all >= 0).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Annotated

import numpy as np

from manipercept.core.config import Range
from manipercept.core.se3 import angle_between, invert
from manipercept.core.sensor_noise import DepthNoiseModel
from manipercept.core.stats import summary
from manipercept.detect.oracle import OracleConfig, OracleDetector
from manipercept.eval.report import Headline, Report, Target
from manipercept.experiments.base import Experiment
from manipercept.pipelines.rail_block import RailBlockPipeline, RailBlockPipelineConfig, RailBlockResult
from manipercept.sim.noise import DepthNoiseConfig, ImageNoiseConfig
from manipercept.sim.scenarios.rail_block import MOVING, RailBlockRecord, RailBlockSceneConfig, simulate_rail_block
from manipercept.sim.scenarios.rail_block_views import VIEW_NAMES
from manipercept.viz.recording import Recorder

MATCH_RADIUS = 0.15  # metres: an estimate or track this close to a true part is that part (eval only)


@dataclass(frozen=True)
class RailBlockConfig:
    """Attributes:
    scene: world, robot views and schedule.
    depth_noise / image_noise: wrist camera noise.
    oracle: the oracle detector's errors (boxes and masks from the truth).
    pipeline: the default pipeline (the targets apply to it). Its ``depth_noise`` is derived
        from ``depth_noise`` and the camera (:func:`depth_noise_model`).
    variants: also run the comparison variants (paper, class counts, stage variants).
    record_every: frames between two frames written to the recording (images are large).
    """

    scene: RailBlockSceneConfig = field(default_factory=RailBlockSceneConfig)
    depth_noise: DepthNoiseConfig = field(default_factory=DepthNoiseConfig)
    image_noise: ImageNoiseConfig = field(default_factory=ImageNoiseConfig)
    oracle: OracleConfig = field(default_factory=OracleConfig)
    pipeline: RailBlockPipelineConfig = field(default_factory=RailBlockPipelineConfig)
    variants: bool = True
    record_every: Annotated[int, Range(1, 100000)] = 5


@dataclass(frozen=True)
class Variant:
    """A pipeline variant run on the same frames: what it is, its config from the default's, the classes it sees."""

    description: str
    config: Callable[[RailBlockPipelineConfig], RailBlockPipelineConfig]
    labels: tuple[str, ...] = ("block", "bearing", "rod")


VARIANTS: dict[str, Variant] = {
    "default": Variant("default pipeline, three classes", lambda c: c),
    "1_class": Variant("default pipeline, block only", lambda c: c, ("block",)),
    "2_classes": Variant("default pipeline, block and rod", lambda c: c, ("block", "rod")),
    "paper": Variant("the paper's method (normal edges, boxes, minimal OBB, Eq. 8-9)",
                     lambda c: RailBlockPipelineConfig.paper()),
    "depth_edges": Variant("default, Algorithm 1 on boxes (depth term on) instead of detector masks",
                           lambda c: dataclasses.replace(c, use_detector_masks=False)),
    "normal_edges": Variant("default, Algorithm 1 on boxes with normal-only edges (the paper's edge map)",
                            lambda c: dataclasses.replace(c, use_detector_masks=False,
                                                          segmentation=dataclasses.replace(c.segmentation,
                                                                                           depth_jump=False))),
    "centroid_obb": Variant("default with minimal-OBB centers for every part (the paper's centroid)",
                            lambda c: dataclasses.replace(c, centroid_method="obb")),
    "centroid_mean": Variant("default with point means for every part",
                             lambda c: dataclasses.replace(c, centroid_method="mean")),
}

# The paper's Tables II-IV, one class active (rows: view -> mean |error| x, y, z in mm; runtime ms).
PAPER_INSTANT_MM = {"pos_iso": (13.3, 21.0, 58.7), "straight": (23.1, 13.9, 42.5), "neg_iso": (12.9, 2.09, 37.4)}
PAPER_FILTERED_MM = {"pos_iso": (13.0, 21.1, 59.2), "straight": (23.0, 13.7, 42.7), "neg_iso": (13.3, 1.33, 36.5)}
PAPER_RUNTIME_MS = {"pos_iso": 67.6, "straight": 61.9, "neg_iso": 66.2}


def depth_noise_model(noise: DepthNoiseConfig, focal_px: float) -> DepthNoiseModel:
    """The simulated camera's noise as the pipeline's fits weight by it (zero where a part is off)."""
    on = noise.enabled
    return DepthNoiseModel(
        axial_sigma_base_m=noise.axial_sigma_base_m if on and noise.axial else 0.0,
        axial_sigma_quadratic=noise.axial_sigma_quadratic if on and noise.axial else 0.0,
        axial_sigma_center_m=noise.axial_sigma_center_m,
        quantization_step_per_m=(1.0 / (focal_px * noise.baseline_m * noise.subpixel_steps)
                                 if on and noise.quantization and noise.subpixel_steps > 0 else 0.0),
        lateral_sigma_rad=noise.lateral_sigma_px / focal_px if on and noise.lateral else 0.0)


class RailBlockExperiment(Experiment):
    """rail-block (seed 000): every frame of an episode through the pipeline variants side by side."""

    name = "rail-block"
    summary = "permissible motion of a block on rails from labelled parts (seed 000)"
    # Config keys resolve_config sets (a --set of them is refused), and what they come from.
    derived_keys = {"pipeline.depth_noise": "depth_noise and the camera's focal length (scene.height, scene.fov_y_deg)"}

    def default_config(self) -> RailBlockConfig:
        """The scenario's default configuration (every field documented on its dataclass)."""
        return RailBlockConfig()

    def resolve_config(self, config: RailBlockConfig) -> RailBlockConfig:
        """The configuration that runs: the pipeline weights its fits by the simulated camera's noise."""
        focal_px = float(config.scene.height / (2.0 * np.tan(np.radians(config.scene.fov_y_deg) / 2.0)))
        return dataclasses.replace(config, pipeline=dataclasses.replace(
            config.pipeline, depth_noise=depth_noise_model(config.depth_noise, focal_px)))

    def run_episode(self, config: RailBlockConfig, seed: int, recorder: Recorder, progress) -> dict:
        """One simulated episode of seed ``seed`` through the pipeline; its record is a line of ``episodes.jsonl``."""
        import cv2

        cv2.setNumThreads(1)  # the timings are one thread's, as the issue asks
        names = list(VARIANTS) if config.variants else ["default"]
        pipelines = {name: RailBlockPipeline(VARIANTS[name].config(config.pipeline)) for name in names}
        detector_rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(2)[1])
        current: dict[str, RailBlockRecord] = {}
        oracle = OracleDetector(lambda frame: (current["record"].part_mask, current["record"].part_labels),
                                detector_rng, config.oracle)
        frames: list[dict] = []
        for record in simulate_rail_block(config.scene, config.depth_noise, config.image_noise, seed):
            current["record"] = record
            detections = oracle.detect(record.frame)
            T_base_world = invert(record.T_world_base)
            variant_scores: dict[str, dict] = {}
            row = {"t": record.t, "phase": record.phase, "view": record.view, "detections": len(detections),
                   "variants": variant_scores}
            # Rotate the order per frame: whichever variant runs first pays for bringing the new
            # frame into the caches, which would bias the timing comparison.
            shift = len(frames) % len(names)
            for name in names[shift:] + names[:shift]:
                pipeline = pipelines[name]
                selected = [d for d in detections if d.label in VARIANTS[name].labels or d.label not in
                            VARIANTS["default"].labels]
                start = time.perf_counter_ns()
                result = pipeline.process(record.frame, selected)
                elapsed_ms = (time.perf_counter_ns() - start) / 1e6
                variant_scores[name] = {"ms": elapsed_ms, **_score(result, record, T_base_world)}
                if name == "default" and len(frames) % max(config.record_every, 1) == 0:
                    _record(recorder, record, detections, result)
            frames.append(row)
            if len(frames) % 30 == 0:
                progress(f"frame {len(frames)} ({record.phase}, t = {record.t:.1f} s)")
        return {"frames": frames, "variants": names}

    def metrics(self, episodes: list[dict]) -> dict[str, float]:
        """The flat metrics of finished episodes (``metrics.json``), with the papers' definitions."""
        metrics: dict[str, float] = {"frames": sum(len(e["frames"]) for e in episodes)}
        for name, suffix in (("default", ""), ("paper", "_paper")):
            if name not in episodes[0]["variants"]:
                continue
            metrics.update({f"{key}{suffix}": value for key, value in _headline(episodes, name).items()})
        if "1_class" in episodes[0]["variants"]:
            metrics["time_ratio_3_vs_1_classes"] = (np.median(_times(episodes, "default"))
                                                    / np.median(_times(episodes, "1_class")))
        return metrics

    def headline(self, metrics: dict[str, float]) -> list[Headline]:
        """(metric key, target and paper figure) rows of the printed results table."""
        return [("block_centroid_error_3d_mm_mean", Target("<=", 10, "mm"), "[paper: about 45-65 mm]"),
                ("block_centroid_error_3d_mm_worst_view", Target("<=", 10, "mm"), "in every view"),
                ("motion_direction_error_rad_median", Target("<=", 1e-3, "rad"),
                 "[paper: 1.23e-4 at best, straight view]"),
                ("motion_direction_error_rad_p95", Target("<=", 5e-3, "rad"), ""),
                ("motion_direction_error_rad_median_moving", None, "while the arm moves"),
                ("motion_model_available_fraction", None, "frames with a motion model"),
                ("frame_time_ms_median", Target("<=", 12, "ms"), "steps 2-5, one thread  [paper: 62-87 ms]"),
                ("frame_time_ms_p95", None, ""),
                ("time_ratio_3_vs_1_classes", Target("<=", 1.5), "[paper: 1.29]"),
                ("block_centroid_error_3d_mm_mean_paper", None, "the paper's method, same frames"),
                ("motion_direction_error_rad_median_paper", None, "the paper's method, same frames"),
                ("frames", None, "")]

    def write_report(self, report: Report, episodes: list[dict], metrics: dict[str, float]) -> None:
        """The scenario's sections of ``report.md``: tables beside the paper's, and plots."""
        variants = episodes[0]["variants"]
        report.text("Errors: estimate - truth in the robot base frame; per axis as absolute values like the "
                    "paper's tables; 'stationary' = the dwell phases. Runtime: steps 2-5 of one frame on one "
                    "thread (perf_counter_ns), detector excluded; the machine is shared, so medians count.")
        classes = [(n, c) for n, c in (("1_class", 1), ("2_classes", 2), ("default", 3)) if n in variants]
        for kind, title, paper in (("inst", "Table II: instantaneous block centroid error (mm)", PAPER_INSTANT_MM),
                                   ("filt", "Table III: filtered block centroid error (mm)", PAPER_FILTERED_MM)):
            report.heading(title)
            rows = []
            for name, count in classes:
                for view in VIEW_NAMES:
                    errors = np.abs(_errors(episodes, name, kind, view)) * 1e3
                    if not len(errors):
                        continue
                    stats = [summary(errors[:, axis]) for axis in range(3)]
                    rows.append([count, view, *(s[k] for s in stats for k in ("mean", "std", "min", "max")),
                                 *paper[view]])
            report.table(["classes", "view", *(f"{a} {k}" for a in "XYZ" for k in ("mean", "std", "min", "max")),
                          "paper X mean", "paper Y mean", "paper Z mean"], rows)
        report.heading("Table IV: runtime per frame (ms, steps 2-5)")
        rows = []
        for name, count in classes:
            for view in VIEW_NAMES:
                s = summary(_times(episodes, name, view))
                rows.append([count, view, s["mean"], s["std"], s["min"], s["max"], s["median"], PAPER_RUNTIME_MS[view]])
        report.table(["classes", "view", "mean", "std", "min", "max", "median", "paper mean (1 class)"], rows)
        report.heading("Variants, same frames and detections")
        rows = []
        for name in variants:
            h = _headline(episodes, name)
            rows.append([name, VARIANTS[name].description, h["block_centroid_error_3d_mm_mean"],
                         h["block_centroid_error_3d_mm_worst_view"], h["motion_direction_error_rad_median"],
                         h["motion_direction_error_rad_p95"], h["motion_model_available_fraction"],
                         h["frame_time_ms_median"]])
        report.table(["variant", "what", "block 3-D mean mm", "worst view mm", "direction median rad",
                      "direction p95 rad", "motion available", "ms median"], rows)
        report.text("Paper: block 3-D error about 45-65 mm (dominated by Z), direction error 1.23e-4 rad at best "
                    "(straight view), 62-87 ms per frame, 13.7 Hz end to end, 3 vs 1 classes 1.29x.")
        first = episodes[0]["frames"]
        t = [f["t"] for f in first]
        events = _events(first)
        report.heading("Figure 12: filtered block 3-D error over time (first episode)")
        series = {
            f"{count} class{'es' if count > 1 else ''}": (t, [_norm_mm(f["variants"][name]["filt"]) for f in first])
            for name, count in classes
        }
        report.time_plot("fig12_block_error", series, "3-D error [mm]", "Filtered block centroid error", events)
        report.heading("Figure 15: motion direction error over time (first episode)")
        series = {
            name: (t, [np.nan if (error := f["variants"][name]["direction_error"]) is None else error for f in first])
            for name in ("default", "paper")
            if name in variants
        }
        report.time_plot("fig15_direction_error", series, "angle [rad]", "Motion direction error", events)
        groups = {view: np.linalg.norm(_errors(episodes, "default", "filt", view), axis=1) * 1e3 for view in VIEW_NAMES}
        report.box_plot("block_error_by_view", groups, "3-D error [mm]", "Filtered block error per view (default)")


def _score(result: RailBlockResult, record, T_base_world: np.ndarray) -> dict:
    """Errors of the first assembly's block (instantaneous, filtered) and motion direction."""
    assembly = record.assemblies[0]
    truth = record.centroids_world[assembly.block_ids[0]]
    blocks = [p.estimate.centroid for p in result.parts if p.estimate.label == "block"]
    inst = _nearest(blocks, truth)
    block_tracks = [t for t in result.tracks if t.label == "block"]
    track = min(block_tracks, key=lambda t: np.linalg.norm(t.centroid - truth), default=None)
    if track is not None and np.linalg.norm(track.centroid - truth) > MATCH_RADIUS:
        track = None
    direction_error = None
    if track is not None:
        motion = next((m for m in result.motions if m.model.block_id == track.track_id), None)
        if motion is not None:
            direction_error = angle_between(motion.model.direction, assembly.rail_direction_world, undirected=True)
    to_base = T_base_world[:3, :3]
    return {"inst": None if inst is None else (to_base @ (inst - truth)).tolist(),
            "filt": None if track is None else (to_base @ (track.centroid - truth)).tolist(),
            "direction_error": direction_error}


def _nearest(points: list[np.ndarray], truth: np.ndarray) -> np.ndarray | None:
    if not points:
        return None
    best = min(points, key=lambda c: np.linalg.norm(c - truth))
    return best if np.linalg.norm(best - truth) <= MATCH_RADIUS else None


def _record(recorder: Recorder, record, detections, result: RailBlockResult) -> None:
    """The frame with its camera model, the parts and pushes estimated, and the parts' true centroids."""
    if not recorder.enabled:
        return
    recorder.set_time(record.t, frame=int(record.frame.name))
    recorder.rgbd("world/camera", record.frame)
    recorder.segmentation("world/camera/image/parts", record.part_mask + 1)
    recorder.detections("world/camera/image/detections", detections)
    recorder.estimates("world/estimate/parts", [p.estimate for p in result.parts])
    for motion in result.motions:
        recorder.points(f"world/estimate/push/{motion.model.block_id}",
                        np.stack([motion.push_start, motion.push_goal]), radius=0.004)
    parts = list(record.centroids_world)
    recorder.truth_points("world/truth/parts", np.array([record.centroids_world[p] for p in parts]),
                          [record.part_labels[p] for p in parts])


def _stationary(frame: dict, view: str | None) -> bool:
    return frame["phase"] != MOVING and (view is None or frame["phase"] == view)


def _errors(episodes, name: str, kind: str, view: str | None = None) -> np.ndarray:
    values = [f["variants"][name][kind] for e in episodes for f in e["frames"]
              if _stationary(f, view) and f["variants"][name][kind] is not None]
    return np.array(values, dtype=float).reshape(-1, 3)


def _times(episodes, name: str, view: str | None = None) -> np.ndarray:
    return np.array([f["variants"][name]["ms"] for e in episodes for f in e["frames"]
                     if view is None or f["phase"] == view])


def _directions(episodes, name: str, moving: bool) -> np.ndarray:
    return np.array([f["variants"][name]["direction_error"] for e in episodes for f in e["frames"]
                     if (f["phase"] == MOVING) == moving and f["variants"][name]["direction_error"] is not None])


def _headline(episodes, name: str) -> dict[str, float]:
    nan = float("nan")
    errors = np.linalg.norm(_errors(episodes, name, "filt"), axis=1) * 1e3
    per_view = [np.linalg.norm(_errors(episodes, name, "filt", view), axis=1) * 1e3 for view in VIEW_NAMES]
    stationary, moving = _directions(episodes, name, False), _directions(episodes, name, True)
    frames = [f for e in episodes for f in e["frames"]]
    times = _times(episodes, name)
    return {
        "block_centroid_error_3d_mm_mean": float(errors.mean()) if len(errors) else nan,
        # A view in which the block never got a track counts as failed, not as missing.
        "block_centroid_error_3d_mm_worst_view": max((float(v.mean()) if len(v) else float("inf")) for v in per_view),
        "motion_direction_error_rad_median": float(np.median(stationary)) if len(stationary) else nan,
        "motion_direction_error_rad_p95": float(np.percentile(stationary, 95)) if len(stationary) else nan,
        "motion_direction_error_rad_median_moving": float(np.median(moving)) if len(moving) else nan,
        "motion_model_available_fraction": sum(f["variants"][name]["direction_error"] is not None
                                               for f in frames) / max(len(frames), 1),
        "frame_time_ms_median": float(np.median(times)),
        "frame_time_ms_p95": float(np.percentile(times, 95)),
    }


def _events(frames: list[dict]) -> dict[str, float]:
    """'Arrive at X' / 'Leave X' times, as the paper's figures mark them."""
    events = {}
    for previous, current in zip(frames, frames[1:]):
        if previous["phase"] != current["phase"]:
            if current["phase"] != MOVING:
                events[f"arrive {current['phase']}"] = current["t"]
            else:
                events[f"leave {previous['phase']}"] = current["t"]
    return events


def _norm_mm(error) -> float:
    return float(np.linalg.norm(error) * 1e3) if error is not None else float("nan")
