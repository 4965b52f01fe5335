"""Fixed-rate scheduling figures, the dt rule, and the loop watchdog.

- ``LoopClock``: absolute deadlines ``t0 + k * period`` (no drift); when a tick starts more than
  one period late, the missed deadlines are counted as overruns and skipped, never caught up
  in a burst. Keeps the period jitter and the state age of recent ticks for ``status``.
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


def p99(values: "collections.deque[float] | list[float]") -> float:
    if not values:
        return math.nan
    s = sorted(values)
    return s[min(len(s) - 1, int(math.ceil(0.99 * len(s))) - 1)]


class LoopClock:
    """Deadlines for a fixed-rate loop; pure apart from the ``now`` values it is given."""

    def __init__(self, rate_hz: float, t0: float, window: int = 1000) -> None:
        self.period_s = 1.0 / rate_hz
        self.t0 = t0
        self.k = 0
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

    def woke(self, now: float) -> None:
        """Record a wake-up at ``now`` for the current deadline, then advance to the next one."""
        late = now - self.deadline
        self.jitter_s.append(late)
        self.ticks += 1
        self.k += 1
        if late > self.period_s:
            missed = int(late // self.period_s)
            self.overruns += missed
            self.k += missed  # skip, do not burst to catch up

    def figures(self) -> dict[str, float]:
        return {
            "rate_hz": 1.0 / self.period_s,
            "ticks": self.ticks,
            "overruns": self.overruns,
            "jitter_p99_ms": p99(self.jitter_s) * 1e3,
            "state_age_p99_ms": p99(self.state_age_s) * 1e3,
            "state_age_last_ms": (self.state_age_s[-1] * 1e3) if self.state_age_s else math.nan,
            "compute_p99_ms": p99(self.compute_s) * 1e3,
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

    def take(self) -> float | None:
        """The stall to report (once), from the loop."""
        with self._lock:
            t, self.tripped_s = self.tripped_s, None
        return t

    def _run(self) -> None:
        latched = False
        while not self._stop.wait(self._poll_s):
            silent = time.monotonic() - self._last
            if silent <= self.stall_s:
                latched = False
                continue
            if latched or not self._armed():
                continue
            latched = True
            with self._lock:
                self.tripped_s = silent
                self.trips += 1
            try:
                self._on_stall(silent)
            except Exception:  # the watchdog must survive whatever the callback does
                pass
