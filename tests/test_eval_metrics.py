import numpy as np

from manipercept.core.se3 import angle_between, make_T, pose_error, rotation_from_axis_angle
from manipercept.core.timing import StageTimer
from manipercept.eval.metrics import per_axis_error, rmse


def test_per_axis_error_signs_and_3d():
    truth = np.zeros((4, 3))
    estimate = np.array([[0.01, 0, 0], [0.03, 0, 0], [0, -0.02, 0], [0, 0, 0.04]])
    stats = per_axis_error(estimate, truth)
    assert np.isclose(stats["x"]["mean"], 0.01) and np.isclose(stats["y"]["min"], -0.02)
    assert np.isclose(stats["3d"]["max"], 0.04) and np.isclose(stats["3d"]["mean"], 0.025)


def test_rmse_and_angles():
    assert np.isclose(rmse(np.array([[3.0, 4.0], [0, 0]]), np.zeros((2, 2))), np.sqrt(12.5))
    assert np.isclose(angle_between([1, 0, 0], [0, 1, 0]), np.pi / 2)
    assert np.isclose(angle_between([1, 0, 0], [-1, 1e-4, 0], undirected=True), 1e-4, rtol=1e-3)
    tiny = 1e-7
    assert np.isclose(angle_between([1, 0, 0], [np.cos(tiny), np.sin(tiny), 0]), tiny, rtol=1e-3)


def test_pose_error_in_metres_and_radians():
    T_true = make_T(t=[1, 2, 3])
    T_est = make_T(rotation_from_axis_angle([0, 0, 1], np.radians(2.0)), [1.003, 2, 3.004])
    metres, radians = pose_error(T_est, T_true)
    assert np.isclose(metres, 0.005) and np.isclose(radians, np.radians(2.0))


def test_stage_timer_collects_statistics():
    timer = StageTimer()
    for _ in range(3):
        with timer.stage("segment"):
            sum(range(1000))
    timer.add("segment", 5.0)
    stats = timer.stats()["segment"]
    assert stats["count"] == 4 and stats["max"] >= 5.0 and stats["min"] >= 0
