"""Fixed-rate scheduling figures, the dt rule, and the loop watchdog.

- ``LoopClock``: absolute deadlines ``t0 + k * period`` (no drift); when a tick starts more than
  one period late, the missed deadlines are counted as overruns and skipped, never caught up
  in a burst. Keeps the period jitter and the state age of recent ticks for ``status``.
- ``phase_shift``: where to move the deadlines so a tick comes just after the position
  sample instead of up to a period after it (the phase lock, below).
- ``control_dt``: dt from the estimate's own timestamps, clamped like PX4 (2-40 ms).
- ``Watchdog``: a thread, not an asyncio task, because it must act while the event loop is
  blocked: MAVSDK keeps re-sending the last setpoint at 20 Hz by itself, so a stalled loop
  would otherwise leave the vehicle flying a stale attitude with PX4's offboard-loss timeout
  never firing. On a stall it stops the stream at once (the vehicle goes to Hold) and reports
  the stall to the loop, whose supervisor then stays in failsafe (no silent re-take).
"""

from __future__ import annotations

import collections
import math
import threading
import time
from typing import Callable

DT_MIN_S = 0.002
DT_MAX_S = 0.040


def control_dt(t_est_s: float, t_prev_s: float | None, period_s: float) -> float:
    """dt for the control law: estimate time since the last run, clamped to [2, 40] ms.

    Without a previous run, or when the timestamp did not advance (no new sample, or a vehicle
    clock reset), the tick period stands in.
    """
    if t_prev_s is None or not math.isfinite(t_est_s) or not math.isfinite(t_prev_s) or t_est_s <= t_prev_s:
        dt = period_s
    else:
        dt = t_est_s - t_prev_s
    return min(DT_MAX_S, max(DT_MIN_S, dt))


def pct(values: "collections.deque[float] | list[float]", q: float) -> float:
    """The q-th percentile (nearest rank), NaN for no values."""
    if not values:
        return math.nan
    s = sorted(values)
    return s[max(0, min(len(s) - 1, int(math.ceil(q / 100.0 * len(s))) - 1))]


def p99(values: "collections.deque[float] | list[float]") -> float:
    return pct(values, 99.0)


LOCK_MARGIN_S = 0.0005  # after the latest arrival (the 0.5 % latest are already left out): a sample that misses the deadline waits a whole period
LOCK_SLEW_S = 0.0001  # per tick: the period changes by at most 1 % while the phase moves
LOCK_MIN_GAP = 0.4  # arrivals must leave this fraction of the period empty to lock at all
LOCK_DEADBAND_S = 0.0002
# Sample-triggered: the deadline after a sample is one period plus this after its arrival. PX4 sends
# ODOMETRY with the first EKF2 estimate at or after each due time (an 8 ms grid), so a sample may
# come up to 8 ms after its period (16 ms apart at 100 Hz): 9 ms more, and no deadline tick falls
# between samples that are merely on EKF2's grid.
SAMPLE_LATE_S = 0.009


def phase_shift(arrivals: "list[float]", t0: float, period_s: float, margin_s: float = LOCK_MARGIN_S,
                tail: float = 0.005) -> float | None:
    """How far to move the deadlines ``t0 + k * period`` so that they fall ``margin_s`` after
    the latest sample arrival of the cycle, or None when the arrivals do not lock to the period.

    The samples come from the vehicle's own clock (PX4 sends ODOMETRY from its mavlink thread,
    on a 4 ms estimator grid), so their phase against our period is steady but arbitrary, and a
    clocked loop makes each sample wait up to a whole period (state age p99 12.6 ms at 100 Hz).
    The arrival phases form a cluster (PX4's 8/12 ms pattern at 100 Hz gives two points 2 ms
    apart); the cluster's end is the point before the largest empty arc of the circle. The last
    ``tail`` of the arrivals (transport outliers) is ignored. When the vehicle's rate is not
    the loop's (ODOMETRY at 30 Hz, loop at 100 Hz) the phases fill the circle and nothing moves.
    """
    if len(arrivals) < 20 or period_s <= 0:
        return None
    ph = sorted((a - t0) % period_s for a in arrivals)
    n = len(ph)
    gaps = [ph[i + 1] - ph[i] for i in range(n - 1)] + [ph[0] + period_s - ph[-1]]
    g = max(range(n), key=gaps.__getitem__)
    if gaps[g] < LOCK_MIN_GAP * period_s:
        return None
    # the cluster in arrival order: starts after the gap, ends at index g
    cluster = [(ph[(g + 1 + i) % n] - ph[(g + 1) % n]) % period_s for i in range(n)]
    end = cluster[min(n - 1, int(math.ceil((1.0 - tail) * n)) - 1)]
    target = (ph[(g + 1) % n] + end + margin_s) % period_s
    return target - period_s if target > period_s / 2 else target


class LoopClock:
    """Deadlines for a fixed-rate loop; pure apart from the ``now`` values it is given.

    With ``lock`` the phase of the deadlines follows the position samples' arrivals (fed with
    ``arrived``): every ``lock_every`` ticks ``phase_shift`` is recomputed over the recent
    arrivals, and the deadlines move towards it by at most ``LOCK_SLEW_S`` per tick, so the
    period itself never changes by more than 1 %. The rate is the configured one either way.
    """

    def __init__(self, rate_hz: float, t0: float, window: int = 1000, lock: bool = False, lock_every: int = 50,
                 arrivals: "collections.deque[float] | None" = None, sample_triggered: bool = False) -> None:
        self.period_s = 1.0 / rate_hz
        self.t0 = t0
        self.k = 0
        # Sample-triggered (PX4's mc_pos_control runs on each new estimate): a tick runs as soon as a
        # new position sample has arrived (``sampled``); the deadline is then one period plus
        # SAMPLE_LATE_S after that arrival, and from there every period (``woke``) while samples stay missing. The
        # vehicle's clock does not run at ours (PX4 SITL: 0.99 of the host's) and EKF2 puts its
        # samples on an 8 ms grid (16/24 ms apart at 50 Hz), so a grid on our clock slides through
        # them and a sample waits up to a whole period; a sample-triggered tick waits for nothing.
        self.sample_triggered = sample_triggered
        self.seen_count = 0  # samples stored by the vehicle when the last one was taken
        self.sample_ticks = 0
        self.deadline_ticks = 0
        self.wake_s: collections.deque[float] = collections.deque(maxlen=window)  # sample arrival -> tick start
        self.lock = lock and not sample_triggered
        self.lock_every = lock_every
        # the vehicle's position-sample arrival times (host monotonic), appended by its thread
        self.arrivals: collections.deque[float] = arrivals if arrivals is not None else collections.deque(maxlen=400)
        self.phase_todo_s = 0.0
        self.phase_moved_s = 0.0  # total, for status
        self.locked = False
        self.ticks = 0
        self.overruns = 0
        self.jitter_s: collections.deque[float] = collections.deque(maxlen=window)
        self.state_age_s: collections.deque[float] = collections.deque(maxlen=window)
        self.compute_s: collections.deque[float] = collections.deque(maxlen=window)

    @property
    def deadline(self) -> float:
        return self.t0 + self.k * self.period_s

    def set_rate(self, rate_hz: float, now: float) -> None:
        self.period_s = 1.0 / rate_hz
        self.t0, self.k = now, 0
        self.phase_todo_s = 0.0

    def restart(self, now: float, sample_count: int | None = None) -> None:
        """Deadlines from ``now`` on (the loop was idle): the first one period away, none missed;
        samples up to ``sample_count`` count as taken."""
        self.t0, self.k = now, 1
        self.phase_todo_s = 0.0
        if sample_count is not None:
            self.seen_count = sample_count

    def arrived(self, t: float) -> None:
        """A position sample arrived at ``t`` (any thread: deque appends are atomic)."""
        self.arrivals.append(t)

    def sampled(self, now: float, arrival: float) -> None:
        """A tick at ``now`` for a new sample that arrived at ``arrival``: the next deadline is a
        period and SAMPLE_LATE_S after the arrival (a missing sample is noticed then)."""
        self.wake_s.append(now - arrival)
        self.ticks += 1
        self.sample_ticks += 1
        self.t0, self.k = arrival + self.period_s + SAMPLE_LATE_S, 0

    def due(self, now: float) -> bool:
        return now >= self.deadline

    def poll(self, now: float, sample_count: int, arrival: float) -> str | None:
        """The sample-triggered loop woke at ``now`` (a sample's wake-up or the deadline); the
        vehicle has stored ``sample_count`` samples so far, the newest arrived at ``arrival``.
        Returns "sample" (a new sample: run the law on it now), "deadline" (the deadline passed
        without one: tick anyway, the failsafes see the sample age), or None (a wake-up for a
        sample already taken: sleep on until ``deadline``). Records the figures of each."""
        if sample_count != self.seen_count:
            self.seen_count = sample_count
            self.sampled(now, arrival)
            return "sample"
        if self.due(now):
            self.woke(now)
            return "deadline"
        return None

    def woke(self, now: float) -> None:
        """Record a wake-up at ``now`` for the current deadline, then advance to the next one."""
        late = now - self.deadline
        self.jitter_s.append(late)
        self.ticks += 1
        self.deadline_ticks += 1
        self.k += 1
        if late > self.period_s:
            missed = int(late // self.period_s)
            self.overruns += missed
            self.k += missed  # skip, do not burst to catch up
        if self.lock:
            self._follow_phase()

    def _follow_phase(self) -> None:
        if self.ticks % self.lock_every == 0:
            # only arrivals of the last ~2 s: the vehicle's phase may drift or jump (reboot)
            recent = list(self.arrivals)[-int(2.0 / self.period_s) - 1:]
            shift = phase_shift(recent, self.t0, self.period_s)
            self.locked = shift is not None
            self.phase_todo_s = shift if shift is not None and abs(shift) > LOCK_DEADBAND_S else 0.0
        if self.phase_todo_s:
            step = max(-LOCK_SLEW_S, min(LOCK_SLEW_S, self.phase_todo_s))
            self.t0 += step
            self.phase_todo_s -= step
            self.phase_moved_s += step

    def figures(self) -> dict[str, float]:
        return {
            "rate_hz": 1.0 / self.period_s,
            "ticks": self.ticks,
            "overruns": self.overruns,
            "jitter_p50_ms": pct(self.jitter_s, 50.0) * 1e3,
            "jitter_p99_ms": p99(self.jitter_s) * 1e3,
            "jitter_max_ms": (max(self.jitter_s) * 1e3) if self.jitter_s else math.nan,
            "state_age_p50_ms": pct(self.state_age_s, 50.0) * 1e3,
            "state_age_p99_ms": p99(self.state_age_s) * 1e3,
            "state_age_last_ms": (self.state_age_s[-1] * 1e3) if self.state_age_s else math.nan,
            "compute_p99_ms": p99(self.compute_s) * 1e3,
            "phase_locked": self.locked,
            "phase_moved_ms": self.phase_moved_s * 1e3,
            "sample_triggered": self.sample_triggered,
            "sample_ticks": self.sample_ticks,
            "deadline_ticks": self.deadline_ticks,
            "wake_p50_ms": pct(self.wake_s, 50.0) * 1e3,
            "wake_p99_ms": p99(self.wake_s) * 1e3,
        }


class Watchdog:
    """Trips when ``beat()`` has not been called for ``stall_s`` while ``armed_fn()`` is true."""

    def __init__(self, stall_s: float, on_stall_thread: Callable[[float], None], armed_fn: Callable[[], bool], poll_s: float = 0.01) -> None:
        self.stall_s = stall_s
        self._on_stall = on_stall_thread
        self._armed = armed_fn
        self._poll_s = poll_s
        self._last = time.monotonic()
        self._stop = threading.Event()
        self._wake = threading.Event()  # set by wake(): commanding began
        self.tripped_s: float | None = None  # the stall length, set by the thread; cleared by take()
        self.trips = 0
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name="offboardd-watchdog", daemon=True)

    def start(self) -> None:
        self._last = time.monotonic()
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(1.0)

    def beat(self) -> None:
        self._last = time.monotonic()

    def wake(self) -> None:
        """``armed_fn()`` has become true (commanding began): stop sleeping through the silence."""
        self._wake.set()

    def take(self) -> float | None:
        """The stall to report (once), from the loop."""
        if self.tripped_s is None:  # the common case, without the lock (one attribute read)
            return None
        with self._lock:
            t, self.tripped_s = self.tripped_s, None
        return t

    def _run(self) -> None:
        # Sleep until the moment the loop would be late, not on a fixed poll: each wake-up of a
        # thread costs (a bare 100 Hz wake-up loop is ~2 % of a core on this kind of host), and
        # the deadline is then exact rather than up to one poll late.
        latched = False
        while not self._stop.is_set():
            silent = time.monotonic() - self._last
            if silent <= self.stall_s:
                latched = False
                self._stop.wait(self.stall_s - silent + 0.001)
                continue
            if not latched and not self._armed():
                # Not commanding: nothing to protect, and the loop may tick slowly (standby). Sleep
                # until commanding begins (wake()) instead of polling; re-check now and then.
                self._wake.wait(1.0)
                self._wake.clear()
                continue
            if not latched and self._armed():
                latched = True
                with self._lock:
                    self.tripped_s = silent
                    self.trips += 1
                try:
                    self._on_stall(silent)
                except Exception:  # the watchdog must survive whatever the callback does
                    pass
            self._stop.wait(self._poll_s)  # stalled (or not armed): look again soon
