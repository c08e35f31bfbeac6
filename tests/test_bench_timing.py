"""The benchmarks' one timing loop: warm-up, interleaving, self-timed sides."""

from __future__ import annotations

import time

from manipercept.bench.timing import time_interleaved


def test_sides_alternate_after_one_warm_up_call_each():
    calls = []
    result = time_interleaved(lambda: calls.append("ours"), lambda: calls.append("baseline"), repeats=3)
    assert calls == ["ours", "baseline"] * 4
    assert result["ours_ms"]["median"] >= 0.0 and result["baseline_ms"]["median"] >= 0.0


def test_self_timed_sides_report_their_own_milliseconds():
    ours = iter([100.0, 2.0, 4.0, 3.0])  # the first (warm-up) is not counted
    baseline = iter([100.0, 9.0, 6.0, 12.0])
    result = time_interleaved(lambda: next(ours), lambda: next(baseline), repeats=3, self_timed=True)
    assert result["ours_ms"]["median"] == 3.0
    assert result["baseline_ms"]["median"] == 9.0
    assert result["speedup"] == 3.0


def test_wall_time_is_measured_when_the_sides_do_not_time_themselves():
    result = time_interleaved(lambda: time.sleep(0.002), lambda: time.sleep(0.02), repeats=2)
    assert 2.0 <= result["ours_ms"]["median"] < result["baseline_ms"]["median"]
    assert result["baseline_ms"]["median"] >= 20.0
    assert result["speedup"] > 1.0
