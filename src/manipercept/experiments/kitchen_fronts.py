"""kitchen-fronts (seed 002): drawers, doors and handles from one RGB-D frame, verified by opening them.

An episode builds a kitchen (``sim/scenarios/kitchen_fronts.py``), renders its views, detects
fronts and handles with the oracle (its errors on), runs :class:`KitchenFrontsPipeline` and
matches each front estimate to the true front behind its detection. Then, for every estimate
matched to a true front, the simulated arm opens that front along the ESTIMATED motion
(``manipulation/opening.py`` plans, ``sim/opening.py`` executes), the joint put back closed
before the next. Fractions count over the true fronts in view (``KitchenView.visible_fronts``),
as the paper's Table 8 counts over the fronts in its sequences. See ``docs/kitchen-fronts.md``.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Literal, cast

import numpy as np

from manipercept.core.records import Detection, FrontEstimate
from manipercept.core.se3 import angle_between
from manipercept.core.stats import summary
from manipercept.core.timing import StageTimer
from manipercept.detect.oracle import OracleConfig, OracleDetector, fixed_truth
from manipercept.errors import InputError
from manipercept.estimate.front_plane import FrontPlaneConfig
from manipercept.eval.matching import match_detections
from manipercept.eval.report import Headline, Report, Target
from manipercept.experiments.base import Experiment, once_per_process
from manipercept.kinematics.articulation import HingeConfig
from manipercept.manipulation.opening import JointKind, MechanismFit, OpeningConfig, plan_opening
from manipercept.pipelines.kitchen_fronts import KitchenFrontsConfig, KitchenFrontsPipeline
from manipercept.sim.noise import DepthNoiseConfig, ImageNoiseConfig
from manipercept.sim.opening import WristConfig, execute_opening
from manipercept.sim.scenarios.kitchen_fronts import FrontTruth, KitchenSceneConfig, KitchenView, simulate_kitchen
from manipercept.viz.recording import Recorder

AXIS_MAX_DEG = 10.0
"""An axis counts as estimated within this direction error (the issue's 10 deg) ..."""

AXIS_MAX_MM = 50.0
"""... and, for a rotation axis, this position error (5 cm)."""

HANDLE_MAX_MM = 50.0
"""A handle counts as estimated within this distance of the true grasp point."""

AXIS_SAMPLES = 11
"""Points along the front's extent at which the rotation axis position error is measured."""

PAPER_TABLE8 = {"prismatic": {"fronts": (31, 32), "axes": (31, 32), "handles": (39, 40)},
                "revolute": {"fronts": (50, 53), "axes": (46, 53), "handles": (50, 53)}}
"""The paper's Table 8: (estimated, total) per class."""

PAPER_TABLE7_MS = {"front": 37.4, "handle": 16.7, "rotation axis": 38.6, "translation axis": 35.4}
"""The paper's Table 7: mean estimation time per object, milliseconds."""

GRASP_TOLERANCE_M = 0.02
"""A grasp holds when its point lies this close to the true handle (its link's bounding box);
farther, the jaws close on the flat front and nothing is pulled (``sim/opening.py`` holds the
front by a constraint wherever the grasp is, so the experiment checks this first)."""

FAILURE_CAUSES = ("missed detection", "wrong class", "no plane", "no handle", "wrong hinge side",
                  "handle near hinge", "cut by the image border", "axis off", "no plan", "missed the handle",
                  "force limit", "stalled", "unreachable", "short")
"""Why a visible front was not opened, first cause that applies, in this order (see ``_cause``)."""


@dataclass(frozen=True)
class KitchenFrontsExperimentConfig:
    """Attributes:
    scene: the kitchen, its extra models and the camera (its noise fields are set from
        ``depth_noise`` / ``image_noise``).
    depth_noise / image_noise: the Kinect-like camera's noise.
    detector: where front and handle boxes and masks come from: "oracle" (the views' instance
        masks, with the errors of ``oracle``).
    oracle: the oracle's errors (jitter, misses, false positives, label confusion, ragged masks).
    pipeline: the per-front estimation. Its hinge pivot lies on the front's outer face
        (``hinge.panel_thickness_m`` 0), where an overlay door's hinge turns in this scene's
        units (``sim/models/cabinets.py`` puts it behind the panel: the pipeline's default);
        the outline is the mask's on-plane pixels, not grown (``plane.outline_grow_px`` 0):
        kitchen fronts stand flush beside each other, so a grown mask runs onto the neighbour
        and moves the hinge edge out (12.6 mm median axis position error with 3 px, 4.9 with 0).
    opening: the plan, force limit and success fraction of the opening; drawers are pulled
        0.2 m (the kitchen's drawers travel up to 0.45 m, of which the fraction needs 0.135).
    wrist: the arm's compliant grasp and where it stands (``sim/opening.ARM_PLACEMENTS``: a
        mobile base with a lift, placed per front from the plan).
    open_fronts: open every matched front with the arm (the closing of the loop; off: only
        the estimation is scored).
    retry_opening: interactive verification (the paper's Conclusions): a pull the force limit
        stops, or that stalls under it, is tried once more along the estimate's first alternative (a door's other hinge
        edge, a drawer's best hinge); ``open_success_rate`` counts both attempts,
        ``open_success_rate_first_attempt`` the first alone.
    """

    scene: KitchenSceneConfig = field(default_factory=KitchenSceneConfig)
    depth_noise: DepthNoiseConfig = field(default_factory=DepthNoiseConfig)
    image_noise: ImageNoiseConfig = field(default_factory=ImageNoiseConfig)
    detector: Literal["oracle"] = "oracle"
    oracle: OracleConfig = field(default_factory=OracleConfig)
    pipeline: KitchenFrontsConfig = field(default_factory=lambda: KitchenFrontsConfig(
        plane=FrontPlaneConfig(outline_grow_px=0), hinge=HingeConfig(panel_thickness_m=0.0)))
    opening: OpeningConfig = field(default_factory=lambda: OpeningConfig(pull_distance=0.2))
    wrist: WristConfig = field(default_factory=WristConfig)
    open_fronts: bool = True
    retry_opening: bool = True


def axis_position_error_mm(truth: FrontTruth, point: np.ndarray, direction: np.ndarray) -> float:
    """Mean distance (mm) from the true axis of the estimated line's points over the front's
    extent along the axis: the points of the estimated line nearest to :data:`AXIS_SAMPLES`
    points of the true axis spread over the front."""
    axis = truth.axis_direction_world / np.linalg.norm(truth.axis_direction_world)
    direction = np.asarray(direction, dtype=np.float64) / np.linalg.norm(direction)
    extent = truth.front_size[1] if abs(float(axis[2])) > 0.7 else truth.front_size[0]
    foot = truth.axis_point_world + ((truth.front_center_world - truth.axis_point_world) @ axis) * axis
    samples = foot + np.outer(np.linspace(-extent / 2, extent / 2, AXIS_SAMPLES), axis)
    on_estimate = point + np.outer((samples - point) @ direction, direction)
    offset = on_estimate - truth.axis_point_world
    across = offset - np.outer(offset @ axis, axis)
    return float(np.mean(np.linalg.norm(across, axis=1)) * 1e3)


class KitchenFrontsExperiment(Experiment):
    """kitchen-fronts (seed 002): fronts, handles and joints per view, each estimate opened by the arm."""

    name = "kitchen-fronts"
    summary = "drawers, doors and handles from one RGB-D frame, opened by an arm (seed 002)"
    derived_keys = {"scene.depth_noise": "depth_noise", "scene.image_noise": "image_noise"}

    def default_config(self) -> KitchenFrontsExperimentConfig:
        """The scenario's default configuration (every field documented on its dataclass)."""
        return KitchenFrontsExperimentConfig()

    def resolve_config(self, config: KitchenFrontsExperimentConfig) -> KitchenFrontsExperimentConfig:
        """The configuration that runs: the scene renders with the experiment's camera noise."""
        scene = dataclasses.replace(config.scene, depth_noise=config.depth_noise, image_noise=config.image_noise)
        return dataclasses.replace(config, scene=scene)

    def run_episode(self, config: KitchenFrontsExperimentConfig, seed: int, recorder: Recorder, progress) -> dict:
        """One kitchen of seed ``seed``: every view estimated and its matched fronts opened."""
        world, scene, views = simulate_kitchen(config.scene, seed)
        detector_rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(3)[2])
        timer = StageTimer()
        pipeline = KitchenFrontsPipeline(config.pipeline, timer)
        rows: list[dict] = []
        false_fronts: list[dict] = []
        frame_ms: list[float] = []
        try:
            for number, view in enumerate(views):
                # One detector rng across the views: its draws follow the views' order.
                oracle = OracleDetector(fixed_truth(view.instance_mask, view.labels), detector_rng, config.oracle)
                detections = oracle.detect(view.frame)
                _compile_once(config.pipeline, view, detections)
                clock = time.perf_counter_ns()
                model = pipeline.run(view.frame, detections)
                frame_ms.append((time.perf_counter_ns() - clock) / 1e6)
                matched = match_detections(detections, view.instance_mask, view.labels)
                view_rows, view_false = _score_view(view, matched, model.fronts)
                for row in view_rows:
                    if config.open_fronts:
                        _open(world, scene, row, config.opening, config.wrist, config.retry_opening)
                    row["cause"] = _cause(row)
                    row.pop("estimate")
                rows += [dict(row, view=number) for row in view_rows]
                false_fronts += [dict(row, view=number) for row in view_false]
                _record(recorder, number, view, detections, model)
                progress(f"view {number + 1}/{len(views)}: {len(view_rows)} fronts in view, "
                         f"{sum(r['opened'] is True for r in view_rows)} opened")
        finally:
            world.close()
        return {"fronts": rows, "false_fronts": false_fronts, "frame_ms": frame_ms,
                "stage_ms": {name: list(values) for name, values in timer.samples_ms.items()}}

    def metrics(self, episodes: list[dict]) -> dict[str, float]:
        """The flat metrics of finished episodes (``metrics.json``); fractions over the fronts in view."""
        rows = [row for episode in episodes for row in episode["fronts"]]
        nan = float("nan")

        def fraction(selected: list[dict], key: str) -> float:
            return sum(bool(row[key]) for row in selected) / len(selected) if selected else nan

        def median(values: list) -> float:
            values = [v for v in values if v is not None]
            return float(np.median(values)) if values else nan

        prismatic = [r for r in rows if r["kind"] == "prismatic"]
        revolute = [r for r in rows if r["kind"] == "revolute"]
        with_handle = [r for r in rows if r["has_handle"]]
        attempts = [r for r in rows if r["opened"] is not None]
        times = [r["estimation_ms"] for r in rows if r["estimated"]]
        return {
            "fronts_in_view": len(rows),
            "fronts_estimated_fraction": fraction(rows, "estimated"),
            "handles_estimated_fraction": fraction(with_handle, "handle_ok"),
            "translation_axes_estimated_fraction": fraction(prismatic, "axis_ok"),
            "rotation_axes_estimated_fraction": fraction(revolute, "axis_ok"),
            "axis_direction_error_deg_median": median([r["axis_direction_error_deg"] for r in rows]),
            "rotation_axis_position_error_mm_median": median([r["axis_position_error_mm"] for r in revolute]),
            "handle_position_error_mm_median": median([r["handle_error_mm"] for r in rows]),
            "hinge_side_correct_fraction": fraction([r for r in revolute if r["hinge_side"] is not None],
                                                    "hinge_side_ok"),
            "open_attempts": len(attempts),
            "open_success_rate": fraction(attempts, "opened"),
            "open_success_rate_first_attempt": fraction(attempts, "opened_first_attempt"),
            "rotation_axes_after_interaction_fraction": fraction(revolute, "axis_ok_after_interaction"),
            "translation_axes_after_opening_fraction": fraction(prismatic, "axis_ok_after_opening"),
            "rotation_axes_after_opening_fraction": fraction(revolute, "axis_ok_after_opening"),
            "axis_after_opening_direction_error_deg_median": median(
                [r["axis_after_opening_direction_error_deg"] for r in rows]),
            "rotation_axis_after_opening_position_error_mm_median": median(
                [r["axis_after_opening_position_error_mm"] for r in revolute]),
            "recovered_fronts": sum(r["estimate_source"] == "recovered" for r in rows),
            "label_conflicts": sum(bool(r["label_conflict"]) for r in rows),
            "opened_of_fronts_in_view": fraction(rows, "opened"),
            "object_estimation_ms_median": median(times),
            "frame_estimation_ms_median": median([t for e in episodes for t in e["frame_ms"]]),
            "false_front_estimates": sum(len(e["false_fronts"]) for e in episodes),
        }

    def headline(self, metrics: dict[str, float]) -> list[Headline]:
        """(metric key, target and paper figure) rows of the printed results table."""
        return [("fronts_estimated_fraction", Target(">=", 0.98), "[paper: 0.969 drawers, 0.943 doors]"),
                ("handles_estimated_fraction", Target(">=", 0.98), "[paper: 0.975 drawers, 0.943 doors]"),
                ("translation_axes_estimated_fraction", Target(">=", 0.98), "[paper: 0.969]"),
                ("rotation_axes_estimated_fraction", Target(">=", 0.95),
                 f"within {AXIS_MAX_DEG:g} deg and {AXIS_MAX_MM:g} mm  [paper: 0.881]"),
                ("axis_direction_error_deg_median", Target("<=", 2.0, "deg"), "[paper: not given]"),
                ("rotation_axis_position_error_mm_median", Target("<=", 10.0, "mm"), "[paper: not given]"),
                ("handle_position_error_mm_median", None, "[paper: not given]"),
                ("hinge_side_correct_fraction", None, "doors with an estimated axis"),
                ("rotation_axes_after_interaction_fraction", None, "the hypothesis that opened the door"),
                ("translation_axes_after_opening_fraction", None, "the line fitted to the pull's trajectory"),
                ("rotation_axes_after_opening_fraction", None, "the circle fitted to the pull's trajectory"),
                ("axis_after_opening_direction_error_deg_median", None, "the fitted axes"),
                ("rotation_axis_after_opening_position_error_mm_median", None, "the fitted circles' axes"),
                ("open_success_rate", Target(">=", 0.95), "of the matched fronts the arm tried, at most 2 "
                 "attempts  [paper: none]"),
                ("open_success_rate_first_attempt", None, "the first attempt alone"),
                ("opened_of_fronts_in_view", None, "misses and skips counted as failures"),
                ("object_estimation_ms_median", Target("<=", 5.0, "ms"), "plane + handle + axis  [paper: 37-39 ms]"),
                ("fronts_in_view", None, ""), ("open_attempts", None, ""),
                ("recovered_fronts", None, "fronts in view recovered from depth around an orphan handle"),
                ("label_conflicts", None, "front classes overridden by strong cues"),
                ("false_front_estimates", None, "estimates on no true front")]

    def write_report(self, report: Report, episodes: list[dict], metrics: dict[str, float]) -> None:
        """Tables 6-8 analogues, failures by cause, per-stage times, each beside the paper's figure."""
        rows = [row for episode in episodes for row in episode["fronts"]]
        false_fronts = [row for episode in episodes for row in episode["false_fronts"]]
        report.text("Counts over the true fronts in view (`visible_fronts`: enough of the front shows and its "
                    "grasp point is in the image), as the paper's Table 8 counts over the fronts of its test "
                    "sequences. A front is estimated when its detection matched it (box IoU >= 0.3) and it got "
                    f"a plane and rectangle; an axis when its kind is right and it lies within {AXIS_MAX_DEG:g} "
                    f"deg (and, rotation, {AXIS_MAX_MM:g} mm); a handle within {HANDLE_MAX_MM:g} mm.")
        report.heading("Table 8: estimated / total per class")
        table = []
        for kind, name in (("prismatic", "translational"), ("revolute", "rotational")):
            selected = [r for r in rows if r["kind"] == kind]
            handles = [r for r in selected if r["has_handle"]]
            for item, key, population in (("fronts", "estimated", selected), ("axes", "axis_ok", selected),
                                          ("handles", "handle_ok", handles)):
                done, total = sum(bool(r[key]) for r in population), len(population)
                paper_done, paper_total = PAPER_TABLE8[kind][item]
                table.append([name, item, f"{done}/{total}", done / total if total else float("nan"),
                              f"{paper_done}/{paper_total}", paper_done / paper_total])
        report.table(["class", "parameters", "ours", "fraction", "paper", "paper fraction"], table)
        report.heading("Table 6: rotation axes, correct and false positive")
        revolute = [r for r in rows if r["kind"] == "revolute"]
        false_axes = sum(r["estimated_kind"] == "revolute" for r in false_fronts) + sum(
            r["estimated_kind"] == "revolute" for r in rows if r["kind"] == "prismatic" and r["estimated"])
        correct = sum(bool(r["axis_ok"]) for r in revolute)
        report.table(["", "correct rotation axes", "of true doors in view", "false positive rotation axes"],
                     [["ours (geometric hinge rule + cues)", correct, len(revolute), false_axes],
                      ["paper, CNN after postprocessing", 191, "—", 7],
                      ["paper, CNN before postprocessing", 249, "—", 136]])
        report.text("False positive: a rotation axis estimated on a detection that is no true door (a false "
                    "positive detection, or a drawer labelled rotational).")
        report.heading("Table 7: estimation time per object (ms, median over fronts)")
        stage = {name: [t for e in episodes for t in e["stage_ms"].get(f"front_{name}", [])]
                 for name in ("plane", "handle", "axis", "total")}
        kinds = {kind: [r["axis_ms"] for r in rows if r["estimated"] and r["estimated_kind"] == kind]
                 for kind in ("revolute", "prismatic")}
        report.table(["stage", "ours median", "ours p95", "n", "paper mean"],
                     [[label, float(np.median(values)) if values else float("nan"),
                       float(np.percentile(values, 95)) if values else float("nan"), len(values), paper]
                      for label, values, paper in (
                          ("front plane + rectangle", stage["plane"], PAPER_TABLE7_MS["front"]),
                          ("handle", stage["handle"], PAPER_TABLE7_MS["handle"]),
                          ("rotation axis", kinds["revolute"], PAPER_TABLE7_MS["rotation axis"]),
                          ("translation axis", kinds["prismatic"], PAPER_TABLE7_MS["translation axis"]),
                          ("per object, all", stage["total"], float("nan")))])
        report.text("Ours: the pipeline's own per-front timings on a machine of 2 cores shared with other jobs "
                    "(numba's kernels compiled before, untimed). Paper: AMD Ryzen 3 3100, per object.")
        report.heading("Failures by cause (fronts in view not opened)")
        causes = [r["cause"] for r in rows if r["cause"] is not None]
        report.table(["cause", "fronts", "share of fronts in view"],
                     [[cause, causes.count(cause), causes.count(cause) / max(len(rows), 1)]
                      for cause in FAILURE_CAUSES if cause in causes])
        report.text("First cause that applies, in this order: the detector missed the front; its label gave "
                    "the wrong joint kind; no plane or rectangle; no handle (no grasp); the hinge on the "
                    "wrong edge (or, where the true handle sits by the hinge, 'handle near hinge', the "
                    "paper's failure case); the axis beyond the tolerances, on a front the image border cuts "
                    "(its hinge edge may be out of view) or not; no opening plan; the grasp point more than "
                    f"{GRASP_TOLERANCE_M * 1e3:g} mm from the true handle; and the "
                    f"opening's own outcome: stopped at the {OpeningConfig().force_limit_n:g} N force limit, "
                    "stalled under it, no IK path, or opened less than the fraction. The paper reports no opening.")
        report.heading("Recovered fronts, label conflicts, interaction")
        recovered = [r for r in rows if r["estimate_source"] == "recovered"]
        conflicts = [r for r in rows if r["label_conflict"]]
        retried = [r for r in rows if r["retried"]]
        report.table(["", "fronts in view", "kind right", "axis within tolerance", "opened"],
                     [[name, len(selected), sum(r["estimated_kind"] == r["kind"] for r in selected),
                       sum(bool(r["axis_ok"]) for r in selected), sum(bool(r["opened"]) for r in selected)]
                      for name, selected in (("recovered from depth (detector missed the front)", recovered),
                                             ("class overridden by a strong cue", conflicts),
                                             ("retried after a stalled pull", retried))])
        report.text("Recovered: around a handle detection no front held, or a handle standing out of a detected "
                    "front's plane outside every detection; kind from the cues. Retried: the first pull stopped at "
                    "the force limit (or stalled under it) and the arm pulled along the estimate's next "
                    "hypothesis (a door's other hinge edge, a drawer's best hinge); 'axis within tolerance' is the "
                    "single-frame estimate's.")
        report.heading("Opening, per class")
        report.table(["class", "attempts", "opened", "rate", "max force median (N)"],
                     [[kind, len(tried), sum(bool(r["opened"]) for r in tried),
                       sum(bool(r["opened"]) for r in tried) / len(tried) if tried else float("nan"),
                       float(np.median(forces)) if forces else float("nan")]
                      for kind in ("prismatic", "revolute")
                      for tried in [[r for r in rows if r["kind"] == kind and r["opened"] is not None]]
                      for forces in [[r["max_force_n"] for r in tried if r["max_force_n"] is not None]]])
        sources = sorted({r["source"] for r in rows})
        if len(sources) > 1:
            report.heading("Per source (generated units, extra models)")
            report.table(["source", "class", "fronts in view", "estimated", "axes", "handles", "opened"],
                         [[source, kind, len(selected), sum(bool(r["estimated"]) for r in selected),
                           sum(bool(r["axis_ok"]) for r in selected),
                           f"{sum(bool(r['handle_ok']) for r in selected)}/{sum(r['has_handle'] for r in selected)}",
                           sum(bool(r["opened"]) for r in selected)]
                          for source in sources for kind in ("prismatic", "revolute")
                          for selected in [[r for r in rows if r["source"] == source and r["kind"] == kind]]
                          if selected])
        report.heading("Errors per class")
        errors = []
        for kind in ("prismatic", "revolute"):
            for key, unit in (("axis_direction_error_deg", "deg"), ("axis_position_error_mm", "mm"),
                              ("handle_error_mm", "mm")):
                values = [r[key] for r in rows if r["kind"] == kind and r[key] is not None]
                if values:
                    s = summary(values)
                    errors.append([kind, f"{key} [{unit}]", len(values), s["median"], s["mean"], s["max"]])
        report.table(["class", "error", "n", "median", "mean", "max"], errors)
        groups = {kind: [r["axis_direction_error_deg"] for r in rows
                         if r["kind"] == kind and r["axis_direction_error_deg"] is not None]
                  for kind in ("prismatic", "revolute")}
        if any(groups.values()):
            report.box_plot("axis_direction_error", {k: v for k, v in groups.items() if v}, "error [deg]",
                            "Axis direction error per class")


def _compile_once(config: KitchenFrontsConfig, view: KitchenView, detections: list[Detection]) -> None:
    """Runs the pipeline once per process, untimed: the first run compiles numba's kernels,
    which is no estimation time."""
    once_per_process("kitchen-fronts compiled", lambda: KitchenFrontsPipeline(config).run(view.frame, detections))


def _score_view(view: KitchenView, matched: list[int | None],
                estimates: list[FrontEstimate]) -> tuple[list[dict], list[dict]]:
    """A row per true front in view (its estimate's errors, or why there is none) and a row per
    front estimate that matched no true front."""
    by_instance = {front.front_instance_id: front for front in view.fronts}
    estimate_of: dict[int, FrontEstimate] = {}
    false_fronts = []
    for estimate in estimates:
        instance = _recovered_instance(view, estimate) if estimate.source == "recovered" else matched[
            estimate.detection]
        if instance in by_instance and instance not in estimate_of:  # detected fronts come first
            estimate_of[instance] = estimate
        else:
            false_fronts.append({"estimated_kind": estimate.kind, "skip_reason": estimate.skip_reason,
                                 "source": estimate.source, "on_instance": instance})
    rows = []
    for front in view.fronts:
        if front.name not in view.visible_fronts:
            continue
        row = _score_front(front, estimate_of.get(front.front_instance_id))
        row["handle_detected"] = front.handle_instance_id is not None and front.handle_instance_id in matched
        pixels = view.instance_mask == front.front_instance_id
        row["cut_by_border"] = bool(pixels[0].any() or pixels[-1].any() or pixels[:, 0].any() or pixels[:, -1].any())
        rows.append(row)
    return rows, false_fronts


def _recovered_instance(view: KitchenView, estimate: FrontEstimate) -> int | None:
    """The true front a recovered estimate lies on (it has no front detection to match): the
    instance at its rectangle's center in the view, or its handle's front there."""
    if estimate.plane_point is None or view.frame.T_world_camera is None:
        return None
    T_camera_world = np.linalg.inv(view.frame.T_world_camera)
    u, v = np.rint(view.frame.intrinsics.project((T_camera_world[:3, :3] @ estimate.plane_point
                                                  + T_camera_world[:3, 3])[None])[0]).astype(int)
    height, width = view.instance_mask.shape
    if not (0 <= u < width and 0 <= v < height):
        return None
    instance = int(view.instance_mask[v, u])
    return view.front_of_handle.get(instance, instance)


def _score_front(truth: FrontTruth, estimate: FrontEstimate | None) -> dict:
    """Errors of one true front's estimate (None: not detected)."""
    row: dict = {"name": truth.name, "kind": truth.kind, "handle_kind": truth.handle_kind,
                 "has_handle": truth.handle_instance_id is not None, "true_hinge_side": truth.hinge_side,
                 "handle_near_hinge": _handle_near_hinge(truth), "detected": estimate is not None,
                 "estimated_kind": None, "skip_reason": None, "estimated": False,
                 "axis_direction_error_deg": None, "axis_position_error_mm": None, "handle_error_mm": None,
                 "axis_ok": False, "handle_ok": False, "hinge_side": None, "hinge_side_ok": None,
                 "estimation_ms": None, "axis_ms": None, "opened": None, "open_reason": None, "opened_fraction": None,
                 "max_force_n": None, "source": truth.source, "estimate_source": None, "label_conflict": None,
                 "opened_first_attempt": None, "retried": False, "axis_ok_after_interaction": False,
                 "axis_after_opening": None, "axis_after_opening_direction_error_deg": None,
                 "axis_after_opening_position_error_mm": None, "axis_ok_after_opening": False,
                 "estimate": estimate}
    if estimate is None:
        return row
    row.update(estimated_kind=estimate.kind, skip_reason=estimate.skip_reason, estimate_source=estimate.source,
               label_conflict=estimate.label_conflict,
               estimated=estimate.plane_point is not None and estimate.axis_point is not None,
               estimation_ms=estimate.timings_ms.get("total"), axis_ms=estimate.timings_ms.get("axis"))
    if estimate.handle_position is not None:
        row["handle_error_mm"] = float(np.linalg.norm(estimate.handle_position - truth.handle_center_world) * 1e3)
        row["handle_ok"] = row["handle_error_mm"] <= HANDLE_MAX_MM
    if (not row["estimated"] or estimate.kind != truth.kind or estimate.axis_point is None
            or estimate.axis_direction is None):
        return row
    direction_deg, position_mm, row["axis_ok"] = _axis_errors(truth, estimate.axis_point, estimate.axis_direction)
    row["axis_direction_error_deg"] = direction_deg
    row["axis_ok_after_interaction"] = row["axis_ok"]
    if truth.kind == "revolute":
        row.update(axis_position_error_mm=position_mm, hinge_side=estimate.hinge_side,
                   hinge_side_ok=estimate.hinge_side == truth.hinge_side)
    return row


def _axis_errors(truth: FrontTruth, point: np.ndarray, direction: np.ndarray) -> tuple[float, float | None, bool]:
    """(direction error deg, rotation axis position error mm or None for a drawer, within the
    tolerances) of an estimated axis of the true front's kind."""
    direction_deg = float(np.degrees(angle_between(direction, truth.axis_direction_world, undirected=True)))
    if truth.kind != "revolute":
        return direction_deg, None, direction_deg <= AXIS_MAX_DEG
    position_mm = axis_position_error_mm(truth, point, direction)
    return direction_deg, position_mm, direction_deg <= AXIS_MAX_DEG and position_mm <= AXIS_MAX_MM


def _handle_near_hinge(truth: FrontTruth) -> bool:
    """Whether a door's handle sits on the hinge's half of the front (the paper's failure case)."""
    if truth.kind != "revolute":
        return False
    axis = truth.axis_direction_world / np.linalg.norm(truth.axis_direction_world)

    def lever(point: np.ndarray) -> float:
        offset = point - truth.axis_point_world
        return float(np.linalg.norm(offset - (offset @ axis) * axis))

    return lever(truth.handle_center_world) < lever(truth.front_center_world)


def _open(world, scene, row: dict, config: OpeningConfig, wrist: WristConfig, retry: bool) -> None:
    """Opens the row's true front along its estimated motion; ``retry``: after a pull stopped by
    the force limit or stalled under it, once more along the estimate's first alternative (interactive
    verification). Records the outcome; the fronts are put back closed after each attempt."""
    estimate = row["estimate"]
    truth = next(front for front in scene.fronts if front.name == row["name"])
    if estimate is not None and estimate.grasp_pose is not None and estimate.axis_point is not None:
        result = _attempt(world, scene, truth, estimate.kind, estimate.axis_point, estimate.axis_direction,
                          estimate, config, wrist)
        row["opened_first_attempt"] = result[0]
        if retry and result[1] in ("force limit", "stalled") and estimate.alternatives:
            # The pull stalled: the robot feels the front resist and tries the next reading.
            other = estimate.alternatives[0]
            result = _attempt(world, scene, truth, other.kind, other.axis_point, other.axis_direction, estimate,
                              config, wrist)
            row["retried"] = True
            if result[0]:  # the interaction tells which hypothesis was right
                row["axis_ok_after_interaction"] = other.kind == truth.kind and _axis_errors(
                    truth, other.axis_point, other.axis_direction)[2]
        row.update(opened=result[0], open_reason=result[1], opened_fraction=result[2], max_force_n=result[3])
        fit = result[4]
        if fit is not None:  # the axis the last pull's trajectory gave (the pull's own estimate)
            row["axis_after_opening"] = (fit.axis_point.tolist(), fit.axis_direction.tolist())
            if fit.kind == truth.kind:
                direction_deg, position_mm, ok = _axis_errors(truth, fit.axis_point, fit.axis_direction)
                row.update(axis_after_opening_direction_error_deg=direction_deg,
                           axis_after_opening_position_error_mm=position_mm, axis_ok_after_opening=ok)
    elif estimate is not None:
        row.update(opened=False, open_reason="no handle" if estimate.axis_point is not None else "no plane")


def _attempt(world, scene, truth: FrontTruth, kind: str, axis_point: np.ndarray, axis_direction: np.ndarray,
             estimate: FrontEstimate, config: OpeningConfig,
             wrist: WristConfig) -> tuple[bool, str, float | None, float | None, MechanismFit | None]:
    """(success, reason, opened fraction, largest force, the mechanism fitted to the handle's
    trajectory) of one pull along the given joint hypothesis (the arm at the first of
    ``wrist.placements`` that reaches the whole plan); the fronts closed after."""
    assert estimate.handle_position is not None and estimate.plane_normal is not None
    assert estimate.grasp_pose is not None
    try:
        plan = plan_opening(cast(JointKind, kind), axis_point, axis_direction, estimate.handle_position,
                            estimate.plane_normal, estimate.grasp_pose, config)
    except InputError:
        return False, "no plan", None, None, None
    if scene.distance_to_handle(world, truth, plan.T_world_grasp[:3, 3]) > GRASP_TOLERANCE_M:
        return False, "missed the handle", None, None, None  # the jaws close on the flat front
    result = execute_opening(world, truth.body_id, truth.joint_index, plan, config, wrist=wrist)
    for front in scene.fronts:  # closed again, the neighbours too (the arm may have bumped them)
        scene.set_joint(world, front, front.limits[0])
    return result.success, result.reason, result.opened_fraction, result.max_force_n, result.fit


def _cause(row: dict) -> str | None:
    """The first reason in :data:`FAILURE_CAUSES` why the row's front was not opened (None: opened,
    or not tried and estimated)."""
    if row["opened"]:
        return None
    if not row["detected"]:
        return "missed detection"
    if row["estimated_kind"] != row["kind"]:
        return "wrong class"
    if not row["estimated"]:
        return "no plane"
    if row["open_reason"] == "no handle":
        return "no handle"
    if row["hinge_side_ok"] is False:
        return "handle near hinge" if row["handle_near_hinge"] else "wrong hinge side"
    if not row["axis_ok"]:
        return "cut by the image border" if row["cut_by_border"] else "axis off"
    return row["open_reason"]


def _record(recorder: Recorder, number: int, view: KitchenView, detections, model) -> None:
    """The view with its camera, instance mask and detections; the environment model's cloud,
    axes and handles; the true handles."""
    if not recorder.enabled:
        return
    recorder.set_time(float(number), frame=number)
    recorder.rgbd("world/camera", view.frame)
    recorder.segmentation("world/camera/image/instances", view.instance_mask + 1)
    recorder.detections("world/camera/image/detections", detections)
    recorder.points("world/estimate/scene", model.scene_points, model.scene_colors, radius=0.003)
    for front in model.fronts:
        if front.axis_point is None:
            continue
        line = front.axis_point + np.outer(np.linspace(-0.4, 0.4, 41), front.axis_direction)
        color = (90, 200, 255) if front.kind == "revolute" else (40, 220, 90)
        recorder.points(f"world/estimate/axis/{front.detection}", line, [color] * len(line), radius=0.004)
    handles = [front.handle_position for front in model.fronts if front.handle_position is not None]
    if handles:
        recorder.points("world/estimate/handles", np.array(handles), radius=0.01)
    shown = [front for front in view.fronts if front.name in view.visible_fronts]
    if shown:
        recorder.truth_points("world/truth/handles", np.array([f.handle_center_world for f in shown]),
                              [f.name for f in shown])
