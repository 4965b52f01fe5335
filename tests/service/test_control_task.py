"""Loop scheduling figures, the dt rule and the watchdog thread."""

from __future__ import annotations

import asyncio
import collections
import math
import sys
import time

import pytest

from daemon.service.control_task import DT_MAX_S, DT_MIN_S, LOCK_MARGIN_S, SAMPLE_LATE_S, LoopClock, Watchdog, control_dt, p99, phase_shift
from daemon.service.timer import DeadlineTimer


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


def _beat_for(wd: Watchdog, n: int, every_s: float) -> tuple[float, float]:
    """Beat n times; the longest gap between beats and the time since the last one, by this
    thread's own clock reads (a busy host may deschedule it: that is a real stall)."""
    last = time.monotonic()
    worst = 0.0
    for _ in range(n):
        now = time.monotonic()
        worst = max(worst, now - last)
        wd.beat()
        last = now
        time.sleep(every_s)
    return worst, time.monotonic() - last


def test_watchdog_trips_once_per_stall_only_when_armed():
    stall_s = 0.3
    tripped: list[float] = []
    armed = [True]
    wd = Watchdog(stall_s, lambda s: tripped.append(s), lambda: armed[0], poll_s=0.005)
    wd.start()
    try:
        # beating: no trip. Judged by the beats' own timestamps: a round in which this thread was
        # itself held up for stall_s (a loaded host) cannot judge "no trip" and is flown again
        for _ in range(5):
            tripped.clear()
            worst, since_last = _beat_for(wd, 100, 0.005)
            n = len(tripped)
            if worst + since_last < stall_s:
                assert n == 0, f"tripped {tripped} while beating at most {worst * 1e3:.0f} ms apart (bound {stall_s} s)"
                break
        else:
            pytest.fail("5 rounds of beating were all held up for the stall bound: cannot judge")
        wd.take()
        # a stall: one trip, reported once to the loop (the wait is bounded: 10 s)
        end = time.monotonic() + 10.0
        while not tripped and time.monotonic() < end:
            time.sleep(0.01)
        assert len(tripped) == 1 and tripped[0] > stall_s, tripped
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


# ---- phase lock -------------------------------------------------------------------------------

def test_phase_shift_puts_the_deadline_just_after_the_latest_arrival_of_the_cycle():
    # PX4's ODOMETRY at 100 Hz from its 4 ms scheduler comes 12/8 ms apart: two phases 2 ms apart
    arr = [k * 0.01 + 0.0063 + (0.002 if k % 2 else 0.0) for k in range(200)]
    shift = phase_shift(arr, 0.0, 0.01, margin_s=0.0003)
    # the later phase is 8.3 ms -> deadlines at 8.6 ms, i.e. -1.4 ms (the shorter way round)
    assert shift == pytest.approx(-0.0014, abs=1e-6)
    # the same cluster across the wrap of the period (9.3 and 1.3 ms): after the 1.3 ms one
    arr = [k * 0.01 + 0.0093 + (0.002 if k % 2 else 0.0) for k in range(200)]
    assert phase_shift(arr, 0.0, 0.01, margin_s=0.0003) == pytest.approx(0.0016, abs=1e-6)


def test_phase_shift_refuses_arrivals_spread_over_the_period():
    arr = [k * (1.0 / 30.0) for k in range(100)]  # ODOMETRY at 30 Hz against a 100 Hz loop
    assert phase_shift(arr, 0.0, 0.01) is None
    assert phase_shift(arr[:5], 0.0, 0.01) is None  # too few to judge


def test_phase_shift_ignores_a_rare_late_outlier():
    arr = [k * 0.01 + 0.004 for k in range(400)]
    arr[100] += 0.005  # one sample 5 ms late (transport)
    assert phase_shift(arr, 0.0, 0.01, margin_s=0.0) == pytest.approx(0.004, abs=1e-9)


def test_locked_clock_moves_its_deadlines_to_the_samples_within_1_percent_per_tick():
    arrivals = collections.deque(maxlen=400)
    c = LoopClock(100.0, t0=0.0, lock=True, lock_every=50, arrivals=arrivals)
    sample_phase = -0.0053
    ages, periods, last = [], [], None
    for k in range(600):
        d = c.deadline
        while len(arrivals) == 0 or arrivals[-1] + 0.01 <= d:  # the vehicle's samples up to now
            arrivals.append((arrivals[-1] + 0.01) if arrivals else sample_phase)
        c.woke(d)
        if last is not None:
            periods.append(d - last)
        last = d
        ages.append(d - arrivals[-1])
    assert max(abs(p - 0.01) for p in periods) <= 0.0001 + 1e-12  # the period moves by 1 % at most
    assert ages[0] == pytest.approx(0.0053)  # before: 5.3 ms old at each tick
    assert all(a == pytest.approx(LOCK_MARGIN_S, abs=2e-4) for a in ages[-100:])  # after: the margin
    assert c.locked and c.ticks == 600


def test_unlocked_clock_keeps_its_grid():
    arrivals = collections.deque([k * 0.01 + 0.0047 for k in range(100)])
    c = LoopClock(100.0, t0=0.0, lock=False, arrivals=arrivals)
    for _ in range(300):
        c.woke(c.deadline)
    assert c.deadline == pytest.approx(3.0) and not c.locked


# ---- the precise timer ------------------------------------------------------------------------

@pytest.mark.parametrize("use_timerfd", [True, False])
def test_deadline_timer_never_wakes_before_the_deadline(use_timerfd):
    async def run() -> list[float]:
        t = DeadlineTimer(use_timerfd)
        try:
            assert t.precise == (use_timerfd and sys.platform.startswith("linux"))
            d = time.monotonic()
            early = []
            for _ in range(50):
                d += 0.002
                await t.sleep_until(d)
                early.append(time.monotonic() - d)
            await t.sleep_until(d - 1.0)  # a deadline in the past returns at once
            return early
        finally:
            t.close()

    lateness = asyncio.run(run())
    assert min(lateness) >= 0.0


def test_deadline_timer_cancelled_wait_leaves_it_usable():
    async def run() -> None:
        t = DeadlineTimer()
        try:
            task = asyncio.ensure_future(t.sleep_until(time.monotonic() + 10.0))
            await asyncio.sleep(0.01)
            task.cancel()
            with pytest.raises(asyncio.CancelledError):
                await task
            d = time.monotonic() + 0.003
            await t.sleep_until(d)
            assert time.monotonic() >= d
        finally:
            t.close()

    asyncio.run(run())


def test_status_figures_percentiles():
    c = LoopClock(100.0, t0=0.0)
    for k in range(100):
        c.woke(c.deadline + (k + 1) * 1e-5)  # 0.01 .. 1.0 ms late
    f = c.figures()
    assert f["jitter_p50_ms"] == pytest.approx(0.5) and f["jitter_p99_ms"] == pytest.approx(0.99)
    assert f["jitter_max_ms"] == pytest.approx(1.0) and math.isnan(f["state_age_p50_ms"])


# ---- sample-triggered ticks, driven with a fake clock -----------------------------------------
def px4_odometry_arrivals(rate_hz: float, seconds: float, clock_rate: float = 0.99, est_period_s: float = 0.008,
                          link_s: float = 0.0004) -> list[tuple[float, float]]:
    """(host arrival, vehicle time) of ODOMETRY as PX4 SITL sends it: due every 1/rate of the
    vehicle's clock, sent with the first EKF2 estimate at or after that (8 ms grid), the vehicle's
    clock running at ``clock_rate`` of the host's (measured 0.988-0.992)."""
    out, due, t_v = [], 0.0, 0.0
    interval = 1.0 / rate_hz
    while t_v < seconds * clock_rate:
        t_v = math.ceil(due / est_period_s - 1e-9) * est_period_s
        out.append((t_v / clock_rate + link_s, t_v))
        due += interval
    return out


def run_sample_triggered(clock: LoopClock, arrivals: list[tuple[float, float]], t_end: float) -> list[tuple[str, float, float]]:
    """Drive ``clock`` the way App._control_loop does, on a fake clock where every wake-up is
    exact: sleep until the deadline or the next arrival, whichever is first. Returns the ticks
    (kind, time, age of the newest sample at that time)."""
    ticks, i, count, newest = [], 0, 0, -math.inf
    now = clock.t0
    clock.restart(now, 0)  # as the loop does when commanding begins
    for _ in range(int(10 * (t_end - now) * clock.period_s ** -1) + 100):  # bounded: a clock that never takes a sample must fail, not hang
        if now >= t_end:
            break
        wake = clock.deadline if clock.seen_count == count else now
        if i < len(arrivals) and arrivals[i][0] <= wake:
            wake = max(now, arrivals[i][0])
        if wake >= t_end:
            break
        now = wake
        while i < len(arrivals) and arrivals[i][0] <= now:
            newest = arrivals[i][0]
            count += 1
            i += 1
        kind = clock.poll(now, count, newest)
        if kind is not None:
            ticks.append((kind, now, now - newest))
    else:
        raise AssertionError(f"the loop did not reach {t_end} s (stuck at {now} s)")
    return ticks


@pytest.mark.parametrize("rate", [50.0, 100.0])
def test_sample_triggered_ticks_on_each_px4_sample_with_no_wait(rate):
    arr = px4_odometry_arrivals(rate, 6.0)
    clock = LoopClock(rate, t0=0.0, sample_triggered=True)
    ticks = run_sample_triggered(clock, arr, arr[-1][0] + 0.001)
    sample = [t for t in ticks if t[0] == "sample"]
    assert len(sample) == len(arr)  # the law runs once per sample
    assert max(age for _, _, age in sample) == 0.0  # and at once, wherever the vehicle's clock is
    # PX4's 16/24 ms (50 Hz) and 8/16 ms (100 Hz) intervals stay inside the deadline: no deadline
    # tick while samples flow, and no overrun
    assert clock.deadline_ticks == 0 and clock.overruns == 0
    assert clock.figures()["sample_ticks"] == len(arr) and clock.figures()["wake_p99_ms"] == 0.0


def test_fixed_grid_on_the_host_clock_slides_through_px4_samples():
    """What the sample trigger fixes (the same arrivals, the loop clocked on the host): the age of
    the newest sample at a tick sweeps the whole period as the 0.99 clock slides by."""
    arr = px4_odometry_arrivals(50.0, 6.0)
    ages, i, newest = [], 0, -math.inf
    clock = LoopClock(50.0, t0=0.0)
    for _ in range(300):
        now = clock.deadline
        while i < len(arr) and arr[i][0] <= now:
            newest = arr[i][0]
            i += 1
        clock.woke(now)
        ages.append(now - newest)
    ages = ages[5:]
    assert max(ages) > 0.015 and sorted(ages)[len(ages) // 2] > 0.005


def test_missing_samples_detected_by_the_fixed_rate_deadline():
    rate = 50.0
    arr = [a for a in px4_odometry_arrivals(rate, 4.0) if not 1.0 <= a[0] < 2.0]  # a second without samples
    clock = LoopClock(rate, t0=0.0, sample_triggered=True)
    ticks = run_sample_triggered(clock, arr, 4.0)
    last_before = max(a for a, _ in arr if a < 1.0)
    dl = [t for _, t, _ in ((k, t, a) for k, t, a in ticks if k == "deadline")]
    # the first deadline tick a period + 9 ms after the last sample, then one every period (not later:
    # the failsafes see the growing sample age at the control rate)
    assert dl[0] == pytest.approx(last_before + 1.0 / rate + SAMPLE_LATE_S)
    gaps = [b - a for a, b in zip(dl, dl[1:])]
    assert max(gaps) == pytest.approx(1.0 / rate) and min(gaps) == pytest.approx(1.0 / rate)
    first_after = min(a for a, _ in arr if a >= 2.0)
    assert dl[-1] < first_after and 48 <= len(dl) <= 51
    # samples back: ticks on them again, no overrun counted for the gap
    assert any(k == "sample" and t == first_after for k, t, _ in ticks) and clock.overruns == 0


def test_sample_wake_for_a_taken_sample_is_no_tick():
    clock = LoopClock(50.0, t0=0.0, sample_triggered=True)
    assert clock.poll(0.001, 1, 0.0005) == "sample"
    assert clock.poll(0.002, 1, 0.0005) is None  # a late wake-up meant for the sample already taken
    assert clock.deadline == pytest.approx(0.0005 + 0.02 + SAMPLE_LATE_S)
    assert clock.poll(0.0296, 1, 0.0005) == "deadline"
    assert clock.deadline == pytest.approx(0.0495)
    clock.restart(5.0, sample_count=7)  # back from idle: nothing missed, old samples taken
    assert clock.deadline == pytest.approx(5.02) and clock.poll(5.001, 7, 4.9) is None and clock.overruns == 0
