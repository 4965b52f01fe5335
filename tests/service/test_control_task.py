"""Loop scheduling figures, the dt rule and the watchdog thread."""

from __future__ import annotations

import threading
import time

import pytest

from daemon.service.control_task import DT_MAX_S, DT_MIN_S, LoopClock, Watchdog, control_dt, p99


def test_deadlines_do_not_drift():
    c = LoopClock(50.0, t0=10.0)
    for k in range(1000):
        assert c.deadline == pytest.approx(10.0 + k * 0.02)
        c.woke(c.deadline + 0.003)  # always a bit late: lateness is not accumulated
    assert c.deadline == pytest.approx(10.0 + 1000 * 0.02)
    assert c.overruns == 0 and c.figures()["jitter_p99_ms"] == pytest.approx(3.0)


def test_overrun_counted_and_skipped_not_caught_up():
    c = LoopClock(100.0, t0=0.0)
    c.woke(0.0)
    c.woke(0.01 + 0.055)  # 55 ms late: 5 deadlines missed
    assert c.overruns == 5
    assert c.deadline == pytest.approx(0.07)  # the next one in the future, no burst of ticks
    c.woke(0.0705)
    assert c.overruns == 5 and c.ticks == 3


def test_control_dt_from_estimate_timestamps_clamped():
    assert control_dt(1.020, 1.000, 0.02) == pytest.approx(0.020)
    assert control_dt(1.004, 1.000, 0.02) == pytest.approx(0.004)
    assert control_dt(1.0005, 1.000, 0.02) == DT_MIN_S
    assert control_dt(2.0, 1.000, 0.02) == DT_MAX_S
    assert control_dt(1.0, 1.0, 0.01) == pytest.approx(0.01)  # no new sample: the period
    assert control_dt(0.5, 1.0, 0.004) == pytest.approx(0.004)  # vehicle clock went back
    assert control_dt(1.0, None, 0.02) == pytest.approx(0.02)
    assert control_dt(float("nan"), 1.0, 0.02) == pytest.approx(0.02)


def test_p99():
    assert p99([1.0] * 99 + [100.0]) == 1.0
    assert p99([1.0] * 98 + [100.0, 100.0]) == 100.0


def test_watchdog_trips_once_per_stall_only_when_armed():
    tripped = []
    armed = [True]
    wd = Watchdog(0.3, lambda s: tripped.append(s), lambda: armed[0], poll_s=0.005)  # 0.3 s: no false trip on a busy host
    wd.start()
    try:
        # beating: no trip
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            wd.beat()
            time.sleep(0.005)
        assert not tripped
        # a stall: one trip, reported once to the loop
        done = threading.Event()
        while not tripped and not done.wait(0.01):
            pass
        assert len(tripped) == 1 and tripped[0] > 0.3
        time.sleep(0.4)
        assert len(tripped) == 1, "latched until the loop beats again"
        assert wd.take() is not None and wd.take() is None
        # not commanding: a stall is not acted on
        armed[0] = False
        wd.beat()
        time.sleep(0.6)
        assert len(tripped) == 1 and wd.take() is None
    finally:
        wd.stop()
