"""The real-time budget notes of ``orthosis_ros.ros.realtime`` (issue 15 item 8): the kernel's
share for real-time threads, the start-up warning of ``bringup --mode single`` at a rate its
one thread cannot hold, and the measured CPU share at the end of a run.

References: the two /proc files read here directly, the warning's threshold from its own
constants by hand (1.7 ms per tick against 60 % of a core: none at 100 or 250 Hz, one at 500
Hz), and a busy loop for the measured share (``time.process_time`` over the wall clock, taken
around the meter).
"""

from __future__ import annotations

import time

from orthosis_ros.ros import realtime as rt


def test_the_budget_is_the_kernels_runtime_over_its_period() -> None:
    got = rt.rt_runtime_share()
    try:
        runtime = int(open("/proc/sys/kernel/sched_rt_runtime_us").read())
        period = int(open("/proc/sys/kernel/sched_rt_period_us").read())
    except OSError:  # not Linux, or /proc/sys not mounted: nothing to read
        assert got is None
        return
    if runtime < 0:
        assert got is None
    else:
        assert abs(got - runtime / period) < 1e-12


def test_single_mode_is_warned_of_where_its_thread_needs_more_than_the_share() -> None:
    assert rt.SINGLE_MODE_CPU_PER_TICK_S * 250.0 <= rt.MAX_CPU_SHARE  # 0.43 of a core
    assert rt.single_mode_warning(100.0, 10) is None
    assert rt.single_mode_warning(250.0, 10) is None
    line = rt.single_mode_warning(500.0, 10)
    assert line is not None and "\n" not in line
    # the figures: 1.7 ms per tick at 500 Hz is 0.85 of a core, a 2.0 ms period
    assert "0.85 of a core" in line and "2.0 ms period" in line and "--mode loop" in line
    budget = rt.rt_runtime_share()
    if budget is not None:
        assert f"{100 * budget:.0f} %" in line
    assert "time-shared" in rt.single_mode_warning(1000.0, 0)


def test_the_measured_share_is_noted_above_the_limit_only() -> None:
    c0, w0 = time.process_time(), time.monotonic()
    meter = rt.CpuMeter()
    end = time.monotonic() + 0.3
    while time.monotonic() < end:  # one busy thread (its share depends on the machine's load)
        pass
    share = meter.share()
    ref = (time.process_time() - c0) / (time.monotonic() - w0)
    assert 0.0 < share <= 1.05 * len(__import__("os").sched_getaffinity(0))
    assert abs(share - ref) < 0.1 * ref + 0.02
    note = meter.note("a busy loop", limit=share / 2)
    assert note is not None and "a busy loop" in note and "of a core" in note
    assert "\n" not in note
    assert meter.note("a busy loop", limit=10.0) is None
