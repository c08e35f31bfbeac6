"""pellet-bin (seed 004): calibrate the eye-in-hand camera and laser, then empty a bin of black
pellets scan by scan with a suction cup.

Per run, the sensor head is calibrated once (hand-eye for the camera, the raised board's tops
and edges for the laser); the pipeline sees only those estimates. Per episode (one bin):
scan -> photo -> segmentation and poses (Algorithms 1-2) -> approachability and graspability
-> picks in order, each followed by a photo: pixels that changed beyond the noise threshold
learned from repeated photos delete the range points behind them, so candidates on disturbed
pellets are dropped without a new scan; a new scan when no candidate is left; a shake when a
scan's yield is low. Which candidates wait, and when to shake, is the pick policy's
(``manipulation/pick_policy.py``); this module simulates, asks it, and scores.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Annotated

import numpy as np

from manipercept.calibrate import BoardSpec
from manipercept.calibrate.hand_eye import calibrate_hand_eye
from manipercept.calibrate.laser import calibrate_laser, projection_error_mm
from manipercept.core.camera import CameraIntrinsics
from manipercept.core.config import SEED, Range
from manipercept.core.records import RangeScan, RGBDFrame
from manipercept.core.se3 import angle_between, make_T
from manipercept.eval.matching import match_poses
from manipercept.eval.report import Headline, Report, Target
from manipercept.experiments.base import Experiment, once_per_process
from manipercept.manipulation.approachability import BinGeometry
from manipercept.manipulation.disturbance import DisturbanceConfig, DisturbanceMonitor
from manipercept.manipulation.pick_policy import PickPolicy, PickPolicyConfig
from manipercept.pipelines.pellet_bin import PelletBinPipeline, PelletBinPipelineConfig
from manipercept.sim.calibration_target import (
    CalibrationTarget,
    SensorHead,
    calibration_poses,
    capture_calibration_views,
)
from manipercept.sim.scenarios.pellet_bin import PelletBinCell, PelletBinSceneConfig, sensor_mount
from manipercept.sim.world import World
from manipercept.viz.recording import Recorder

PAPER = {"visible_localized_fraction": 0.70, "pick_success_rate": 0.93, "calibration_projection_error_mm": 1.2,
         "scan_segmentation_ms_median": 300.0}
# Section V-B's shares of the 1200 picks ("surface misclassified": picked, orientation missed).
PAPER_OUTCOMES = {"ok": "93 %", "surface misclassified": "2 %", "segmentation": "2 %",
                  "disturbance": "3 % (with suction)", "suction": "3 % (with disturbance)"}
LOCALIZED_MM, LOCALIZED_DEG, VISIBLE = 2.0, 5.0, 0.4
# The camera width DisturbanceConfig's default pixel sizes were chosen at (0.29 mm a pixel on the heap).
DISTURBANCE_WIDTH_PX = 1224


@dataclass(frozen=True)
class PelletBinConfig:
    """Attributes:
    scene: the cell (bin, heap, sensors, arm, cup, tray).
    pipeline: perception and approachability. Its ``bin_geometry`` is derived from the scene's
        bin (see :meth:`PelletBinExperiment.resolve_config`).
    policy: the pick policy (skip rules, failures, shakes).
    disturbance: pixel sizes of the disturbance detection; derived: ``DisturbanceConfig``'s
        defaults (chosen at 1224 px across) scaled to ``scene.camera_width``.
    board: the calibration board (its white squares raised for the laser).
    calibration_views: flange poses the head is calibrated from.
    calibration_seed: draws those poses (one calibration per run and head).
    noise_frames: photos of the unchanged bin the disturbance threshold is learned from.
    max_scans: scans per episode before it gives up on the bin.
    """

    scene: PelletBinSceneConfig = field(default_factory=PelletBinSceneConfig)
    pipeline: PelletBinPipelineConfig = field(default_factory=PelletBinPipelineConfig)
    policy: PickPolicyConfig = field(default_factory=PickPolicyConfig)
    disturbance: DisturbanceConfig = field(default_factory=DisturbanceConfig)
    board: BoardSpec = field(default_factory=lambda: BoardSpec(columns=10, rows=7, square=0.015))
    calibration_views: Annotated[int, Range(3, 200)] = 20
    calibration_seed: Annotated[int, SEED] = 5
    noise_frames: Annotated[int, Range(1, 100)] = 3
    max_scans: Annotated[int, Range(1, 10000)] = 60


@dataclass(frozen=True)
class HeadCalibration:
    """The sensor head's estimated calibration and its errors against the simulated truth (mm)."""

    intrinsics: CameraIntrinsics
    T_flange_camera: np.ndarray
    T_flange_laser: np.ndarray
    projection_error_mm: float
    camera_error_mm: float
    laser_error_mm: float


def calibrate_head(config: PelletBinConfig) -> HeadCalibration:
    """The head's calibration from board images and laser profiles at several flange poses
    (once per process for the same scene and board)."""
    return once_per_process(repr((config.scene, config.board, config.calibration_views, config.calibration_seed)),
                            lambda: _calibrate(config))


def _calibrate(config: PelletBinConfig) -> HeadCalibration:
    rng = np.random.default_rng(config.calibration_seed)
    board = config.board
    with World(seed=config.calibration_seed) as world:
        cell = PelletBinCell(world, _empty(config.scene))  # the same arm and head, no pellets
        truth_camera, truth_laser, intrinsics = cell.T_flange_camera, cell.T_flange_laser, cell.camera.intrinsics
        scanner = cell.scanner
        # The mounting drawing: the nominal mounts, without the head's small misalignments.
        scene = config.scene
        drawing = SensorHead(intrinsics, sensor_mount(scene.camera_offset, scene.camera_squint_deg), scanner,
                             sensor_mount(scene.laser_offset, scene.laser_squint_deg))
        face_up = np.diag([1.0, -1.0, -1.0])
        board_center = np.array([*config.scene.bin_center_xy, cell.rim_z + 0.02])
        T_world_board = make_T(face_up, board_center - face_up @ board.outline().mean(axis=0))
        target = CalibrationTarget(world, board, T_world_board)
        poses = calibration_poses(rng, 3 * config.calibration_views, drawing, board, T_world_board, margin_px=40.0)
        truth = SensorHead(intrinsics, truth_camera, scanner, truth_laser)
        camera_views, laser_views = capture_calibration_views(cell.arm, target, truth, poses,
                                                              config.calibration_views, rng)
    hand_eye = calibrate_hand_eye(camera_views, board)
    laser = calibrate_laser(laser_views, board, hand_eye.T_base_board, drawing.T_flange_laser)
    error = projection_error_mm(laser_views, hand_eye, laser.T_flange_laser, board)
    return HeadCalibration(hand_eye.intrinsics, hand_eye.T_flange_camera, laser.T_flange_laser, error.mean_mm,
                           float(np.linalg.norm(hand_eye.T_flange_camera[:3, 3] - truth_camera[:3, 3]) * 1e3),
                           float(np.linalg.norm(laser.T_flange_laser[:3, 3] - truth_laser[:3, 3]) * 1e3))


def _empty(scene: PelletBinSceneConfig) -> PelletBinSceneConfig:
    return dataclasses.replace(scene, num_pellets=0)


def bin_geometry(scene: PelletBinSceneConfig) -> BinGeometry:
    """The bin as the cell's drawing gives it (the pipeline's crop and the walls of Eq. 1-2)."""
    (cx, cy), (sx, sy) = scene.bin_center_xy, scene.bin_inner_size
    return BinGeometry((cx - sx / 2, cy - sy / 2), (cx + sx / 2, cy + sy / 2), scene.bin_floor_thickness,
                       scene.bin_floor_thickness + scene.bin_wall_height)


@dataclass
class _Scored:
    """A scan's estimates matched to the truth at scan time."""

    truth_of: list[int | None]  # per estimate: index into the truth list, None = false positive
    position_mm: list[float]
    axis_deg: list[float]
    visible: int
    localized: int


def score_scan(estimates, truth) -> _Scored:
    """One-to-one matching of estimated to true centers (``match_poses``: Hungarian, 5 mm gate); a
    visible pellet (>= 40 % of its camera-facing surface) is localized when its estimate is
    within 2 mm and 5 deg."""
    match = match_poses(np.array([e.center for e in estimates]), np.array([e.axis for e in estimates]),
                        np.array([t.center for t in truth]), np.array([t.axis for t in truth]), gate_m=0.005)
    matched = match.truth_of >= 0
    localized = match.localized(LOCALIZED_MM, LOCALIZED_DEG)
    visible = [j for j, t in enumerate(truth) if t.visible_fraction >= VISIBLE]
    return _Scored([int(j) if j >= 0 else None for j in match.truth_of], match.position_mm[matched].tolist(),
                   match.axis_deg[matched].tolist(), len(visible), int(sum(localized[j] for j in visible)))


class PelletBinExperiment(Experiment):
    """pellet-bin (seed 004): the head calibrated once per run, then per episode one bin emptied scan by scan."""

    name = "pellet-bin"
    summary = "bin picking of black pellets with laser scanner + camera fusion and a suction cup (seed 004)"
    # Config keys resolve_config sets (a --set of them is refused), and what they come from.
    derived_keys = {
        "pipeline.bin_geometry": "scene.bin_center_xy, scene.bin_inner_size, scene.bin_floor_thickness and "
                                 "scene.bin_wall_height",
        "disturbance": "scene.camera_width (the sizes chosen at 1224 px, scaled)",
    }

    def default_config(self) -> PelletBinConfig:
        """The scenario's default configuration (every field documented on its dataclass)."""
        return PelletBinConfig()

    def resolve_config(self, config: PelletBinConfig) -> PelletBinConfig:
        """The configuration that runs: the pipeline's bin is the scene's, the disturbance
        detection's pixel sizes are scaled to the camera."""
        return dataclasses.replace(
            config, pipeline=dataclasses.replace(config.pipeline, bin_geometry=bin_geometry(config.scene)),
            disturbance=DisturbanceConfig().scaled(config.scene.camera_width / DISTURBANCE_WIDTH_PX))

    def run_episode(self, config: PelletBinConfig, seed: int, recorder: Recorder, progress) -> dict:
        """One bin emptied; ``config`` as :meth:`resolve_config` returns it."""
        import cv2

        cv2.setNumThreads(1)  # the segmentation time is one thread's
        head = calibrate_head(config)
        pipeline = PelletBinPipeline(config.pipeline)
        policy = PickPolicy(config.policy, config.pipeline.pellet.radius)
        rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0])
        scans: list[dict] = []
        picks: list[dict] = []
        skipped = {"collision avoided": 0, "arm near the bin": 0, "unreachable": 0, "not graspable": 0,
                   "low confidence": 0, "merged": 0, "disturbed": 0, "too steep": 0, "failed there": 0}
        with World(seed) as world:
            cell = PelletBinCell(world, config.scene)
            initial = len(cell.bin_pellets())
            disturbance = DisturbanceMonitor([_camera_frame(cell.photo(rng), head) for _ in range(config.noise_frames)],
                                             config.disturbance)
            slot, slots = 0, int(np.prod(config.scene.tray_slots))
            while cell.bin_pellets() and len(scans) < config.max_scans:
                truth = cell.truth()
                scan = _range_scan(cell.scan(rng), head)
                image = disturbance.last_photo
                if not scans:  # a first call also loads numba's and Open3D's code: time the scan, not that
                    pipeline.process(scan, image)
                start = time.perf_counter_ns()
                result = pipeline.process(scan, image)
                segmentation_ms = (time.perf_counter_ns() - start) / 1e6
                _record(recorder, world.time, len(scans), image, scan, result.pellets, truth)
                scored = score_scan(result.pellets, truth)
                poses_at_scan = {t.body_id: t.center for t in truth}
                disturbance.start_scan()
                yield_before = len([p for p in picks if p["success"]])
                for candidate in policy.candidates(result, disturbance):
                    if candidate.skip is not None:
                        skipped[candidate.skip] += 1
                        continue
                    estimate, approach = candidate.pellet, candidate.approach
                    match = scored.truth_of[candidate.index]
                    target = None if match is None else truth[match]
                    # How far earlier picks of this scan moved the target: what disturbance detection is for.
                    moved_mm = (np.nan if target is None else
                                float(np.linalg.norm(cell.world.pose(target.body_id)[:3, 3]
                                                     - poses_at_scan[target.body_id]) * 1e3))
                    outcome = cell.pick(estimate.surface_point, approach.adjusted_normal, estimate.axis,
                                        slot % slots)
                    if outcome.cause in ("arm near the bin", "unreachable"):  # planned, not tried
                        skipped[outcome.cause] += 1
                        continue
                    slot += outcome.success
                    if outcome.success and slot % slots == 0:
                        cell.swap_tray()  # full: the next pellet would land on one already placed
                    if outcome.cause.startswith("suction"):
                        policy.record_failure(estimate.surface_point)
                    picks.append({"success": outcome.success, "cause": _cause(outcome, target, estimate, moved_mm),
                                  "moved_before_mm": moved_mm, "suction": outcome.cause,
                                  "cycle_s": outcome.cycle_s, "surface": estimate.surface, "status": estimate.status,
                                  "confidence": estimate.confidence, "num_points": estimate.num_points,
                                  "tilt_deg": float(np.degrees(np.arccos(np.clip(approach.adjusted_normal[2], -1, 1)))),
                                  "reroute_deg": float(np.degrees(np.arccos(np.clip(
                                      approach.adjusted_normal @ estimate.approach_normal, -1, 1)))),
                                  **_aim_errors(estimate, target)})
                    disturbance.observe(_camera_frame(cell.photo(rng), head))
                    if not cell.bin_pellets():
                        break
                scan_yield = len([p for p in picks if p["success"]]) - yield_before
                scans.append({"segmentation_ms": segmentation_ms, "points": len(scan.points_sensor),
                              "estimates": len(result.pellets),
                              "false_positives": sum(t is None for t in scored.truth_of),
                              "position_mm": scored.position_mm, "axis_deg": scored.axis_deg,
                              "visible": scored.visible, "localized": scored.localized, "picked": scan_yield,
                              "timings_ms": result.timings_ms})
                progress(f"scan {len(scans)}: {len(result.pellets)} pellets found, {scan_yield} picked, "
                         f"{len(cell.bin_pellets())} left")
                if policy.shake_after(scan_yield) and cell.bin_pellets():
                    cell.shake(rng)
                    disturbance.rebase(_camera_frame(cell.photo(rng), head))
                    policy.reset()
            left = len(cell.bin_pellets())
        return {"initial": initial, "left": left, "scans": scans, "picks": picks, "skipped": skipped,
                "calibration": {"projection_error_mm": head.projection_error_mm,
                                "camera_error_mm": head.camera_error_mm, "laser_error_mm": head.laser_error_mm}}

    def metrics(self, episodes: list[dict]) -> dict[str, float]:
        """The flat metrics of finished episodes (``metrics.json``), with the papers' definitions."""
        scans = [s for e in episodes for s in e["scans"]]
        picks = [p for e in episodes for p in e["picks"]]
        visible = sum(s["visible"] for s in scans)
        estimates = sum(s["estimates"] for s in scans)
        position = [v for s in scans for v in s["position_mm"]]
        axis = [v for s in scans for v in s["axis_deg"]]
        return {
            "visible_localized_fraction": sum(s["localized"] for s in scans) / visible if visible else float("nan"),
            "position_error_mm_median": float(np.median(position)) if position else float("nan"),
            "axis_error_deg_median": float(np.median(axis)) if axis else float("nan"),
            "false_positive_rate": sum(s["false_positives"] for s in scans) / estimates if estimates else float("nan"),
            "scan_segmentation_ms_median": float(np.median([s["segmentation_ms"] for s in scans])),
            # The first scan of each bin sees the whole heap: the "all pellets" case.
            "scan_segmentation_ms_full_heap": float(np.median([e["scans"][0]["segmentation_ms"] for e in episodes])),
            "pick_success_rate": float(np.mean([p["success"] for p in picks])) if picks else float("nan"),
            "picks_attempted": len(picks),
            "picks_per_scan_mean": float(np.mean([s["picked"] for s in scans])),
            "bin_cleared_fraction": (sum(e["initial"] - e["left"] for e in episodes)
                                     / sum(e["initial"] for e in episodes)),
            "calibration_projection_error_mm": episodes[0]["calibration"]["projection_error_mm"],
            "scans": len(scans),
        }

    def headline(self, metrics: dict[str, float]) -> list[Headline]:
        """(metric key, target and paper figure) rows of the printed results table."""
        return [
            ("visible_localized_fraction", Target(">=", 0.90), "within 2 mm and 5 deg  [paper: 0.70]"),
            ("position_error_mm_median", None, "matched pellets, center"),
            ("axis_error_deg_median", None, "matched pellets"),
            ("false_positive_rate", None, "estimates matching no pellet"),
            ("scan_segmentation_ms_median", None, "every scan, one thread (later scans see few pellets)"),
            ("scan_segmentation_ms_full_heap", Target("<=", 300, "ms"),
             "first scan of a bin, one thread  [paper: 300 ms per pellet]"),
            ("pick_success_rate", Target(">=", 0.97), "over >= 1000 picks  [paper: 0.93 over 1200]"),
            ("picks_attempted", None, ""),
            ("picks_per_scan_mean", Target(">=", 5), ""),
            ("bin_cleared_fraction", Target(">=", 0.98), ""),
            ("calibration_projection_error_mm", Target("<=", 1.2, "mm"), "[paper: 1.2 mm]"),
            ("scans", None, ""),
        ]

    def write_report(self, report: Report, episodes: list[dict], metrics: dict[str, float]) -> None:
        """The scenario's sections of ``report.md``: tables beside the paper's, and plots."""
        report.heading("Localisation (every scan, against the heap at scan time)")
        scans = [s for e in episodes for s in e["scans"]]
        position = [v for s in scans for v in s["position_mm"]]
        axis = [v for s in scans for v in s["axis_deg"]]
        report.table(["measure", "here", "paper"], [
            ["visible pellets localized (2 mm, 5 deg)", metrics["visible_localized_fraction"],
             PAPER["visible_localized_fraction"]],
            ["position error, median / p95 (mm)", f"{np.median(position):.2f} / {np.percentile(position, 95):.2f}"
             if position else "-", "-"],
            ["axis error, median / p95 (deg)", f"{np.median(axis):.2f} / {np.percentile(axis, 95):.2f}"
             if axis else "-", "-"],
            ["false positive rate", metrics["false_positive_rate"], "-"],
            ["segmentation + pose per scan, median (ms)", metrics["scan_segmentation_ms_median"],
             "300 per pellet"]])
        stages: dict[str, list[float]] = {}
        for scan in scans:
            for stage, ms in scan["timings_ms"].items():
                stages.setdefault(stage, []).append(ms)
        report.timing_plot("stages", stages, "Per-scan stage times (one thread)", warmup=0,
                           warmup_note="An untimed run of each bin's first scan loads numba's and Open3D's code "
                                       "before it is timed.")
        report.heading("Picking (Section V-B)")
        picks = [p for e in episodes for p in e["picks"]]
        causes: dict[str, int] = {}
        for pick in picks:
            causes[pick["cause"]] = causes.get(pick["cause"], 0) + 1
        rows = [[cause, count, f"{100.0 * count / len(picks):.1f} %", PAPER_OUTCOMES.get(cause, "-")]
                for cause, count in sorted(causes.items(), key=lambda item: -item[1])]
        report.table(["pick outcome", "picks", "share", "paper (1200 picks)"], rows)
        skipped: dict[str, int] = {}
        for episode in episodes:
            for reason, count in episode["skipped"].items():
                skipped[reason] = skipped.get(reason, 0) + count
        report.table(["candidate skipped (waits for a later scan or a shake)", "count"],
                     sorted(skipped.items(), key=lambda item: -item[1]))
        report.table(["measure", "here", "paper"], [
            ["pick success rate", metrics["pick_success_rate"], PAPER["pick_success_rate"]],
            ["picks attempted", metrics["picks_attempted"], 1200],
            ["picks per scan", metrics["picks_per_scan_mean"], "several (disturbance detection)"],
            ["bin cleared", metrics["bin_cleared_fraction"], "-"],
            ["cycle time per pick, mean (simulated s)",
             float(np.mean([p["cycle_s"] for p in picks])) if picks else "-", "-"],
            ["calibration projection error (mm)", metrics["calibration_projection_error_mm"],
             PAPER["calibration_projection_error_mm"]]])


# A scan holds some 10^5 points; every k-th of them keeps a recording of a bin small.
RECORDED_SCAN_POINTS = 20000


def _record(recorder: Recorder, seconds: float, scan_index: int, photo: RGBDFrame, scan: RangeScan, pellets,
            truth) -> None:
    """A scan: the photo with its camera model, the scan's points (world frame, thinned to
    about :data:`RECORDED_SCAN_POINTS`), the pellets' estimated and true centers."""
    if not recorder.enabled:
        return
    recorder.set_time(seconds, frame=scan_index)
    recorder.rgbd("world/camera", photo)
    points = scan.points_world()
    recorder.points("world/scan", points[::max(1, len(points) // RECORDED_SCAN_POINTS)], radius=0.0005)
    recorder.points("world/estimate/pellets", np.array([p.center for p in pellets]), radius=0.003,
                    labels=[f"{p.surface} {p.status}" for p in pellets])
    recorder.truth_points("world/truth/pellets", np.array([p.center for p in truth]), ["pellet"] * len(truth))


def _range_scan(scan, head: HeadCalibration) -> RangeScan:
    """The cell's scan (``PelletScan``) as the pipeline takes it: each point in its profile's
    laser frame, posed by the arm's kinematics and the estimated laser mount."""
    return RangeScan(scan.points_laser, scan.T_world_flange[scan.profile_index] @ head.T_flange_laser, scan.stamp)


def _camera_frame(photo, head: HeadCalibration) -> RGBDFrame:
    """The cell's photo (``PelletPhoto``) as the pipeline and the disturbance monitor take it:
    colour only, posed by the arm's kinematics and the estimated camera mount."""
    return RGBDFrame(photo.color, None, head.intrinsics, photo.stamp, T_world_camera=photo.T_world_flange
                     @ head.T_flange_camera)


def _aim_errors(estimate, target) -> dict[str, float]:
    """The estimate against the truth at scan time (the report's diagnostics, not the robot's):
    center and axis errors, and how far the pick line passes from the true axis (a side's seal
    and tilt depend on it)."""
    if target is None:
        return {"center_error_mm": float("nan"), "axis_error_deg": float("nan"), "aim_offset_mm": float("nan")}
    offset = estimate.surface_point - target.center
    normal = estimate.approach_normal / np.linalg.norm(estimate.approach_normal)
    across = np.cross(normal, target.axis)
    if np.linalg.norm(across) > 0.5:  # a side: the pick line's closest approach to the true axis
        aim = abs(float(offset @ across)) / float(np.linalg.norm(across))
    else:  # a face: the pick point's distance from the face's center, across the axis
        aim = float(np.linalg.norm(offset - (offset @ target.axis) * target.axis))
    return {"center_error_mm": float(np.linalg.norm(estimate.center - target.center) * 1e3),
            "axis_error_deg": float(np.degrees(angle_between(estimate.axis, target.axis, undirected=True))),
            "aim_offset_mm": aim * 1e3}


def _cause(outcome, target, estimate, moved_before_mm: float) -> str:
    """The failure cause as Section V-B counts them ("ok" for a success): "disturbance" when an
    earlier pick of the scan had moved the target more than 2 mm and the detection missed it."""
    if outcome.success:
        return "ok"
    if target is None:
        return "segmentation"
    if moved_before_mm > 2.0:
        return "disturbance"
    facing_top = abs(float(np.dot(estimate.approach_normal, target.axis))) > np.cos(np.radians(30.0))
    if (estimate.surface == "flat") != facing_top:
        return "surface misclassified"
    return outcome.cause.split(":")[0]
