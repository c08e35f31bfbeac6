import time

from manipercept.core.progress import Progress, duration


def test_progress_says_steps_and_time_left():
    lines: list[str] = []
    progress = Progress(3, "job", lines.append, every_s=0.0)
    assert progress.time_left() == ""  # nothing measured yet
    progress.step("frames")
    assert lines[-1].startswith("[job] 1/3 frames, about ") and lines[-1].endswith(" s left")
    progress.step()
    progress.step()
    assert lines[-1] == "[job] 3/3"  # nothing left to estimate


def test_a_short_job_says_nothing():
    lines: list[str] = []
    progress = Progress(100, "job", lines.append, every_s=3600.0)
    for _ in range(100):
        progress.step()
    assert lines == []


def test_a_long_job_is_quiet_between_intervals_and_says_its_end():
    lines: list[str] = []
    progress = Progress(50, "job", lines.append, every_s=0.05)
    time.sleep(0.06)
    for _ in range(50):
        progress.step()
    assert lines[0].startswith("[job] 1/50, about ") and lines[-1] == "[job] 50/50"
    assert len(lines) == 2


def test_duration_reads_as_people_say_it():
    assert [duration(s) for s in (0.4, 89, 200, 7500)] == ["0 s", "89 s", "3 min 20 s", "2 h 5 min"]
