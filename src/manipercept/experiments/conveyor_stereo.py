"""conveyor-stereo (seed 003): calibrate the pair, then per episode a cube rides the belt to the
sensor, is located by every method and picked into its class's bin with the best estimate.

Calibration is the cell's, done once per run and rig (the cameras are fixed hardware): a
checkerboard at ``calibration_views`` poses seen by both cameras gives the intrinsics, the pair
and the rectification; the same board lying on the belt at a known fixture pose gives the left
camera's pose in the cell (T_world_left), by solvePnP with the estimated intrinsics. The
pipeline uses only these estimates; the simulator's true rig is used for scoring.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Annotated, Literal

import cv2
import numpy as np

from manipercept.calibrate import StereoCalibration, calibrate_stereo, find_corners
from manipercept.core.config import SEED, ConfigRule, Range
from manipercept.core.records import OrientedBox
from manipercept.core.se3 import apply, invert, make_T, rotation_angle
from manipercept.core.stats import summary
from manipercept.detect.choice import CONVEYOR_MODEL
from manipercept.detect.learned import LearnedDetector
from manipercept.detect.oracle import OracleConfig, OracleDetector
from manipercept.eval.metrics import per_axis_error, rmse
from manipercept.eval.report import Headline, Report, Target
from manipercept.experiments.base import Experiment, once_per_process
from manipercept.pipelines.conveyor_stereo import ConveyorStereoPipeline, ConveyorStereoPipelineConfig
from manipercept.sim.calibration_board import BoardSpec, random_board_poses, render_board
from manipercept.sim.scenarios.conveyor_stereo import (
    CUBE_CLASSES,
    ConveyorCell,
    ConveyorStereoSceneConfig,
    rig_pose,
)
from manipercept.sim.world import World
from manipercept.stereo.locate import LocateConfig
from manipercept.viz.recording import TRUTH_COLOR, Recorder

PAPER = {"position_rmse_mm": 7.94, "estimation_rate": 0.99, "estimate_ms_median": 6174.0,
         "calibration_reprojection_px": 0.0463, "pick_success_rate": 1.0, "cycle_time_s_mean": 221.0}
METHOD_NAMES = {"dense": "region SGBM + cube centroid (ours)", "feature": "Algorithm 1 (features)",
                "block_matching": "Algorithm 2 (block matching)"}


@dataclass(frozen=True)
class ConveyorStereoConfig:
    """Attributes:
    scene: the cell (belt, cubes, rig, arm, bins).
    detector: where the cube's box and mask come from: "oracle" (the truth, with the errors of
        ``oracle``) or "learned" (the built-in conveyor model, ``detect/choice.py:
        CONVEYOR_MODEL``), both on the rectified left image.
    oracle: the oracle detector's errors (boxes and masks from the truth).
    pipeline: position methods.
    board: the calibration checkerboard (squares).
    calibration_views: board poses seen by both cameras.
    calibration_seed: draws the board poses (one calibration per rig and seed).
    max_captures: pairs taken when the detector finds no cube (a real cell retries).
    """

    scene: ConveyorStereoSceneConfig = field(default_factory=ConveyorStereoSceneConfig)
    detector: Literal["oracle", "learned"] = "oracle"
    oracle: OracleConfig = field(default_factory=OracleConfig)
    # The cell's drawing: the belt 0.5 m below the cameras, cubes up to 50 mm, so surfaces lie
    # 0.45-0.5 m away; 5-10 cm of margin each side (change it with scene.rig.camera_height).
    pipeline: ConveyorStereoPipelineConfig = field(
        default_factory=lambda: ConveyorStereoPipelineConfig(palette=dict(CUBE_CLASSES),
                                                             locate=LocateConfig(depth_range_m=(0.40, 0.60))))
    board: BoardSpec = field(default_factory=lambda: BoardSpec(columns=9, rows=7, square=0.025))
    calibration_views: Annotated[int, Range(3, 200)] = 24
    calibration_seed: Annotated[int, SEED] = 11
    max_captures: Annotated[int, Range(1, 100)] = 3

    def __post_init__(self) -> None:
        if not set(self.pipeline.palette) <= set(self.scene.bins):
            raise ConfigRule(("pipeline.palette", "scene.bins"), "every class of pipeline.palette needs a bin "
                             f"in scene.bins, got {', '.join(self.pipeline.palette)} and {', '.join(self.scene.bins)}")


@dataclass(frozen=True)
class CellCalibration:
    """The estimated calibration of a rig and how far it is from the truth."""

    stereo: StereoCalibration
    T_world_left: np.ndarray
    baseline_error_mm: float
    focal_error_px: float
    extrinsic_error_mm: float
    seconds: float


def calibrate_cell(scene: ConveyorStereoSceneConfig, board: BoardSpec, views: int, seed: int) -> CellCalibration:
    """Calibrates the cell's pair from rendered board views and locates it on the belt fixture;
    once per process for the same rig, fixture, board and views."""
    return once_per_process(repr((scene.rig, scene.belt_x, scene.belt_z, board, views, seed)),
                            lambda: _calibrate(scene, board, views, seed))


def _calibrate(scene: ConveyorStereoSceneConfig, board: BoardSpec, views: int, seed: int) -> CellCalibration:
    start = time.perf_counter()
    rng = np.random.default_rng(seed)
    rig = scene.rig
    left, right = rig.intrinsics()
    T_left_right = make_T(rig.R_left_right(), [rig.baseline, 0.0, 0.0])
    T_right_left = invert(T_left_right)
    pairs = []
    for index, T_left_board in enumerate(random_board_poses(rng, views, left, right, T_left_right, board)):
        pairs.append((f"view_{index:02d}", render_board(left, T_left_board, board, rng),
                      render_board(right, T_right_left @ T_left_board, board, rng)))
    stereo = calibrate_stereo(pairs, board)
    # The fixture: the board flat on the belt, centered under the cameras, at a known pose.
    T_world_left_true = rig_pose(scene)  # the simulator puts the rig exactly where the drawing says
    # The board's z axis points away from the camera that sees it (OpenCV's convention): down.
    face_down = np.diag([1.0, -1.0, -1.0])
    T_world_board = make_T(face_down, [scene.belt_x, 0.0, scene.belt_z + 0.001]) @ make_T(
        None, -board.object_points().astype(np.float64).mean(axis=0))
    image = render_board(left, invert(T_world_left_true) @ T_world_board, board, rng)
    corners = find_corners(image, board)
    if corners is None:
        raise RuntimeError("the board on the belt fixture was not found: the camera does not see the belt")
    # A board with an even number of corners per side looks the same turned by 180 degrees, so
    # its corner order can come out reversed; the cell's drawing (the camera looks down, image x
    # along the belt, to some degrees) picks the one of the two poses it matches.
    candidates = []
    for ordered in (corners, corners[::-1].copy()):
        _, rvec, tvec = cv2.solvePnP(board.object_points(), ordered, stereo.K_left, stereo.dist_left)
        candidates.append(T_world_board @ invert(make_T(cv2.Rodrigues(rvec)[0], tvec.reshape(3))))
    design = rig_pose(scene)[:3, :3]
    T_world_left = min(candidates, key=lambda T: rotation_angle(design.T @ T[:3, :3]))
    return CellCalibration(
        stereo=stereo, T_world_left=T_world_left,
        baseline_error_mm=abs(stereo.baseline - rig.baseline) * 1e3,
        focal_error_px=float(abs(stereo.K_left[0, 0] - left.fx)),
        extrinsic_error_mm=float(np.linalg.norm(T_world_left[:3, 3] - T_world_left_true[:3, 3]) * 1e3),
        seconds=time.perf_counter() - start)


class ConveyorStereoExperiment(Experiment):
    """conveyor-stereo (seed 003): the cell's pair calibrated once per run, then per episode cubes located by each
    method and sorted by the arm.
    """

    name = "conveyor-stereo"
    summary = "stereo pick-and-place of cubes on a conveyor (seed 003)"

    def default_config(self) -> ConveyorStereoConfig:
        """The scenario's default configuration (every field documented on its dataclass)."""
        return ConveyorStereoConfig()

    def run_episode(self, config: ConveyorStereoConfig, seed: int, recorder: Recorder, progress) -> dict:
        """One simulated episode of seed ``seed`` through the pipeline; its record is a line of ``episodes.jsonl``."""
        cv2.setNumThreads(1)  # timings are one thread's
        calibration = calibrate_cell(config.scene, config.board, config.calibration_views, config.calibration_seed)
        pipeline = ConveyorStereoPipeline(calibration.stereo, config.pipeline)
        sensor_rng, detector_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
        with World(seed) as world:
            cell = ConveyorCell(world, config.scene)
            cube = cell.spawn_cube(world.rng)
            stopped = cell.run_belt_until_stop()
            T_left_world_true = invert(cell.rig.T_world_left)
            truth_left = apply(T_left_world_true, world.centroid_world(cube.body_id))
            current: dict[str, np.ndarray] = {}
            oracle = OracleDetector(lambda _: (current["mask"], {cube.body_id: "cube"}), detector_rng, config.oracle)
            learned = LearnedDetector(CONVEYOR_MODEL) if config.detector == "learned" else None
            result, captures = None, 0
            detector_ms: list[float] = []
            while (result is None or not result.workpieces) and captures < config.max_captures:
                capture = cell.capture(sensor_rng)
                captures += 1
                if learned is None:
                    assert capture.instance_mask_left is not None  # captured with segmentation
                    # The detector sees the rectified image: its truth is the rectified instance mask.
                    cube_pixels = pipeline.rectifier.rectify_mask(capture.instance_mask_left == cube.body_id)
                    current["mask"] = np.where(cube_pixels, cube.body_id, -1)
                    detections = oracle.detect(capture.frame)
                else:
                    start = time.perf_counter()
                    rectified = pipeline.rectifier.rectify_left_window(
                        capture.frame.left, (0, 0, *pipeline.rectifier.calibration.image_size))
                    detections = learned.detect_image(rectified, "rectified left image")
                    detector_ms.append((time.perf_counter() - start) * 1e3)
                result = pipeline.process(capture.frame, detections)
            assert result is not None, "max_captures must be at least 1"
            estimates = result.workpieces
            # The detection with the best score is the cube (false positives score lower).
            best = max(estimates, key=lambda e: e.detection.score) if estimates else None
            if recorder.enabled and best is not None:
                _record(recorder, world, cube, calibration.T_world_left, pipeline.rectifier, capture.frame, best,
                        estimates)
            row = {"stopped": stopped, "captures": captures, "class_true": cube.cube_class, "edge": cube.edge,
                   "truth_left": truth_left.tolist(), "rectify_ms": result.rectify_ms, "detector": config.detector,
                   "detector_ms": detector_ms, "methods": {}}
            for method in config.pipeline.methods:
                position = None if best is None else best.positions[method]
                row["methods"][method] = {
                    "position": None if position is None else position.tolist(),
                    "reason": "no detection" if best is None else best.reasons[method],
                    "ms": None if best is None else best.times_ms[method]}
            row["class_estimated"] = "" if best is None else best.cube_class
            acting = config.pipeline.methods[0]
            acting_position = None if best is None else best.positions[acting]
            if best is None or acting_position is None:
                row["pick"] = {"success": False, "reason": "no estimate", "cycle_s": None}
            else:
                centroid_world = apply(calibration.T_world_left, acting_position)
                yaw_world = _yaw_world(best.face_direction_left, calibration.T_world_left)
                outcome = cell.pick_and_place(cube, centroid_world, yaw_world, best.cube_class)
                row["pick"] = dataclasses.asdict(outcome)
            progress(f"{cube.cube_class} cube {cube.edge * 1e3:.0f} mm: pick {row['pick']['reason'] or 'ok'}")
        row["calibration"] = {"reprojection_px": calibration.stereo.mean_reprojection_px,
                              "rms_px": calibration.stereo.rms_px,
                              "baseline_error_mm": calibration.baseline_error_mm,
                              "focal_error_px": calibration.focal_error_px,
                              "extrinsic_error_mm": calibration.extrinsic_error_mm,
                              "rejected_views": len(calibration.stereo.rejected_views),
                              "seconds": calibration.seconds}
        return row

    def metrics(self, episodes: list[dict]) -> dict[str, float]:
        """The flat metrics of finished episodes (``metrics.json``), with the papers' definitions."""
        methods = list(episodes[0]["methods"])
        metrics: dict[str, float] = {"episodes": len(episodes)}
        for method in methods:
            errors = _errors_mm(episodes, method)
            suffix = "" if method == methods[0] else f"_{method}"
            metrics[f"position_rmse_mm{suffix}"] = float(np.sqrt(np.mean(np.sum(errors**2, axis=1)))) if len(
                errors) else float("nan")
            metrics[f"estimation_rate{suffix}"] = len(errors) / len(episodes)
        metrics["estimate_ms_median"] = float(np.median(
            [e["rectify_ms"] + e["methods"][methods[0]]["ms"] for e in episodes if e["methods"][methods[0]]["ms"]]))
        calibration = episodes[0]["calibration"]
        metrics["calibration_reprojection_px"] = calibration["reprojection_px"]
        metrics["baseline_error_mm"] = calibration["baseline_error_mm"]
        picks = [e["pick"] for e in episodes]
        metrics["pick_success_rate"] = float(np.mean([p["success"] for p in picks]))
        cycles = [p["cycle_s"] for p in picks if p["success"]]
        metrics["cycle_time_s_mean"] = float(np.mean(cycles)) if cycles else float("nan")
        metrics["class_accuracy"] = float(np.mean([e["class_estimated"] == e["class_true"] for e in episodes]))
        if episodes[0].get("detector") == "learned":  # rectifying the whole left image included
            metrics["detector_time_ms_median"] = float(np.median([ms for e in episodes for ms in e["detector_ms"]]))
        return metrics

    def headline(self, metrics: dict[str, float]) -> list[Headline]:
        """(metric key, target and paper figure) rows of the printed results table."""
        return [
            ("position_rmse_mm", Target("<=", 2.0, "mm"), "3-D  [paper: 7.94 mm]"),
            ("position_rmse_mm_feature", None, "Algorithm 1 here  [paper: 7.94 mm]"),
            ("position_rmse_mm_block_matching", None, "Algorithm 2 here  [paper: no plausible result]"),
            ("estimation_rate", Target(">=", 1.0), "every cube  [paper: 0.99]"),
            ("estimate_ms_median", Target("<=", 150, "ms"), "at 2048x2048, one thread  [paper: 6174 ms]"),
            ("calibration_reprojection_px", Target("<=", 0.1, "px"), "[paper: 0.0463 px]"),
            ("baseline_error_mm", None, "estimated vs true baseline  [paper: 63.5032 +- 0.009 mm]"),
            ("pick_success_rate", Target(">=", 0.99), "[paper: 100/100]"),
            ("cycle_time_s_mean", Target("<=", 15, "s"), "simulated  [paper: 221 s]"),
            ("class_accuracy", None, "bins chosen by colour"),
            *([("detector_time_ms_median", None, "learned detector per capture, with rectifying the left image")]
              if "detector_time_ms_median" in metrics else []),
            ("episodes", None, ""),
        ]

    def write_report(self, report: Report, episodes: list[dict], metrics: dict[str, float]) -> None:
        """The scenario's sections of ``report.md``: tables beside the paper's, and plots."""
        methods = list(episodes[0]["methods"])
        report.heading("Position error per method (left camera frame, mm)")
        report.text("Errors of the cube's centroid: x right, y down, z forward (depth), as Figure 16. "
                    "Algorithms 1 and 2 measure the visible top face, so their Z error is about half an edge "
                    "(the paper's 'estimated depth smaller than actual'); ours fits the top face and adds it back.")
        rows = []
        for method in methods:
            estimates, truths = _positions(episodes, method)
            if not len(estimates):
                rows.append([METHOD_NAMES[method], 0, *["-"] * 13])
                continue
            stats = per_axis_error(estimates * 1e3, truths * 1e3)
            estimate_ms = [e["methods"][method]["ms"] for e in episodes if e["methods"][method]["ms"]]
            rows.append([METHOD_NAMES[method], len(estimates),
                         *(stats[a][k] for a in "xyz" for k in ("mean", "std", "max")),
                         rmse(estimates * 1e3, truths * 1e3),
                         summary(estimate_ms)["median"],
                         *((PAPER["position_rmse_mm"], PAPER["estimate_ms_median"]) if method == "feature"
                           else ("-", "-"))])
        report.table(["method", "cubes", *(f"{a} {k}" for a in "XYZ" for k in ("mean", "std", "max")), "RMSE 3-D",
                      "ms median", "paper RMSE", "paper ms"], rows)
        self._regression_plot(report, episodes, methods)
        report.heading("Calibration")
        calibration = episodes[0]["calibration"]
        report.table(["measure", "here", "paper"], [
            ["mean reprojection error (px)", calibration["reprojection_px"], PAPER["calibration_reprojection_px"]],
            ["stereoCalibrate RMS (px)", calibration["rms_px"], "-"],
            ["baseline error (mm)", calibration["baseline_error_mm"], "0.009 (std. error)"],
            ["left focal length error (px)", calibration["focal_error_px"], "0.09 (std. error)"],
            ["camera position on the belt fixture, error (mm)", calibration["extrinsic_error_mm"], "-"],
            ["rejected views", calibration["rejected_views"], "83 of 120"],
            ["seconds", calibration["seconds"], "-"]])
        report.heading("Pick and place")
        reasons: dict[str, int] = {}
        for episode in episodes:
            reason = episode["pick"]["reason"] or "success"
            reasons[reason] = reasons.get(reason, 0) + 1
        report.table(["outcome", "episodes"], sorted(reasons.items()))
        report.table(["measure", "here", "paper"], [
            ["pick success rate", metrics["pick_success_rate"], PAPER["pick_success_rate"]],
            ["cycle time (simulated s)", metrics["cycle_time_s_mean"], PAPER["cycle_time_s_mean"]],
            ["class accuracy (colour)", metrics["class_accuracy"], "-"],
            ["estimation rate", metrics["estimation_rate"], PAPER["estimation_rate"]]])

    def _regression_plot(self, report: Report, episodes: list[dict], methods: list[str]) -> None:
        """Figure 16: estimated against true X, Y, Z with the least-squares line."""
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, 3, figsize=(13, 4))
        for method in methods:
            estimates, truths = _positions(episodes, method)
            if not len(estimates):
                continue
            for axis, ax in enumerate(axes):
                ax.scatter(truths[:, axis] * 1e3, estimates[:, axis] * 1e3, s=8,
                           label=f"{METHOD_NAMES[method]} (n={len(estimates)})")
                if len(estimates) > 1:
                    slope, intercept = np.polyfit(truths[:, axis], estimates[:, axis], 1)
                    span = np.array([truths[:, axis].min(), truths[:, axis].max()])
                    ax.plot(span * 1e3, (slope * span + intercept) * 1e3, linewidth=1)
        for axis, ax in enumerate(axes):
            ax.set_xlabel(f"true {'XYZ'[axis]} (mm)")
            ax.set_ylabel(f"estimated {'XYZ'[axis]} (mm)")
        axes[0].legend(fontsize=7)
        report.figure("regression", fig, "Estimated against true position (the paper's Figure 16)")


def _record(recorder: Recorder, world: World, cube, T_world_left: np.ndarray, rectifier, frame, best,
            estimates) -> None:
    """The rectified left image with its camera model as calibrated, the cube's position by
    each method (world frame, through the calibration) and its true centroid and box."""
    recorder.set_time(world.time)
    T_world_rectified = T_world_left @ rectifier.T_left_rectleft
    recorder.camera("world/left_rectified", rectifier.intrinsics, T_world_rectified)
    recorder.image("world/left_rectified/image/rgb", rectifier.rectify(frame.left, frame.right)[0])
    recorder.detections("world/left_rectified/image/detections", [e.detection for e in estimates])
    found = {method: position for method, position in best.positions.items() if position is not None}
    recorder.points("world/estimate/cube", apply(T_world_left, np.array(list(found.values())).reshape(-1, 3)),
                    radius=0.004, labels=[METHOD_NAMES[method] for method in found])
    T_world_cube = world.pose(cube.body_id)
    recorder.truth_points("world/truth/cube", world.centroid_world(cube.body_id)[None], [cube.cube_class])
    recorder.boxes("world/truth/cube_box", [OrientedBox(T_world_cube[:3, 3], np.full(3, cube.edge),
                                                        T_world_cube[:3, :3])], [cube.cube_class], colors=TRUTH_COLOR)


def _yaw_world(face_direction_left: np.ndarray | None, T_world_left: np.ndarray) -> float:
    """A face direction in the left camera frame as a yaw about the world's z (0 if unknown)."""
    if face_direction_left is None:
        return 0.0
    direction = T_world_left[:3, :3] @ face_direction_left
    return float(np.arctan2(direction[1], direction[0]))


def _positions(episodes: list[dict], method: str) -> tuple[np.ndarray, np.ndarray]:
    pairs = [(e["methods"][method]["position"], e["truth_left"]) for e in episodes
             if e["methods"][method]["position"] is not None]
    if not pairs:
        return np.empty((0, 3)), np.empty((0, 3))
    estimates, truths = zip(*pairs)
    return np.array(estimates), np.array(truths)


def _errors_mm(episodes: list[dict], method: str) -> np.ndarray:
    estimates, truths = _positions(episodes, method)
    return (estimates - truths) * 1e3
