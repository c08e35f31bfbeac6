"""turntable-occlusion (seed 001): model a turning workpiece behind a moving tool, measure its moves.

Per episode the scene renders one full turn and the re-acquisitions after the moves T1-T3
(``sim/scenarios/turntable_occlusion.py``). Each acquisition (the turn, T1, T2, T3) goes
through its own ``TurntablePipeline``, as the paper models "again at this transformed
position". The workpiece is the pipeline body with most keypoints on the workpiece's truth
mask (scoring only; the pipeline sees no truth).

Alignment (Table 2): every model is in its body's frame, the rectified left camera at the
body's first frame f0 (the tracker's pose there is the identity). The truth pose of that frame
expresses it in the mesh frame, T_mesh_model = T_camera_mesh(f0)^-1 T_camera_object(f0), which
``registration_rmse`` refines by point-to-plane ICP before it measures. The baselines register
the same segmented clouds (the workpiece's tracked points per frame) from the same first pose,
so they share the body frame and this alignment.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from manipercept.core.se3 import apply, invert
from manipercept.eval.report import Headline, Report, Target
from manipercept.eval.segmentation import body_f1
from manipercept.experiments.base import Experiment
from manipercept.pipelines.turntable import TurntableConfig, TurntablePipeline, measure_move
from manipercept.reconstruct.model import pose_measurement_stats, registration_rmse
from manipercept.reconstruct.registration import RegistrationConfig, register_sequence
from manipercept.sim.scenarios.turntable_occlusion import (
    PAPER_MOVES,
    TurntableEpisode,
    TurntableSceneConfig,
    simulate_turntable,
)
from manipercept.viz.recording import Recorder

BASELINES = ("open_loop", "icp", "gicp", "icp_unsegmented")
BASELINE_NAMES = {"open_loop": "incremental open-loop", "icp": "ICP (Open3D)", "gicp": "GICP (small_gicp)",
                  "icp_unsegmented": "ICP, unsegmented clouds"}
# Table 2 (W_a, W_b, W_c) and Table 1 (ms) of the paper.
PAPER_RMSE: dict[str, tuple[float, float, float]] = {
    "ours": (0.06, 0.07, 0.08), "open_loop": (0.22, 0.35, 0.18), "icp": (0.54, 0.32, 0.19), "gicp": (0.13, 0.18, 0.11)}
PAPER_LOCAL_BA_MS = (21.77, 37.79, 55.23)
PAPER_LOOP_MS = (855.72, 1432.44, 2060.28)
WORKPIECE, TOOL = 1, 2  # TurntableTruth.mask_left values


@dataclass(frozen=True)
class TurntableOcclusionConfig:
    """Attributes:
    scene: the cell (rig, positioner, workpiece, tool, moves).
    pipeline: segmentation, tracking, factor graph, model.
    registration: the baselines' registration settings (their method is set per baseline).
    """

    scene: TurntableSceneConfig = field(default_factory=TurntableSceneConfig)
    pipeline: TurntableConfig = field(default_factory=TurntableConfig)
    registration: RegistrationConfig = field(default_factory=RegistrationConfig)


class TurntableOcclusionExperiment(Experiment):
    """turntable-occlusion (seed 001): online modelling under dynamic occlusion, Tables 1-3."""

    name = "turntable-occlusion"
    summary = "multi-body segmentation and online 3-D modelling under dynamic occlusion, stereo (seed 001)"

    def default_config(self) -> TurntableOcclusionConfig:
        """The scenario's default configuration (every field documented on its dataclass)."""
        return TurntableOcclusionConfig()

    def run_episode(self, config: TurntableOcclusionConfig, seed: int, recorder: Recorder, progress) -> dict:
        """One episode: the turn and T1-T3 through the pipeline; its record is a line of ``episodes.jsonl``."""
        cv2.setNumThreads(1)  # timings are one thread's
        started = time.perf_counter()
        episode = simulate_turntable(config.scene, seed, progress)
        render_s = time.perf_counter() - started
        row: dict = {"workpiece_shape": episode.workpiece_shape, "render_s": render_s, "acquisitions": {}}
        models: dict[str, tuple] = {}  # phase -> model, landmarks (camera at f0), T_camera_mesh(f0)
        for phase in ("turn", *(name for name in PAPER_MOVES if name in episode.phases)):
            indices = [i for i, p in enumerate(episode.phases) if p == phase]
            acquisition, model = _acquire(episode, indices, config, recorder, phase)
            row["acquisitions"][phase] = acquisition
            if model is not None:
                models[phase] = model
            progress(f"{phase}: {acquisition['bodies']} bodies, workpiece model {acquisition['model_points']} points")
        row["moves"] = {}
        if "turn" in models:
            model_a, landmarks_a, T_a = models["turn"]
            for phase in PAPER_MOVES:
                if phase not in models:
                    continue
                model_b, landmarks_b, T_b = models[phase]
                truth = T_b @ invert(T_a)
                measured = measure_move(model_a, model_b, landmarks_a, landmarks_b)
                stats = pose_measurement_stats([measured], truth)
                # Where the measured move puts the workpiece's initial centroid (the meshes are
                # centred on it): the moves are translations of it. The motion's own translation
                # (camera frame) also carries the rotation error times the 0.35 m to the camera.
                centroid = T_a[:3, 3]
                centroid_error = 1e3 * np.abs(apply(measured, centroid[None]) - apply(truth, centroid[None]))[0]
                row["moves"][phase] = {"measured": measured.tolist(), "truth": truth.tolist(),
                                       "rotation_error_deg": stats["rotation_error_deg_mean"],
                                       "translation_error_mm": stats["translation_error_mm_mean"],
                                       "centroid_error_mm": float(centroid_error.mean())}
        row["seconds"] = time.perf_counter() - started
        return row

    def metrics(self, episodes: list[dict]) -> dict[str, float]:
        """The flat metrics of finished episodes (``metrics.json``)."""
        turns = [e["acquisitions"]["turn"] for e in episodes]
        metrics: dict[str, float] = {"episodes": len(episodes)}
        metrics["registration_rmse_mm"] = _mean([t["rmse_mm"].get("ours") for t in turns])
        for baseline in BASELINES:
            metrics[f"registration_rmse_mm_{baseline}"] = _mean([t["rmse_mm"].get(baseline) for t in turns])
        best = min(metrics[f"registration_rmse_mm_{b}"] for b in BASELINES)
        metrics["registration_rmse_ratio_to_best_baseline"] = metrics["registration_rmse_mm"] / best
        acquisitions = [a for e in episodes for a in e["acquisitions"].values()]
        metrics["segmentation_f1"] = _mean([f for a in acquisitions for f in a["f1"]])
        metrics["segmentation_f1_workpiece"] = _mean([f for a in acquisitions for f in a["f1_workpiece"]])
        metrics["segmentation_f1_tool"] = _mean([f for a in acquisitions for f in a["f1_tool"]])
        counts = [c for a in acquisitions for c in a["clusters_correct"]]
        metrics["clusters_correct_fraction"] = float(np.mean(counts)) if counts else float("nan")
        moves = [m for e in episodes for m in e["moves"].values()]
        metrics["pose_rotation_error_deg_mean"] = _mean([m["rotation_error_deg"] for m in moves])
        metrics["pose_translation_error_mm_mean"] = _mean([m["translation_error_mm"] for m in moves])
        metrics["pose_centroid_error_mm_mean"] = _mean([m.get("centroid_error_mm") for m in moves])
        for phase in PAPER_MOVES:
            these = [e["moves"][phase] for e in episodes if phase in e["moves"]]
            metrics[f"pose_rotation_error_deg_mean_{phase}"] = _mean([m["rotation_error_deg"] for m in these])
            metrics[f"pose_translation_error_mm_mean_{phase}"] = _mean([m["translation_error_mm"] for m in these])
            metrics[f"pose_centroid_error_mm_mean_{phase}"] = _mean([m.get("centroid_error_mm") for m in these])
        frame_ms = [t for a in acquisitions for t in a["frame_ms"]]
        metrics["frame_time_ms_median"] = float(np.median(frame_ms)) if frame_ms else float("nan")
        frame_cpu_ms = [t for a in acquisitions for t in a["frame_cpu_ms"]]
        metrics["frame_time_cpu_ms_median"] = float(np.median(frame_cpu_ms)) if frame_cpu_ms else float("nan")
        metrics["loop_closure_ms"] = _mean([t["loop_closure_ms"] for t in turns])
        metrics["loop_closed_fraction"] = float(np.mean([t["loops"] > 0 for t in turns]))
        front = [t for a in acquisitions for t in a["front_end_ms"]]
        metrics["front_end_ms_median"] = float(np.median(front)) if front else float("nan")
        return metrics

    def headline(self, metrics: dict[str, float]) -> list[Headline]:
        """(metric key, target and paper figure) rows of the printed results table."""
        return [
            ("registration_rmse_mm", None, "model to mesh  [paper: 0.06-0.08 mm]"),
            ("registration_rmse_ratio_to_best_baseline", Target("<=", 0.5), "[paper: 0.06 / 0.11-0.13 = 0.5-0.7]"),
            ("registration_rmse_mm_open_loop", None, "[paper: 0.18-0.35 mm]"),
            ("registration_rmse_mm_icp", None, "[paper: 0.19-0.54 mm]"),
            ("registration_rmse_mm_gicp", None, "CoBigICP in the paper  [paper: 0.11-0.18 mm]"),
            ("registration_rmse_mm_icp_unsegmented", None, "[paper: 'did not converge']"),
            ("segmentation_f1", Target(">=", 0.97), "workpiece and tool points"),
            ("clusters_correct_fraction", None, "frames the segmentation found every body"),
            ("pose_rotation_error_deg_mean", Target("<=", 0.2, "deg"), "T1-T3  [paper: 0.07-0.27 deg]"),
            ("pose_translation_error_mm_mean", Target("<=", 0.1, "mm"), "T1-T3  [paper: 0.03-0.07 mm]"),
            ("pose_centroid_error_mm_mean", None, "T1-T3, at the workpiece's centroid (mean abs per axis)"),
            ("frame_time_ms_median", Target("<=", 50, "ms"), "tracking + local BA  [paper: ~70 ms]"),
            ("frame_time_cpu_ms_median", None, "the same, process CPU time (wall time counts the load)"),
            ("loop_closure_ms", Target("<=", 500, "ms"), "detection + pose graph  [paper: 855-2060 ms]"),
            ("loop_closed_fraction", None, "turns with a loop closure"),
            ("front_end_ms_median", None, "stereo keypoints + matching, not in the frame time"),
            ("episodes", None, ""),
        ]

    def write_report(self, report: Report, episodes: list[dict], metrics: dict[str, float]) -> None:
        """Tables 1-3 beside the paper's."""
        report.heading("Table 1: run time per frame (ms)")
        rows: list[list] = []
        for stage, paper_ms in (("tracking", "38-72 (tracking, pose, update)"),
                             ("local_ba", f"{PAPER_LOCAL_BA_MS[0]}-{PAPER_LOCAL_BA_MS[2]}"),
                             ("segmentation", "-"), ("front_end", "-")):
            values = [t for e in episodes for a in e["acquisitions"].values() for t in a["stage_ms"].get(stage, [])]
            rows.append([stage, float(np.median(values)) if values else "-",
                         float(np.percentile(values, 95)) if values else "-", len(values), paper_ms])
        loops = [e["acquisitions"]["turn"]["loop_closure_ms"] for e in episodes]
        rows.append(["loop closure (detection + pose graph)", _mean(loops), "-", len(loops),
                     f"{PAPER_LOOP_MS[0]}-{PAPER_LOOP_MS[2]}"])
        report.table(["stage", "median", "p95", "samples", "paper (W_a-W_c)"], rows)
        report.text("`tracking` is the frame time: per-body PnP motion, labels, stereo observations and each "
                    "body's BodyTracker.add_frame (local BA, and at a loop the pose graph); `local_ba` is the "
                    "local BA alone, per body and frame. The front end and the segmentation are outside it.")
        report.heading("Table 2: registration error of the workpiece model (mm)")
        rows = []
        for method in ("ours", *BASELINES):
            paper = PAPER_RMSE.get(method)
            rows.append([BASELINE_NAMES.get(method, "ours (factor graph, loop closure)"),
                         *(e["acquisitions"]["turn"]["rmse_mm"].get(method) for e in episodes),
                         metrics["registration_rmse_mm" + ("" if method == "ours" else f"_{method}")],
                         "-" if paper is None else f"{min(paper):.2f}-{max(paper):.2f}"])
        report.table(["method", *(f"ep {i} ({e['workpiece_shape']})" for i, e in enumerate(episodes)), "mean",
                      "paper"], rows)
        report.heading("Table 3: relative pose measurement (camera frame)")
        rows = []
        for phase in PAPER_MOVES:
            measured = [np.array(e["moves"][phase]["measured"]) for e in episodes if phase in e["moves"]]
            if not measured:
                continue
            truth = np.array(next(e["moves"][phase]["truth"] for e in episodes if phase in e["moves"]))
            stats = pose_measurement_stats(measured, truth)
            rows.append([phase, _triple(stats["euler_mean_deg"]), _triple(stats["euler_abs_error_max_deg"]),
                         _triple(stats["euler_abs_error_mean_deg"]), _triple(stats["translation_mean_mm"]),
                         _triple(stats["translation_abs_error_max_mm"]),
                         _triple(stats["translation_abs_error_mean_mm"]), len(measured)])
        report.table(["move", "Euler mean (deg)", "abs error max", "abs error mean", "t mean (mm)", "abs error max",
                      "abs error mean", "measurements"], rows)
        report.text("The truth differs per episode (the move is applied about the workpiece's centroid), so "
                    "errors are per episode; the paper's T1 errors: 0.07-0.16 deg, 0.03-0.07 mm (mean abs).")
        report.heading("Segmentation")
        report.table(["measure", "value"], [
            ["F1 (workpiece and tool)", metrics["segmentation_f1"]],
            ["F1 workpiece", metrics["segmentation_f1_workpiece"]], ["F1 tool", metrics["segmentation_f1_tool"]],
            ["segmentations that found every body", metrics["clusters_correct_fraction"]],
            ["segmentations per acquisition", _mean([len(a["clusters_correct"]) for e in episodes
                                                    for a in e["acquisitions"].values()])]])


def _acquire(episode: TurntableEpisode, indices: list[int], config: TurntableOcclusionConfig, recorder: Recorder,
             phase: str) -> tuple[dict, tuple | None]:
    """One acquisition through a fresh pipeline: segmentation scores, the workpiece model and
    (the turn) the baselines.

    Returns:
        The record, and the workpiece model and landmarks (points, descriptors) in the camera
        at its first frame f0 with T_camera_mesh(f0) (None where no body holds the workpiece).
    """
    pipeline = TurntablePipeline(episode.stereo_calibration, config.pipeline)
    rectifier = pipeline.rectifier
    T_rect_left = invert(rectifier.T_left_rectleft)
    f1: list[float] = []
    f1_workpiece: list[float] = []
    f1_tool: list[float] = []
    clusters_correct: list[bool] = []
    on_workpiece: dict[int, int] = {}
    unsegmented: dict[int, np.ndarray] = {}
    minimum = config.pipeline.segmentation.min_body_points
    for k, index in enumerate(indices):
        result = pipeline.process(episode.frames[index])
        unsegmented[k] = result.track_points
        if k == 0:  # no correspondences yet
            continue
        mask = rectifier.rectify_mask(episode.truth[index].mask_left)
        pixels = np.clip(np.round(result.track_pixels).astype(np.int64), 0, [mask.shape[1] - 1, mask.shape[0] - 1])
        true_class = mask[pixels[:, 1], pixels[:, 0]].astype(np.int64)
        truth = np.select([true_class == WORKPIECE, true_class == TOOL], [0, 1], -1)
        # A body holding fewer than min_body_points correspondences is below what the
        # segmentation may find (a few tracks on the thin tool's edge): left out.
        truth = np.where(np.isin(truth, [b for b in (0, 1) if np.sum(truth == b) >= minimum]), truth, -1)
        scores, _ = body_f1(result.track_labels, truth)
        f1.extend(scores.tolist())
        for body, score in zip(np.unique(truth[truth >= 0]), scores):
            (f1_workpiece if body == 0 else f1_tool).append(float(score))
        if result.segmented:
            expected = sum(int(np.sum(true_class == c)) >= minimum for c in (WORKPIECE, TOOL, 3))
            clusters_correct.append(result.bodies_found == expected)
        for body_id in np.unique(result.track_labels[(result.track_labels >= 0) & (truth == 0)]):
            on_workpiece[int(body_id)] = on_workpiece.get(int(body_id), 0) + int(
                np.sum((result.track_labels == body_id) & (truth == 0)))
        if recorder.enabled:
            recorder.set_time(float(index), index)
            recorder.image(f"{phase}/left_rectified", rectifier.rectify(episode.frames[index].left,
                                                                        episode.frames[index].right)[0])
    stats = pipeline.timer.samples_ms
    local_ba = [t for body in pipeline.bodies.values() for t in body.tracker.timer.samples_ms.get("local_ba", [])]
    record: dict = {"frames": len(indices), "bodies": len(pipeline.bodies), "f1": f1, "f1_workpiece": f1_workpiece,
                    "f1_tool": f1_tool, "clusters_correct": clusters_correct, "frame_ms": stats.get("tracking", []),
                    "frame_cpu_ms": stats.get("tracking_cpu", []),
                    "front_end_ms": stats.get("front_end", []),
                    "stage_ms": {"tracking": stats.get("tracking", []), "segmentation": stats.get("segmentation", []),
                                 "front_end": stats.get("front_end", []), "local_ba": local_ba},
                    "model_points": 0, "loops": 0, "loop_closure_ms": None, "rmse_mm": {}}
    if not on_workpiece:
        return record, None
    body_id = max(on_workpiece, key=lambda b: on_workpiece[b])
    tracker = pipeline.bodies[body_id].tracker
    poses = pipeline.poses(body_id)
    clouds = pipeline.clouds(body_id)
    frames = sorted(clouds)
    f0 = frames[0]
    model = pipeline.model(body_id)
    T_camera_mesh = T_rect_left @ _T_left_mesh(episode, indices[f0])
    T_mesh_model = invert(T_camera_mesh) @ poses[f0]
    loop_ms = tracker.timer.samples_ms.get("loop_closure", [])
    record.update({"model_points": len(model), "workpiece_body": body_id, "workpiece_frames": len(frames),
                   "first_frame": f0, "loops": len(tracker.loops), "keyframes": len(tracker.keyframes),
                   "loop_closure_ms": float(np.mean(loop_ms)) if loop_ms else None})
    mesh = episode.workpiece_mesh
    record["rmse_mm"]["ours"] = 1e3 * registration_rmse(model, mesh.vertices, mesh.faces, T_mesh_model)
    if phase == "turn":
        segmented = [clouds[f] for f in frames]
        for baseline in BASELINES:
            method = "icp" if baseline == "icp_unsegmented" else baseline
            inputs = [unsegmented[f] for f in frames] if baseline == "icp_unsegmented" else segmented
            registration = register_sequence(inputs, RegistrationConfig(**{**config.registration.__dict__,
                                                                           "method": method}),
                                             config.pipeline.model, poses[f0])
            record["rmse_mm"][baseline] = 1e3 * registration_rmse(registration.model_points, mesh.vertices,
                                                                  mesh.faces, T_mesh_model)
    if recorder.enabled:
        recorder.points(f"{phase}/workpiece_model", apply(poses[f0], model), radius=0.0003)
    points, descriptors = pipeline.landmarks(body_id)
    return record, (apply(poses[f0], model), (apply(poses[f0], points), descriptors), T_camera_mesh)


def _T_left_mesh(episode: TurntableEpisode, index: int) -> np.ndarray:
    truth = episode.truth[index]
    return invert(truth.T_world_left) @ truth.T_world_workpiece


def _mean(values) -> float:
    finite = [float(v) for v in values if v is not None and np.isfinite(v)]
    return float(np.mean(finite)) if finite else float("nan")


def _triple(values) -> str:
    return "(" + ", ".join(f"{v:.3f}" for v in values) + ")"
