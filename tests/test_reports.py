"""The printed results table marks missed targets; plots state n=, pick a log axis for errors
spanning decades, draw identical series once and leave timing warm-up out; recordings carry the
camera model and the ground truth (issue 16, "First use")."""

from types import SimpleNamespace

import numpy as np
import pytest

from manipercept.core.camera import CameraIntrinsics
from manipercept.core.records import Detection, ObjectEstimate, OrientedBox, RGBDFrame
from manipercept.core.se3 import make_T
from manipercept.eval.report import Report, Target
from manipercept.experiments.base import headline_table
from manipercept.experiments.tabletop import TabletopExperiment
from manipercept.viz.recording import Recorder


class FakeExperiment:
    name = "fake"

    def headline(self, metrics):
        return [("error_mm", Target("<=", 2.0, "mm"), "[paper: 7.9 mm]"),
                ("rate", Target(">=", 0.9), "within 2 mm"),
                ("empty_rate", Target(">=", 0.9), "nothing measured"),
                ("not_run", Target("<=", 1.5), "variant off"),
                ("frames", None, "")]


def table_rows(metrics):
    lines = headline_table(FakeExperiment(), metrics).splitlines()
    assert lines[0].split() == ["metric", "value", "target", "check", "reference"]
    return {line.split()[0]: line for line in lines[2:]}


def test_headline_table_marks_a_miss_and_an_ok():
    rows = table_rows({"error_mm": 2.5, "rate": 0.95, "empty_rate": None, "frames": 10})
    assert rows["error_mm"].split()[1:5] == ["2.500", "<=", "2", "mm"]
    assert rows["error_mm"].split()[5] == "MISS"
    assert rows["error_mm"].endswith("[paper: 7.9 mm]")  # the reference text stays
    assert rows["rate"].split()[1:5] == ["0.950", ">=", "0.9", "ok"]
    assert rows["empty_rate"].split()[1:5] == ["—", ">=", "0.9", "MISS"]  # null (NaN) measured nothing: a miss
    assert rows["not_run"].split()[1:5] == ["—", "<=", "1.5", "—"]  # not measured in this run
    assert rows["frames"].split() == ["frames", "10", "—"]  # no target


def test_headline_table_flips_at_the_bound():
    assert table_rows({"error_mm": 2.0, "rate": 0.9})["error_mm"].split()[5] == "ok"
    assert table_rows({"error_mm": 2.0, "rate": 0.9})["rate"].split()[4] == "ok"
    assert table_rows({"error_mm": 2.0001, "rate": 0.8999})["rate"].split()[4] == "MISS"
    assert table_rows({"error_mm": float("inf"), "rate": 1.0})["error_mm"].split()[5] == "MISS"
    assert table_rows({"error_mm": float("nan"), "rate": 1.0})["error_mm"].split()[5] == "MISS"


def test_every_scenario_headline_gives_each_row_a_target_or_none():
    from manipercept.experiments import registry

    for experiment in registry().values():
        rows = experiment.headline({})
        assert all(target is None or isinstance(target, Target) for _, target, _ in rows), experiment.name
        assert any(target is not None for _, target, _ in rows), experiment.name


class CapturingReport(Report):
    """A Report that keeps each figure's axes and caption notes before saving it."""

    def __init__(self, out_dir, title="test"):
        super().__init__(out_dir, title)
        self.axes, self.notes = [], []

    def figure(self, name, fig, title, notes=()):
        self.axes.append(fig.axes[0])
        self.notes.append(list(notes))
        super().figure(name, fig, title, notes)


def tick_labels(ax):
    return [label.get_text() for label in ax.get_xticklabels()]


def legend_labels(ax):
    return [text.get_text() for text in ax.get_legend().get_texts()]


def test_box_plot_states_each_groups_sample_count(tmp_path):
    report = CapturingReport(tmp_path)
    report.box_plot("errors", {"mean": [1.0, 2.0, 3.0], "obb": [1.5, 2.5, 3.5, 4.5, 5.5], "none": []}, "mm", "Errors")
    assert tick_labels(report.axes[0]) == ["mean\nn=3", "obb\nn=5"]
    assert report.axes[0].get_yscale() == "linear"
    assert (tmp_path / "plots" / "errors.png").stat().st_size > 0


def test_time_plot_counts_finite_values_and_uses_a_log_axis_for_decades(tmp_path):
    report = CapturingReport(tmp_path)
    t = np.arange(6.0)
    report.time_plot("direction", {"default": (t, [1e-4, 2e-4, np.nan, 1e-4, 3e-4, 1e-4]),
                                   "paper": (t, [0.3, 0.2, 0.1, 0.4, 0.2, 0.1])}, "rad", "Direction error")
    ax = report.axes[0]
    assert legend_labels(ax) == ["default (n=5)", "paper (n=6)"]
    assert ax.get_yscale() == "log"
    assert any("Log axis" in note for note in report.notes[0])
    report.write()
    assert "Log axis: the values span 3.6 decades" in (tmp_path / "report.md").read_text()


def test_a_single_series_near_zero_stays_linear_and_zeros_are_counted_on_a_log_axis(tmp_path):
    report = CapturingReport(tmp_path)
    t = np.arange(4.0)
    report.time_plot("narrow", {"a": (t, [1.0, 2.0, 50.0, 99.0])}, "mm", "Narrow")
    assert report.axes[0].get_yscale() == "linear"
    assert legend_labels(report.axes[0]) == ["a (n=4)"]
    report.box_plot("wide", {"a": [0.0, 1e-3, 1.0]}, "mm", "Wide")
    assert report.axes[1].get_yscale() == "log"
    assert report.notes[1] == ["Log axis: the values span 3.0 decades; 1 value(s) <= 0 are not drawn."]


def test_identical_series_are_drawn_once_under_both_names(tmp_path):
    report = CapturingReport(tmp_path)
    t = np.arange(4.0)
    same = [1.0, np.nan, 3.0, 4.0]
    report.time_plot("twins", {"1 class": (t, same), "3 classes": (t, list(same)), "other": (t, [1.0, 2.0, 3.0, 5.0])},
                     "mm", "Block error")
    ax = report.axes[0]
    assert len(ax.get_lines()) == 2
    assert legend_labels(ax) == ["1 class = 3 classes (n=3)", "other (n=4)"]
    assert report.notes[0] == ["'1 class' and '3 classes' are identical, drawn once."]
    report.box_plot("twin_boxes", {"a": [1.0, 2.0], "b": [1.0, 2.0]}, "mm", "Boxes")
    assert tick_labels(report.axes[1]) == ["a = b\nn=2"]


def test_series_without_values_are_left_out_and_named(tmp_path):
    report = CapturingReport(tmp_path)
    t = np.arange(3.0)
    report.time_plot("direction", {"default": (t, [1.0, 2.0, 3.0]), "paper": (t, [np.nan] * 3)}, "rad", "Direction")
    assert legend_labels(report.axes[0]) == ["default (n=3)"]
    assert report.notes[0] == ["No values: 'paper'."]
    report.box_plot("views", {"straight": [1.0, np.inf, np.nan, 2.0], "neg_iso": []}, "mm", "Per view")
    assert tick_labels(report.axes[1]) == ["straight\nn=2"]
    assert report.notes[1] == ["No values: 'neg_iso'."]
    report.time_plot("nothing", {"paper": (t, [np.nan] * 3)}, "rad", "Nothing")
    report.write()
    assert "*Nothing: no data.*" in (tmp_path / "report.md").read_text()
    assert not (tmp_path / "plots" / "nothing.png").exists()


def test_timing_plot_leaves_out_the_warm_up_and_says_so(tmp_path):
    report = CapturingReport(tmp_path)
    report.timing_plot("frame_time", {"mean": [900.0, 5.0, 6.0, 5.5], "obb": [800.0, 7.0, 8.0]}, "Per frame",
                       warmup_note="It compiles the kernels.")
    ax = report.axes[0]
    assert tick_labels(ax) == ["mean\nn=3", "obb\nn=2"]
    assert ax.get_ylim()[1] < 100  # the 900 ms warm-up is not drawn
    assert report.notes[0] == ["Left out: the first sample of each series (warm-up, up to: mean 900.0 ms, "
                               "obb 800.0 ms). It compiles the kernels."]
    report.timing_plot("no_warmup", {"scan": [5.0, 6.0]}, "Per scan", warmup=0, warmup_note="Timed after a run.")
    assert tick_labels(report.axes[1]) == ["scan\nn=2"]
    assert report.notes[1] == ["No sample is left out. Timed after a run."]


def read_recording(path):
    """{entity path: set of logged component columns} of an .rrd file (rerun's own reader)."""
    reader = pytest.importorskip("rerun.chunk").RrdReader
    columns: dict[str, set[str]] = {}
    for chunk in reader(path).stream():
        columns.setdefault(chunk.entity_path, set()).update(chunk.to_record_batch().schema.names)
    return columns


def small_frame():
    intrinsics = CameraIntrinsics.from_fov(8, 6, np.radians(60.0))
    T_world_camera = make_T(np.eye(3), [0.1, 0.2, 0.9])
    depth = np.full((6, 8), 0.8, dtype=np.float32)
    return RGBDFrame(np.zeros((6, 8, 3), np.uint8), depth, intrinsics, name="000003", T_world_camera=T_world_camera)


def test_a_tabletop_recording_holds_the_camera_model_and_the_truth_beside_the_estimates(tmp_path):
    frame = small_frame()
    capture = SimpleNamespace(instance_mask=np.zeros((6, 8), np.int32))
    box = OrientedBox(np.array([0.0, 0.0, 0.8]), np.array([0.1, 0.1, 0.1]), np.eye(3))
    result = SimpleNamespace(estimates=[ObjectEstimate("box", np.array([0.0, 0.0, 0.8]), 40, obb=box)])
    world = SimpleNamespace(centroid_world=lambda body: np.array([0.1, 0.2, 1.7]))
    detections = [Detection(np.array([1.0, 1.0, 5.0, 4.0]), "box", 0.9)]
    recorder = Recorder(tmp_path / "recording.rrd")
    TabletopExperiment._record(recorder, 1.0, frame, capture, detections, result, world, {7: "box"})
    recorder.close()
    columns = read_recording(tmp_path / "recording.rrd")
    assert {"Pinhole:image_from_camera", "Pinhole:resolution"} <= columns["/world/camera/image"]
    assert {"Transform3D:translation", "Transform3D:mat3x3"} <= columns["/world/camera"]
    assert "EncodedImage:blob" in columns["/world/camera/image/rgb"]  # JPEG
    assert "DepthImage:buffer" in columns["/world/camera/image/depth"]
    assert "Boxes2D:half_sizes" in columns["/world/camera/image/detections"]
    assert "Points3D:positions" in columns["/world/truth/centroids"]
    assert "Points3D:positions" in columns["/world/camera/estimate/centroids"]
    assert "Boxes3D:centers" in columns["/world/camera/estimate/boxes"]


def test_the_pinhole_holds_the_frames_intrinsics_and_pose(tmp_path):
    frame = small_frame()
    recorder = Recorder(tmp_path / "recording.rrd")
    recorder.rgbd("world/camera", frame)
    recorder.close()
    reader = pytest.importorskip("rerun.chunk").RrdReader
    values = {}
    for chunk in reader(tmp_path / "recording.rrd").stream():
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if name.startswith(("Pinhole:", "Transform3D:")):
                values[name] = np.array(batch.column(name).to_pylist()[0], dtype=float).ravel()
    # rerun stores image_from_camera column-major.
    np.testing.assert_allclose(values["Pinhole:image_from_camera"].reshape(3, 3).T, frame.intrinsics.K, rtol=1e-6)
    np.testing.assert_allclose(values["Pinhole:resolution"], [8, 6])
    np.testing.assert_allclose(values["Transform3D:translation"], [0.1, 0.2, 0.9], rtol=1e-6)


def test_a_recorder_without_a_path_records_nothing(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    recorder = Recorder(None)
    assert not recorder.enabled
    frame = small_frame()
    recorder.set_time(1.0, frame=3)
    recorder.rgbd("world/camera", frame)
    recorder.camera("world/camera", frame.intrinsics, None)
    recorder.truth_points("world/truth/centroids", np.zeros((2, 3)), ["a", "b"])
    recorder.boxes("world/truth/boxes", [OrientedBox(np.zeros(3), np.ones(3), np.eye(3))], ["a"])
    recorder.close()
    assert list(tmp_path.iterdir()) == []


def test_rail_block_conveyor_and_pellet_bin_recordings_hold_the_camera_model_and_the_truth(tmp_path):
    from manipercept.core.records import RangeScan
    from manipercept.experiments import conveyor_stereo, pellet_bin, rail_block

    frame = small_frame()
    recorder = Recorder(tmp_path / "recording.rrd")
    record = SimpleNamespace(t=0.5, frame=frame, part_mask=np.full((6, 8), -1), part_labels={0: "block", 1: "rail"},
                             centroids_world={0: np.array([0.6, 0.0, 0.1]), 1: np.array([0.6, 0.1, 0.1])})
    rail_block._record(recorder, record, [], SimpleNamespace(parts=[], motions=[]))
    cube = SimpleNamespace(body_id=3, edge=0.03, cube_class="red")
    world = SimpleNamespace(time=2.0, pose=lambda body: make_T(np.eye(3), [0.4, 0.0, 0.1]),
                            centroid_world=lambda body: np.array([0.4, 0.0, 0.1]))
    rectifier = SimpleNamespace(intrinsics=frame.intrinsics, T_left_rectleft=np.eye(4),
                                rectify=lambda left, right: (left, right))
    best = SimpleNamespace(positions={"dense": np.array([0.0, 0.0, 0.5]), "feature": None})
    conveyor_stereo._record(recorder, world, cube, frame.T_world_camera, rectifier,
                            SimpleNamespace(left=frame.color, right=frame.color), best, [])
    photo = RGBDFrame(frame.color, None, frame.intrinsics, T_world_camera=frame.T_world_camera)
    scan = RangeScan(np.random.default_rng(0).normal(size=(50, 3)), np.eye(4))
    pellets = [SimpleNamespace(center=np.zeros(3), surface="flat", status="qualified")]
    pellet_bin._record(recorder, 3.0, 0, photo, scan, pellets, [SimpleNamespace(center=np.ones(3))])
    recorder.close()
    columns = read_recording(tmp_path / "recording.rrd")
    for camera in ("/world/camera", "/world/left_rectified"):
        assert "Transform3D:translation" in columns[camera]
        assert "Pinhole:image_from_camera" in columns[f"{camera}/image"]
    for truth in ("/world/truth/parts", "/world/truth/cube", "/world/truth/pellets"):
        assert "Points3D:positions" in columns[truth]
    assert "Boxes3D:half_sizes" in columns["/world/truth/cube_box"]
    for estimate in ("/world/estimate/cube", "/world/estimate/pellets"):
        assert "Points3D:positions" in columns[estimate]
    assert "Points3D:positions" in columns["/world/scan"]
