"""The fault matrix: each row injects one fault into a flying daemon and judges the outcome.

Every row flies the real daemon (``offboardd run``'s App, or the process itself for the signal
and reload rows) against the built-in simulated vehicle over real MAVLink, through
``tests.service.harness`` and ``daemon.sim.testing`` (imported, not copied). A row passes when:
the sim's ground truth shows no crash, the vehicle reaches the expected mode within the stated
bound (measured on the SIM clock, so a busy host does not fake a failure), the daemon is still
running and answering (except after SIGKILL), and the reason is recorded.

Time to safe state: sim time from the injection request to the first ground-truth sample in
the expected mode, polled every 50 ms wall (resolution about 0.1 s sim).

A fault the sim cannot inject is a row with ``run=None`` and ``needs``: reported as
"not injected: needs ...", never as passed. A fault injected at the vehicle boundary (the
daemon's ``Vehicle`` methods replaced by ones that fail like MAVSDK does) says so in ``how``.

Used by ``tests/reliability/test_matrix.py`` (the short rows) and ``bench/fault_matrix.py``
(all rows, writes docs/RELIABILITY.md).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import signal
import tempfile
import threading
import time
import traceback
from dataclasses import dataclass, field
from typing import Any, Awaitable, Callable, Iterator

from daemon.control.types import Mode
from daemon.service import supervisor as S
from daemon.sim.testing import SimHandle, start_sim
from daemon.vehicle.link import CommandError
from tests.service.harness import BASE_CONFIG, Harness, daemon_process, daemon_with_sim, dist

HOLD = "AUTO_LOITER"
LAND = "AUTO_LAND"
POLL_S = 0.05


@dataclass
class Result:
    passed: bool
    t_safe_s: float | None = None  # sim s from injection to the expected mode
    detail: str = ""
    reasons: tuple[str, ...] = ()  # failsafe reasons / events the daemon recorded
    injected: bool = True


# ---------------------------------------------------------------------------- the outcome rule
# A degraded-link fault has ONE expected outcome, decided before the row flies from the fault's
# size against the daemon's own configured bounds (``failsafe.*`` of the config the row flies):
#
#   keeps flying  when every size <= bound / margin   (well inside every bound)
#   fails safe    when some size  >= bound * margin   (well beyond one: that one's reason)
#
# A size between bound / margin and bound * margin is not a row: its outcome would depend on
# the host's timing (run to run it could go either way, and a regression from one to the other
# could not be seen). The sizes are deterministic (a fixed delay; a loss PATTERN, not a random
# percentage: of every n datagrams of each message id the first k are lost, so a stream at f Hz
# has gaps of exactly (k + 1) / f s), so the comparison is exact. Both sides of each bound are
# rows. The same Outcome / decide() serve any vehicle (the real-PX4 matrix computes its sizes
# from PX4's rates the same way).
KEEPS_FLYING = "keeps flying"
FAILS_SAFE = "fails safe"
MARGIN = 2.0


@dataclass(frozen=True)
class Size:
    """One quantity a fault produces, and the configured bound it is judged against."""

    what: str  # e.g. "TIMESYNC round trip"
    value_s: float  # the fault's size
    bound: str  # the config key, e.g. "failsafe.link_latency_max_s"
    bound_s: float  # its value in the config the row flies
    reason: str  # the failsafe reason when it is crossed
    margin: float = MARGIN  # how far inside / beyond the bound counts as clear (>= 1.5)


@dataclass(frozen=True)
class Outcome:
    kind: str  # KEEPS_FLYING | FAILS_SAFE
    reason: str | None  # the failsafe reason the daemon must record (FAILS_SAFE)
    rule: str  # the comparisons that decided it, with the numbers (goes into docs/RELIABILITY.md)


class NotARow(ValueError):
    """A fault size too close to its bound to have one outcome."""


class Inconclusive(Exception):
    """The host, not the fault, decided this flight (see HostStallProbe): fly the row again."""


class HostStallProbe:
    """Evidence that the host, not the fault, held things up: a thread of the test process (the
    in-process daemon's process) notes how late its own 10 ms sleeps wake up, and the simulated
    vehicle reports the sim time it had to skip (``slipped_s``: it fell more than 100 ms behind
    the wall clock). A stall longer than the margin a row keeps from a staleness bound means the
    host (other people's jobs on a shared machine) held the daemon or the vehicle up for that
    long, so a staleness failsafe then is the host's doing, not the injected fault's."""

    def __init__(self, h: "Harness | None" = None) -> None:
        self.h = h
        self.max_late_s = 0.0
        self.sim_slipped_s = 0.0
        self._slip0 = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="host-stall-probe", daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            t = time.monotonic()
            self._stop.wait(0.01)
            self.max_late_s = max(self.max_late_s, time.monotonic() - t - 0.01)

    def _slipped(self) -> float:
        loop = self.h.sim.control.status().get("loop") if self.h is not None else None
        return float(loop["slipped_s"]) if loop else 0.0

    def __enter__(self) -> "HostStallProbe":
        self._slip0 = self._slipped()
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self.sim_slipped_s = self._slipped() - self._slip0

    @property
    def stall_s(self) -> float:
        """The longest hold-up the evidence can show (the sim runs 100 ms behind before it skips)."""
        return max(self.max_late_s, self.sim_slipped_s + 0.1 if self.sim_slipped_s > 0 else 0.0)

    def __str__(self) -> str:
        return f"process held up {self.max_late_s:.2f} s, vehicle skipped {self.sim_slipped_s:.2f} s"


STALENESS = ("position_stale", "attitude_stale", "loop_stalled")


def host_explains(h: Harness, probe: HostStallProbe, fault_gap_s: float) -> bool:
    """A staleness failsafe in a row whose fault alone keeps samples ``fault_gap_s`` apart is the
    host's when the process was held up for (nearly) the rest of the bound."""
    fs = h.app.sv.last_failsafe
    if fs is None:  # released: PX4's own offboard loss needs COM_OF_LOSS_T without setpoints
        return h.app.sv.state == S.State.RELEASED and probe.stall_s >= 0.9
    return fs.reason in STALENESS and probe.stall_s >= fs.bound - fault_gap_s - 0.05


def decide(sizes: list[Size]) -> Outcome:
    """The outcome of a fault of these sizes. The first size (in the order given: give them in
    the order they would trip) that is clearly beyond its bound decides the reason."""
    rules = []
    beyond = None
    for z in sizes:
        if z.value_s >= z.bound_s * z.margin:
            rules.append(f"{z.what} {z.value_s:g} s >= {z.margin:g} x {z.bound} {z.bound_s:g} s")
            beyond = beyond or z
        elif z.value_s <= z.bound_s / z.margin:
            rules.append(f"{z.what} {z.value_s:g} s <= {z.bound} {z.bound_s:g} s / {z.margin:g}")
        else:
            raise NotARow(f"{z.what} {z.value_s:g} s is within a factor {z.margin:g} of {z.bound} {z.bound_s:g} s")
    if beyond is not None:
        return Outcome(FAILS_SAFE, beyond.reason, "; ".join(rules))
    return Outcome(KEEPS_FLYING, None, "; ".join(rules))


@dataclass(frozen=True)
class Row:
    name: str
    fault: str
    how: str
    expected: str
    bound_s: float | None
    run: Callable[[], Awaitable[Result]] | None
    needs: str = ""
    short: bool = False  # in the test suite's short matrix
    outcome: Outcome | None = None  # decided by the rule above (degraded-link rows)


# ---------------------------------------------------------------------------- helpers
class RowFailed(AssertionError):
    pass


def check(cond: bool, msg: str) -> None:
    if not cond:
        raise RowFailed(msg)


@dataclass
class Track:
    """Everything seen in ground truth while a row ran."""

    p0: list[float]
    crashed: bool = False
    max_dev_m: float = 0.0
    modes: list[str] = field(default_factory=list)
    first_t: dict[str, float] = field(default_factory=dict)  # sim time each mode was first seen
    # The same, in the vehicle's own estimate (what PX4's Hold holds): the EKF's wander moves the
    # truth by tens of cm over a long hold without anyone commanding anything.
    est_p0: list[float] | None = None
    max_est_dev_m: float = 0.0

    def see(self, tr: dict[str, Any]) -> None:
        self.crashed = self.crashed or bool(tr["crashed"])
        self.max_dev_m = max(self.max_dev_m, dist(tr["pos_ned"], self.p0))
        est = tr.get("estimate") or {}
        if self.est_p0 is not None and est.get("valid"):
            self.max_est_dev_m = max(self.max_est_dev_m, dist(est["pos_ned"], self.est_p0))
        if not self.modes or self.modes[-1] != tr["mode"]:
            self.modes.append(tr["mode"])
        self.first_t.setdefault(tr["mode"], tr["t_s"])


async def until_truth(h: Harness | SimHandle, pred: Callable[[dict[str, Any]], bool], sim_timeout_s: float,
                      track: Track | None = None) -> dict[str, Any] | None:
    """Poll ground truth until pred; None after sim_timeout_s of sim time (or 3x + 20 s wall)."""
    ctl = h.sim.control if isinstance(h, Harness) else h.control
    tr = await asyncio.to_thread(ctl.truth)
    t_end = tr["t_s"] + sim_timeout_s
    wall_end = time.monotonic() + 3 * sim_timeout_s + 20.0
    while True:
        if track is not None:
            track.see(tr)
        if pred(tr):
            return tr
        if tr["t_s"] > t_end or time.monotonic() > wall_end:
            return None
        await asyncio.sleep(POLL_S)
        tr = await asyncio.to_thread(ctl.truth)


async def watch_for(h: Harness | SimHandle, seconds: float, track: Track) -> dict[str, Any]:
    """Observe ground truth for ``seconds`` of sim time."""
    ctl = h.sim.control if isinstance(h, Harness) else h.control
    t0 = (await asyncio.to_thread(ctl.truth))["t_s"]
    tr = await until_truth(h, lambda t: t["t_s"] >= t0 + seconds, seconds + 2.0, track)
    check(tr is not None, f"sim clock did not advance {seconds} s")
    return tr  # type: ignore[return-value]


async def reach_mode(h: Harness | SimHandle, modes: tuple[str, ...], t0: float, bound_s: float, track: Track,
                     wait_s: float | None = None) -> float:
    """Wait for the vehicle to be in one of ``modes``; the sim time since t0. Waits up to
    ``wait_s`` (default 3x bound) so that a slow outcome is measured, then judged against bound."""
    seen = [track.first_t[m] for m in modes if m in track.first_t and track.first_t[m] >= t0]
    if not seen:
        tr = await until_truth(h, lambda t: t["mode"] in modes, wait_s if wait_s is not None else max(3 * bound_s, bound_s + 3.0), track)
        check(tr is not None, f"never reached {'/'.join(modes)} (modes seen {track.modes}; ground truth moved up to {track.max_dev_m:.2f} m)")
        seen = [tr["t_s"]]  # type: ignore[index]
    dt = min(seen) - t0
    check(dt <= bound_s, f"reached {'/'.join(modes)} after {dt:.2f} s > bound {bound_s} s (modes seen {track.modes})")
    return dt


async def now_sim(h: Harness | SimHandle) -> dict[str, Any]:
    ctl = h.sim.control if isinstance(h, Harness) else h.control
    return await asyncio.to_thread(ctl.truth)


@contextlib.contextmanager
def counting_ticks(app: Any) -> Iterator[list[int]]:
    """Count every tick of the daemon's loop, idle ones too (``app.clock.ticks`` counts only the
    control-rate ticks while commanding)."""
    n = [0]
    orig = app._tick_once

    def counted(*a: Any, **k: Any) -> Any:
        n[0] += 1
        return orig(*a, **k)

    app._tick_once = counted  # an instance attribute: what the loop calls
    try:
        yield n
    finally:
        del app._tick_once


async def daemon_alive(h: Harness) -> None:
    """The daemon's loop still ticks (idle or not: bounded on the sim clock) and its socket answers."""
    with counting_ticks(h.app) as n:
        rep = await h.ctl("status")
        check(bool(rep.get("ok")), f"status refused: {rep}")
        try:
            await h.until_state(lambda a: n[0] >= 2, 3.0)
        except AssertionError:
            check(False, "control loop no longer ticks")


def failsafe_reason(h: Harness) -> str | None:
    fs = h.app.sv.last_failsafe
    return fs.reason if fs is not None else None


async def hover(h: Harness, alt_m: float = 2.0) -> dict[str, Any]:
    """Take off and hold in OFFBOARD where the vehicle is; return the truth once settled."""
    await h.takeoff(alt_m)
    await h.ok("hold")
    await h.until_state(lambda a: a.sv.state == S.State.ENGAGED and a.sv.mode == Mode.OFFBOARD, 5.0)
    await h.wait_truth(lambda t: math.hypot(*t["vel_ned"]) < 0.15, 10.0)
    tr = await h.sleep_sim(0.5)
    check(tr["mode"] == "OFFBOARD" and not tr["crashed"], f"not hovering in OFFBOARD: {tr['mode']}")
    return tr


async def braked(h: Harness | SimHandle, track: Track | None = None) -> dict[str, Any]:
    tr = await until_truth(h, lambda t: math.hypot(*t["vel_ned"]) < 0.2, 15.0, track)
    check(tr is not None, "vehicle never came to rest")
    return tr  # type: ignore[return-value]


async def reengage(h: Harness) -> None:
    """The daemon can fly again after the fault is gone."""
    await h.until_state(lambda a: a.last_snap is not None and a.last_snap.connected and a.last_snap.odom_age_s < 0.2 and a.last_snap.link_age_s < 1.5, 15.0)
    rep = await h.ctl("engage", mode="OFFBOARD")
    check(bool(rep.get("ok")), f"re-engage refused: {rep.get('error')}")
    await h.until_state(lambda a: a.sv.state == S.State.ENGAGED, 10.0)
    tr = await h.sleep_sim(1.0)
    check(tr["mode"] == "OFFBOARD", f"re-engaged but vehicle in {tr['mode']}")


def inproc(config: str = "", params: dict[str, float] | None = None, fly: bool = True):
    """Decorator: run the row body with a fresh daemon + sim, hovering first when ``fly``."""

    def deco(body: Callable[[Harness, Track], Awaitable[Result]]) -> Callable[[], Awaitable[Result]]:
        async def run() -> Result:
            async with daemon_with_sim(config, params=params) as h:
                tr = await hover(h) if fly else await now_sim(h)
                track = Track(p0=list(tr["pos_ned"]))
                res = await body(h, track)
                check(not track.crashed, f"ground truth crashed (modes seen {track.modes})")
                return res

        run.__name__ = body.__name__
        return run

    return deco


# ---------------------------------------------------------------------------- rows: link
def _link_loss(seconds: float):
    @inproc()
    async def body(h: Harness, track: Track) -> Result:
        t0 = (await now_sim(h))["t_s"]
        await h.inject("link_drop", on=True)
        # the link is down: watch it from the sim side (ground truth still reads)
        tr = await until_truth(h, lambda t: t["t_s"] >= t0 + seconds, seconds + 2.0, track)
        await h.inject("link_drop", on=False)
        dt = await reach_mode(h, (HOLD,), t0, 2.0, track)
        # after the link returns the daemon must not take the vehicle back by itself
        await watch_for(h, 4.0, track)
        check(track.modes[-1] == HOLD, f"left Hold after the link returned: {track.modes}")
        check(not h.app.sv.commanding, f"daemon commanding again by itself ({h.app.sv.state})")
        await daemon_alive(h)
        reason = failsafe_reason(h)
        check(reason is not None, "no failsafe recorded")
        after = h.app.sv.state.value
        await braked(h, track)
        await reengage(h)
        return Result(True, dt, f"after the link returned: daemon {after}, vehicle kept in Hold; re-engaged; max dev {track.max_dev_m:.2f} m", (reason,))  # type: ignore[arg-type]

    return body


async def row_heartbeat_stop() -> Result:
    @inproc()
    async def body(h: Harness, track: Track) -> Result:
        t0 = (await now_sim(h))["t_s"]
        await h.inject("heartbeat_stop", on=True)
        bound = h.app.cfg.failsafe.link_lost_s + 1.0
        dt = await reach_mode(h, (HOLD, LAND), t0, bound, track)
        await h.inject("heartbeat_stop", on=False)
        await watch_for(h, 2.0, track)
        reason = failsafe_reason(h)
        check(reason == "link_lost", f"reason {reason}")
        await daemon_alive(h)
        return Result(True, dt, f"modes {track.modes}; link_lost_s={h.app.cfg.failsafe.link_lost_s}", (reason,))

    return await body()


def _simple_fault(fault: str, kw: dict[str, Any], off: dict[str, Any] | None, modes: tuple[str, ...], bound_s: float,
                  reasons: tuple[str, ...], config: str = "", params: dict[str, float] | None = None, max_dev_m: float | None = None,
                  reengage_after: bool = True):
    @inproc(config, params)
    async def body(h: Harness, track: Track) -> Result:
        t0 = (await now_sim(h))["t_s"]
        await h.inject(fault, **kw)
        dt = await reach_mode(h, modes, t0, bound_s, track)
        await h.until_state(lambda a: a.sv.last_failsafe is not None and not a.sv.commanding, 5.0)
        reason = failsafe_reason(h)
        check(reason in reasons, f"failsafe reason {reason}, expected {reasons}")
        if off is not None:
            await h.inject(fault, **off)
        await braked(h, track)
        if max_dev_m is not None:
            check(track.max_dev_m <= max_dev_m, f"ground truth moved {track.max_dev_m:.2f} m > {max_dev_m} m")
        await daemon_alive(h)
        if reengage_after:
            await reengage(h)
        return Result(True, dt, f"max dev {track.max_dev_m:.2f} m; modes {track.modes}", (reason,))  # type: ignore[arg-type]

    return body


async def row_estimate_small_reset() -> Result:
    @inproc()
    async def body(h: Harness, track: Track) -> Result:
        await h.inject("estimate_jump", dn=0.5, de=-0.3, dd=0.0, count_reset=True)
        await watch_for(h, 5.0, track)
        check(h.app.sv.state == S.State.ENGAGED, f"daemon left engaged: {h.app.sv.state} {failsafe_reason(h)}")
        check(track.modes == ["OFFBOARD"], f"modes {track.modes}")
        check(track.max_dev_m < 0.3, f"ground truth bumped {track.max_dev_m:.2f} m by a counted 0.58 m reset")
        await daemon_alive(h)
        return Result(True, None, f"absorbed: max ground-truth dev {track.max_dev_m:.2f} m", ())

    return await body()


async def row_estimate_jump_no_counter() -> Result:
    @inproc()
    async def body(h: Harness, track: Track) -> Result:
        t0 = (await now_sim(h))["t_s"]
        await h.inject("estimate_jump", dn=4.0, de=0.0, dd=0.0, count_reset=False)
        tr = await until_truth(h, lambda t: t["mode"] == HOLD, 6.0, track)
        await braked(h, track)
        dt = tr["t_s"] - t0 if tr else None
        reason = failsafe_reason(h)
        check(tr is not None, f"a 4 m estimate jump without a reset counter was flown: no failsafe, ground truth moved {track.max_dev_m:.2f} m (modes {track.modes})")
        check(dt <= 1.0, f"Hold only after {dt:.2f} s ({reason}); ground truth moved {track.max_dev_m:.2f} m")  # type: ignore[operator]
        check(track.max_dev_m < 1.0, f"ground truth moved {track.max_dev_m:.2f} m")
        await daemon_alive(h)
        return Result(True, dt, f"max dev {track.max_dev_m:.2f} m", (reason,))  # type: ignore[arg-type]

    return await body()


async def row_estimate_invalid() -> Result:
    @inproc()
    async def body(h: Harness, track: Track) -> Result:
        t0 = (await now_sim(h))["t_s"]
        await h.inject("estimate_invalid", on=True)
        dt = await reach_mode(h, tuple(m for m in ("AUTO_LAND", "AUTO_LOITER", "POSCTL", "AUTO_RTL", "ALTCTL", "MANUAL")), t0, 1.5, track)
        await h.until_state(lambda a: a.sv.last_failsafe is not None and not a.sv.commanding, 5.0)
        fs = h.app.sv.last_failsafe
        tr = await until_truth(h, lambda t: t["on_ground"], 45.0, track)
        check(tr is not None, f"not on the ground 45 s after the estimate went invalid (modes {track.modes})")
        check(fs.action == "land", f"failsafe {fs.reason} with action {fs.action}, not land")  # type: ignore[union-attr]
        await daemon_alive(h)
        return Result(True, dt, f"{fs.reason} -> {fs.action}; PX4 modes {track.modes}; landed, drift {track.max_dev_m:.2f} m", (fs.reason,))  # type: ignore[union-attr]

    return await body()


def _degraded_link(fault: str, kw: dict[str, Any], outcome: Outcome, seconds: float, max_dev_m: float, bound_s: float,
                   gap_s: float = 0.0):
    """A degraded link for ``seconds``: the row's one outcome (see decide()), nothing else.
    KEEPS_FLYING: engaged in OFFBOARD throughout, no failsafe, ground truth within max_dev_m.
    FAILS_SAFE: Hold within bound_s (sim time) with exactly the expected failsafe reason."""

    @inproc()
    async def body(h: Harness, track: Track) -> Result:
        t0 = (await now_sim(h))["t_s"]
        await h.inject(fault, **kw)
        if outcome.kind == FAILS_SAFE:
            dt = await reach_mode(h, (HOLD,), t0, bound_s, track)
            await h.until_state(lambda a: a.sv.last_failsafe is not None, 5.0)
            reason = failsafe_reason(h)
            check(reason == outcome.reason, f"failed safe by {reason}, the rule says {outcome.reason} ({outcome.rule})")
            await h.inject("clear")
            await braked(h, track)
            await daemon_alive(h)
            return Result(True, dt, f"{reason} -> Hold after {dt:.2f} s; max dev {track.max_dev_m:.2f} m", (reason,))  # type: ignore[arg-type]
        with HostStallProbe(h) as probe:
            await watch_for(h, seconds, track)
        reason = failsafe_reason(h)
        await h.inject("clear")
        if h.app.sv.state != S.State.ENGAGED and host_explains(h, probe, gap_s):
            raise Inconclusive(f"{reason or h.app.sv.released_by} while the host stalled: {probe}")
        fs = h.app.sv.last_failsafe
        what = f"{reason} ({fs.value:.3f} vs bound {fs.bound:g})" if fs is not None else f"released by {h.app.sv.released_by}"
        if h.app.sv.state != S.State.ENGAGED:
            evs = [e for e in (await asyncio.to_thread(h.sim.control.events))[0] if e.get("event") in ("failsafe", "mode")][-3:]
            what += f"; vehicle events {evs}"
        check(reason is None and h.app.sv.state == S.State.ENGAGED,
              f"did not keep flying: {what}, daemon {h.app.sv.state.value}, modes {track.modes}, {probe}; "
              f"the rule says it keeps flying ({outcome.rule})")
        check(track.modes == ["OFFBOARD"], f"modes {track.modes}")
        check(track.max_dev_m <= max_dev_m, f"kept flying but moved {track.max_dev_m:.2f} m > {max_dev_m} m")
        await daemon_alive(h)
        return Result(True, None, f"kept flying OFFBOARD for {seconds:g} s, max dev {track.max_dev_m:.2f} m")

    return body


def _cfg() -> Any:
    from daemon.config import loads

    return loads(BASE_CONFIG, "matrix.yaml")  # what the rows fly (inproc() adds nothing to it)


def _delay_row(name: str, delay_s: float, seconds: float = 10.0) -> Row:
    """A one-way delay d both ways (the sim delays both directions): the PING round trip is
    2 d, judged against failsafe.link_latency_max_s. (Position samples arrive late but steadily:
    their age on arrival does not grow, so position_stale_s is not the bound a delay crosses.)"""
    fs = _cfg().failsafe
    out = decide([Size("PING round trip", 2 * delay_s, "failsafe.link_latency_max_s", fs.link_latency_max_s, "link_latency")])
    # 3 answers in a row over the bound, PING at 10 Hz engaged: up to ~4 s after the injection
    bound = 4.0 + 2 * delay_s
    return Row(name, f"telemetry delayed {delay_s * 1e3:g} ms", f"sim link_delay delay_s={delay_s:g} both ways for {seconds:g} s",
               (f"{out.kind}: " + ("Hold by link_latency" if out.kind == FAILS_SAFE else "OFFBOARD within 0.5 m, no failsafe")),
               bound if out.kind == FAILS_SAFE else None,
               _degraded_link("link_delay", {"delay_s": delay_s}, out, seconds, 0.5, bound, 1.0 / _cfg().control.rate_hz),
               outcome=out)


def _loss_row(name: str, drop: int, of: int, seconds: float = 10.0, short: bool = False) -> Row:
    """Of every ``of`` datagrams of each message id, each way, the first ``drop`` are lost: the
    position stream (ODOMETRY at the control rate) then has gaps of (drop + 1) / rate, judged
    against failsafe.position_stale_s; the heartbeat (1 Hz) gaps of (drop + 1) s, against
    failsafe.link_lost_s. The heartbeat side's margin is 1.5 (one lost heartbeat already makes
    a 2 s gap against the 3 s bound)."""
    cfg = _cfg()
    fs, rate = cfg.failsafe, cfg.control.rate_hz
    out = decide([Size("position sample gap", (drop + 1) / rate, "failsafe.position_stale_s", fs.position_stale_s, "position_stale"),
                  Size("heartbeat gap", (drop + 1) * 1.0, "failsafe.link_lost_s", fs.link_lost_s, "link_lost", margin=1.5)])
    bound = (fs.position_stale_s if out.reason == "position_stale" else fs.link_lost_s) + 1.5
    return Row(name, f"packet loss {drop} of every {of} ({100 * drop / of:.0f} %)",
               f"sim packet_loss drop={drop} of={of} (each message id, each way) for {seconds:g} s",
               f"{out.kind}: " + (f"Hold by {out.reason}" if out.kind == FAILS_SAFE else "OFFBOARD within 0.5 m, no failsafe"),
               bound if out.kind == FAILS_SAFE else None,
               _degraded_link("packet_loss", {"drop": drop, "of": of}, out, seconds, 0.5, bound, (drop + 1) / rate),
               short=short, outcome=out)


async def row_mode_switch() -> Result:
    @inproc()
    async def body(h: Harness, track: Track) -> Result:
        t0 = (await now_sim(h))["t_s"]
        await asyncio.to_thread(h.sim.control.mode_switch, "POSCTL")
        dt = await reach_mode(h, ("POSCTL",), t0, 1.5, track)
        await h.until_state(lambda a: a.sv.state == S.State.RELEASED, 3.0)
        await watch_for(h, 3.0, track)
        check(track.modes[-1] == "POSCTL", f"the daemon fought the pilot: modes {track.modes}")
        check("pilot" in (h.app.sv.released_by or ""), f"released_by {h.app.sv.released_by}")
        check(track.max_dev_m < 0.5, f"moved {track.max_dev_m:.2f} m in the hand-over")
        await daemon_alive(h)
        return Result(True, dt, f"released by {h.app.sv.released_by}; not fought for 3 s", ("vehicle_taken_over",))

    return await body()


async def row_rc_override() -> Result:
    # COM_RC_OVERRIDE bit 1: stick movement overrides OFFBOARD (PX4 -> POSCTL)
    @inproc(params={"COM_RC_OVERRIDE": 3})
    async def body(h: Harness, track: Track) -> Result:
        await asyncio.to_thread(h.sim.control.rc_connect, True)
        await h.sleep_sim(0.5)
        t0 = (await now_sim(h))["t_s"]
        await asyncio.to_thread(h.sim.control.sticks, 0.6, 0.0, 0.0, 0.5)
        dt = await reach_mode(h, ("POSCTL",), t0, 1.5, track)
        await asyncio.to_thread(h.sim.control.sticks, 0.0, 0.0, 0.0, 0.5)
        await h.until_state(lambda a: a.sv.state == S.State.RELEASED, 3.0)
        await watch_for(h, 3.0, track)
        check(track.modes[-1] == "POSCTL", f"the daemon fought the pilot: modes {track.modes}")
        await daemon_alive(h)
        return Result(True, dt, f"released by {h.app.sv.released_by}", ("vehicle_taken_over",))

    return await body()


async def row_arming_refused() -> Result:
    # The vehicle is on the mode switch's POSCTL with the transmitter then switched off: PX4
    # refuses to arm ("POSCTL requires RC"); the daemon's own pre-checks pass.
    @inproc(fly=False)
    async def body(h: Harness, track: Track) -> Result:
        ctl = h.sim.control
        await asyncio.to_thread(ctl.mode_switch, "POSCTL")
        await h.wait_truth(lambda t: t["mode"] == "POSCTL", 3.0)
        await asyncio.to_thread(ctl.rc_connect, False)
        await h.sleep_sim(1.0)
        ev0 = (await asyncio.to_thread(ctl.events))[1]
        rep = await h.ctl("takeoff", alt_m=2.0)
        await h.until_state(lambda a: a.sv.state != S.State.ENGAGING, 10.0)
        st = (await h.ctl("status"))["state"]
        evs, _ = await asyncio.to_thread(ctl.events, ev0)
        await watch_for(h, 2.0, track)
        tr = await now_sim(h)
        check(any(e["event"] == "arm_rejected" for e in evs), f"the sim did not refuse arming: {evs}")
        check(not tr["armed"] and tr["on_ground"], f"vehicle armed={tr['armed']} on_ground={tr['on_ground']}")
        check(st["state"] == "standby", f"daemon state {st['state']} after a refused arm")
        await daemon_alive(h)
        return Result(True, None, f"takeoff reply ok={rep.get('ok')}, then standby; vehicle stays disarmed", ("engage_failed: arm refused",))

    return await body()


async def row_offboard_refused() -> Result:
    @inproc()
    async def body(h: Harness, track: Track) -> Result:
        await h.ok("release")
        await h.wait_truth(lambda t: t["mode"] == HOLD, 5.0)
        await h.until_state(lambda a: a.sv.state == S.State.RELEASED and a.sv.fallback_kind is None, 6.0)
        tr0 = await braked(h, track)
        track.p0 = list(tr0["pos_ned"])
        track.max_dev_m = 0.0

        async def refused() -> None:
            raise CommandError("offboard.start", "COMMAND_DENIED")

        h.app.vehicle.start_offboard = refused  # type: ignore[method-assign]
        rep = await h.ctl("engage", mode="OFFBOARD")
        check(bool(rep.get("ok")), f"engage refused up front: {rep}")
        await h.until_state(lambda a: a.sv.state != S.State.ENGAGING, 10.0)
        await watch_for(h, 4.0, track)
        check(h.app.sv.state == S.State.STANDBY, f"daemon state {h.app.sv.state}")
        check(set(track.modes) == {HOLD}, f"vehicle left Hold: {track.modes}")
        check(track.max_dev_m < 0.5, f"vehicle moved {track.max_dev_m:.2f} m")
        # ground truth of the stream: attitude setpoints still arriving at the vehicle?
        n0 = (await asyncio.to_thread(h.sim.control.status))["links"]["onboard"]["received"].get("SET_ATTITUDE_TARGET", 0)
        await watch_for(h, 2.0, track)
        n1 = (await asyncio.to_thread(h.sim.control.status))["links"]["onboard"]["received"].get("SET_ATTITUDE_TARGET", 0)
        check(n1 == n0, f"a stale setpoint stream keeps reaching the vehicle after the refused engage: {n1 - n0} SET_ATTITUDE_TARGET in 2 s "
                        f"(a switch to OFFBOARD by anyone would fly it until the daemon's re-take Hold)")
        await daemon_alive(h)
        return Result(True, None, f"standby, vehicle kept in Hold (dev {track.max_dev_m:.2f} m)", ("engage_failed: COMMAND_DENIED",))

    return await body()


async def row_hold_refused() -> Result:
    @inproc()
    async def body(h: Harness, track: Track) -> Result:
        async def denied(*a: Any, **k: Any) -> None:
            raise CommandError("mode", "COMMAND_DENIED")

        h.app.vehicle.stop_offboard = denied  # type: ignore[method-assign]
        h.app.vehicle.hold = denied  # type: ignore[method-assign]
        t0 = (await now_sim(h))["t_s"]
        await h.inject("position_stop", on=True)
        dt = await reach_mode(h, (LAND,), t0, 2.0, track)
        await h.inject("position_stop", on=False)
        tr = await until_truth(h, lambda t: t["on_ground"], 30.0, track)
        check(tr is not None, "never landed")
        await h.until_state(lambda a: a.sv.last_failsafe is not None and a.sv.last_failsafe.action == "land", 5.0)
        await daemon_alive(h)
        return Result(True, dt, f"{failsafe_reason(h)} -> Hold denied -> Land, landed", (failsafe_reason(h) or "", "hold_refused"))

    return await body()


async def row_px4_reboot() -> Result:
    async with daemon_with_sim() as h:
        await hover(h)
        old = h.sim
        port = old.mavlink_port
        await asyncio.to_thread(old.close)  # the autopilot dies: nothing more on the link
        t_kill = time.monotonic()
        end = time.monotonic() + 15.0
        while h.app.sv.commanding and time.monotonic() < end:
            await asyncio.sleep(0.05)
        t_left = time.monotonic() - t_kill
        check(not h.app.sv.commanding, "still commanding 15 s after the autopilot died")
        reason = failsafe_reason(h)
        new = await asyncio.to_thread(start_sim, extra_args=("--mavlink-port", str(port)))
        try:
            h.sim = new
            end = time.monotonic() + 30.0
            while time.monotonic() < end:
                s = h.app.last_snap
                if h.app.sv.state == S.State.STANDBY and s is not None and s.connected and s.odom_age_s < 0.5 and s.link_age_s < 1.5:
                    break
                await asyncio.sleep(0.1)
            check(h.app.sv.state == S.State.STANDBY, f"daemon did not re-attach: {h.app.sv.state}")
            tr0 = await now_sim(h)
            track = Track(p0=list(tr0["pos_ned"]))
            await watch_for(h, 3.0, track)
            check(not h.app.sv.commanding and track.modes[-1] != "OFFBOARD", f"the daemon touched the rebooted vehicle: {track.modes}")
            tr = await now_sim(h)
            check(not tr["armed"] and tr["on_ground"] and not tr["crashed"], "rebooted vehicle disturbed")
            await daemon_alive(h)
            # and it can fly the rebooted vehicle
            await h.takeoff(2.0)
            return Result(True, None, f"left commanding {t_left:.1f} s wall after the autopilot died ({reason}); re-attached to the rebooted vehicle in standby; takeoff works", (reason or "",))
        finally:
            await asyncio.to_thread(new.close)


async def row_battery() -> Result:
    @inproc()
    async def body(h: Harness, track: Track) -> Result:
        t0 = (await now_sim(h))["t_s"]
        await h.inject("battery_kill")
        dt = await reach_mode(h, (LAND,), t0, 8.0, track)
        tr = await until_truth(h, lambda t: t["on_ground"], 40.0, track)
        check(tr is not None, "never landed")
        reason = failsafe_reason(h) or f"released: {h.app.sv.released_by}"
        await daemon_alive(h)
        return Result(True, dt, f"landed; daemon: {reason} (PX4's own battery failsafe acts first at BAT_EMERGEN_THR)", (reason,))

    return await body()


async def row_motor_failure() -> Result:
    async with daemon_with_sim() as h:
        tr = await hover(h)
        track = Track(p0=list(tr["pos_ned"]))
        await h.inject("motor_fail", motor=0)
        await until_truth(h, lambda t: t["on_ground"] or t["crashed"], 10.0, track)
        await h.until_state(lambda a: not a.sv.commanding, 5.0)
        reason = failsafe_reason(h) or h.app.sv.released_by
        await daemon_alive(h)
        return Result(True, None, f"quad on 3 motors cannot fly: ground truth crashed={track.crashed} (physics, not judged); "
                      f"daemon stopped commanding ({h.app.sv.state.value}, {reason}), still running", (str(reason),))


GUST_E_M_S, GUST_M_S = 4.0, 1.0


async def row_gust() -> Result:
    """One outcome: a wind the controller holds against keeps flying, the tracking error (ground
    truth from the hold point) under half of failsafe.tracking_error_max_m, so tracking_error
    cannot trip. (8 m/s with 4 m/s gusts blew it 6-7 m off, next to the 5 m bound: either
    outcome, run to run; not a row.)"""
    @inproc()
    async def body(h: Harness, track: Track) -> Result:
        half = h.app.cfg.failsafe.tracking_error_max_m / 2
        await h.inject("wind", n=0.0, e=GUST_E_M_S, d=0.0, gust=GUST_M_S)
        with HostStallProbe(h) as probe:
            await watch_for(h, 8.0, track)
        await h.inject("wind", n=0.0, e=0.0, d=0.0, gust=0.0)
        reason = failsafe_reason(h)
        if h.app.sv.state != S.State.ENGAGED and host_explains(h, probe, 1.0 / h.app.cfg.control.rate_hz):
            raise Inconclusive(f"{reason or h.app.sv.released_by} while the host stalled: {probe}")
        await braked(h, track)
        check(h.app.sv.state == S.State.ENGAGED and track.modes == ["OFFBOARD"] and reason is None,
              f"did not keep flying: {h.app.sv.state.value} {track.modes} {reason}")
        check(track.max_dev_m < half, f"blown {track.max_dev_m:.2f} m off: not clear of tracking_error_max_m / 2 = {half:g} m")
        await daemon_alive(h)
        return Result(True, None, f"{GUST_E_M_S:g} m/s + {GUST_M_S:g} m/s gusts: kept flying; max dev {track.max_dev_m:.2f} m (< {half:g} m)")

    return await body()


async def row_loop_stall() -> Result:
    @inproc()
    async def body(h: Harness, track: Track) -> Result:
        t0 = (await now_sim(h))["t_s"]

        async def stall() -> None:
            time.sleep(0.6)  # blocks the event loop (what a bug or a blocking call would do)

        ev0 = (await asyncio.to_thread(h.sim.control.events))[1]
        await asyncio.create_task(stall())
        await reach_mode(h, (HOLD,), t0, 1.5, track)
        # the truth poller ran on the stalled loop too: take the time of the mode change from
        # the sim's own event log instead
        evs = (await asyncio.to_thread(h.sim.control.events, ev0))[0]
        holds = [e["t_s"] for e in evs if e.get("event") == "mode" and e.get("nav") == HOLD]
        check(bool(holds), f"no Hold mode event in the sim: {evs}")
        dt = holds[0] - t0
        check(dt <= 0.6, f"Hold {dt:.2f} s after the stall began: the watchdog did not act during it")
        await watch_for(h, 3.0, track)
        check(track.modes[-1] == HOLD, f"re-taken after the stall: {track.modes}")
        reason = failsafe_reason(h)
        check(reason == "loop_stalled", f"reason {reason}")
        await daemon_alive(h)
        await reengage(h)
        return Result(True, dt, f"watchdog trips {h.app.watchdog.trips}; no re-take; re-engaged", (reason,))

    return await body()


async def row_disk_full() -> Result:
    """The flight log's directory on a tiny tmpfs (root only: mount), nearly full before the
    flight: the recorder's writes fail with ENOSPC mid-flight."""
    import subprocess

    mnt = tempfile.mkdtemp(prefix="offboardd-diskfull-")
    p = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=512k", "tmpfs", mnt], capture_output=True, text=True)
    if p.returncode != 0:
        os.rmdir(mnt)
        return Result(False, None, f"not injected: needs root to mount a tmpfs ({p.stderr.strip()[:120]})", (), injected=False)
    try:
        with open(os.path.join(mnt, "filler"), "wb") as f:  # leave about 24 KiB free
            f.write(b"\0" * (512 * 1024 - 24 * 1024))

        # harness.BASE_CONFIG already has a `log:` section (a second one is a duplicate key)
        tops = [ln for ln in BASE_CONFIG.splitlines() if ln and not ln[0].isspace()]
        extra = (f"  flight_log_dir: {mnt}\n" if tops and tops[-1].startswith("log:") else f"log:\n  flight_log_dir: {mnt}\n")

        @inproc(config=extra)
        async def body(h: Harness, track: Track) -> Result:
            rec = h.app.recorder
            check(rec is not None, "flight recorder not configured")
            tr = await until_truth(h, lambda t: rec.status().failed, 30.0, track)  # type: ignore[union-attr]
            check(tr is not None, f"the flight log never hit the full disk: {rec.status()}")  # type: ignore[union-attr]
            t_full = tr["t_s"]  # type: ignore[index]
            track.p0, track.max_dev_m = list(tr["pos_ned"]), 0.0  # type: ignore[index]
            await watch_for(h, 5.0, track)
            check(h.app.sv.state == S.State.ENGAGED and track.modes[-1] == "OFFBOARD", f"flight disturbed: {h.app.sv.state} {track.modes} {failsafe_reason(h)}")
            check(track.max_dev_m < 0.3, f"moved {track.max_dev_m:.2f} m after the disk filled")
            check(failsafe_reason(h) is None, f"failsafe {failsafe_reason(h)}")
            await daemon_alive(h)
            return Result(True, None, f"flight_log_failed at {t_full:.1f} s sim (ENOSPC); flew on engaged, dev {track.max_dev_m:.2f} m over 5 s", ("flight_log_failed",))

        return await body()
    finally:
        subprocess.run(["umount", "-l", mnt], capture_output=True)
        with contextlib.suppress(OSError):
            os.rmdir(mnt)


# ---------------------------------------------------------------------------- rows: process
def _proc_fly(sim: SimHandle, d: Any) -> dict[str, Any]:
    d.wait_ready(lambda s: s["connected"] and s["state"] == "standby" and s["flight_mode"] != "UNKNOWN")
    g = sim.control.truth()["pos_ned"]
    rep = d.ctl("takeoff", alt_m=2.0)
    check(bool(rep.get("ok")), f"takeoff: {rep}")
    d.wait_ready(lambda s: s["state"] == "engaged")
    sim.control.wait_for(lambda t: t["pos_ned"][2] < g[2] - 1.7 and abs(t["vel_ned"][2]) < 0.2, 20.0)
    rep = d.ctl("hold")
    check(bool(rep.get("ok")), f"hold: {rep}")
    return sim.control.wait_for(lambda t: math.hypot(*t["vel_ned"]) < 0.15, 10.0)


def _events(d: Any, name: str) -> list[dict[str, Any]]:
    return [e for e in d.log_events() if e.get("event") == name]


def _in_temp_dir(go: Callable[[str], Result]) -> Result:
    """Run a process row with a temp dir of its own (config, socket, log), removed after."""
    with tempfile.TemporaryDirectory(prefix="offboardd-matrix-") as tmp:
        return go(tmp)


def settled_hold(sim: Any, moved_m: float = 0.02, over_s: float = 1.0, sim_timeout_s: float = 20.0) -> dict[str, Any]:
    """The truth once the vehicle's estimate has moved less than ``moved_m`` over the last
    ``over_s`` of sim time (Hold has finished braking and creeping to its stop point)."""
    hist: list[tuple[float, list[float]]] = []

    def still(t: dict[str, Any]) -> bool:
        hist.append((t["t_s"], list(t["estimate"]["pos_ned"])))
        while len(hist) > 1 and hist[1][0] <= t["t_s"] - over_s:
            hist.pop(0)
        t_old, p_old = hist[0]
        return t["t_s"] - t_old >= over_s and math.dist(p_old, hist[-1][1]) < moved_m

    return sim.control.wait_for(still, sim_timeout_s, poll_s=0.1)


async def row_sigkill() -> Result:
    def go(tmp: str) -> Result:
        with start_sim() as sim:
            with daemon_process(sim, tmp=tmp) as d:
                tr = _proc_fly(sim, d)
                track = Track(p0=list(tr["pos_ned"]))
                t0 = sim.control.truth()["t_s"]
                os.killpg(d.proc.pid, signal.SIGKILL)
                d.proc.wait(5.0)
                bound = sim.control.get_param("COM_OF_LOSS_T") + 0.5
                dt = asyncio.run(reach_mode(sim, (HOLD,), t0, bound, track))
                # Hold brakes to its stop point and creeps another 0.1-0.3 m after it (the sim's
                # hold loop, like PX4's): judge the restart from a settled Hold, or the creep
                # counts as a disturbance (CI: 0.30 m from a start at 0.2 m/s).
                sim.control.sleep_sim(3.0)
                tr = settled_hold(sim)
            # a restarted daemon (same socket, same port) re-attaches without disturbing: no
            # setpoint and no mode command reaches the vehicle, which stays in Hold
            track2 = Track(p0=list(tr["pos_ned"]), est_p0=list(tr["estimate"]["pos_ned"]))
            sp0 = sim.control.status()["links"]["onboard"]["received"].get("SET_ATTITUDE_TARGET", 0)
            ev0 = sim.control.events()[1]
            with daemon_process(sim, tmp=tmp) as d2:
                st = d2.wait_ready(lambda s: s["connected"] and s["flight_mode"] != "UNKNOWN" and s["position_ned"] is not None)
                asyncio.run(watch_for(sim, 4.0, track2))
                st = d2.ctl("status")["state"]
                sp1 = sim.control.status()["links"]["onboard"]["received"].get("SET_ATTITUDE_TARGET", 0)
                modes = [e for e in sim.control.events(ev0)[0] if e["event"] in ("mode", "mode_rejected", "armed", "disarmed")]
                check(st["state"] == "standby", f"restarted daemon state {st['state']}")
                check(sp1 == sp0, f"restarted daemon sent {sp1 - sp0} attitude setpoints")
                check(not modes, f"restarted daemon changed the vehicle: {modes}")
                check(set(track2.modes) == {HOLD}, f"restart disturbed the vehicle: modes {track2.modes}")
                # Judged in the estimate Hold flies: in CI the truth wandered 0.66 m with the EKF
                # while the restart took its time under load; a disturbance moves the estimate.
                check(track2.max_est_dev_m < 0.3, f"vehicle moved {track2.max_est_dev_m:.2f} m (estimate; "
                      f"{track2.max_dev_m:.2f} m truth) in Hold across the restart")
                check(track2.max_dev_m < 1.0, f"vehicle moved {track2.max_dev_m:.2f} m (truth) in Hold across the restart")
                check(d2.proc.poll() is None, "restarted daemon exited")
                check(not track.crashed and not track2.crashed, "crash")
                return Result(True, dt, f"PX4 offboard loss (COM_OBL_RC_ACT={sim.control.get_param('COM_OBL_RC_ACT')}) -> Hold; restarted daemon: {st['state']}, "
                              f"0 setpoints, 0 mode commands, vehicle in Hold moved {track2.max_est_dev_m:.2f} m (estimate), "
                              f"{track2.max_dev_m:.2f} m (truth)", ("px4 offboard_lost",))

    return await asyncio.to_thread(_in_temp_dir, go)


async def row_sigterm() -> Result:
    def go(tmp: str) -> Result:
        with start_sim() as sim, daemon_process(sim, tmp=tmp) as d:
            tr = _proc_fly(sim, d)
            track = Track(p0=list(tr["pos_ned"]))
            t0 = sim.control.truth()["t_s"]
            w0 = time.monotonic()
            os.kill(d.proc.pid, signal.SIGTERM)
            rc = d.proc.wait(timeout=15.0)
            took = time.monotonic() - w0
            dt = asyncio.run(reach_mode(sim, (HOLD,), t0, 2.0, track))
            asyncio.run(watch_for(sim, 3.0, track))
            check(rc == 0, f"exit code {rc}")
            check(took <= 2.0 + 1.0, f"exit took {took:.2f} s wall")
            check(track.modes[-1] == HOLD and not track.crashed, f"modes {track.modes}")
            check(bool(_events(d, "shutdown_hold")), "no shutdown_hold event")
            return Result(True, dt, f"exit 0 after {took:.2f} s wall; Hold kept", ("shutdown_hold",))

    return await asyncio.to_thread(_in_temp_dir, go)


async def row_reload_broken() -> Result:
    def go(tmp: str) -> Result:
        with start_sim() as sim, daemon_process(sim, tmp=tmp) as d:
            tr = _proc_fly(sim, d)
            track = Track(p0=list(tr["pos_ned"]))
            with open(d.config_path, "a") as f:
                f.write("failsafe:\n  position_stale_s: [broken\n")
            os.kill(d.proc.pid, signal.SIGHUP)
            asyncio.run(watch_for(sim, 3.0, track))
            ev = _events(d, "reload_rejected")
            st = d.ctl("status")["state"]
            check(bool(ev), "no reload_rejected event")
            check(st["state"] == "engaged" and set(track.modes) == {"OFFBOARD"}, f"state {st['state']} modes {track.modes}")
            check(track.max_dev_m < 0.3, f"moved {track.max_dev_m:.2f} m")
            check(d.proc.poll() is None, "daemon exited")
            return Result(True, None, f"rejected ({ev[-1].get('error', '')[:80]}); kept flying, dev {track.max_dev_m:.2f} m", ("reload_rejected",))

    return await asyncio.to_thread(_in_temp_dir, go)


# ---------------------------------------------------------------------------- the table
ROWS: tuple[Row, ...] = (
    Row("link_loss_short", "link loss 0.5 s", "sim link_drop on the onboard link for 0.5 s sim",
        "daemon position_stale -> Hold (PX4's 1 s offboard loss not reached); no re-take after; re-engage works", 2.0, _link_loss(0.5)),
    Row("link_loss_long", "link loss 5 s", "sim link_drop for 5 s sim",
        "Hold (PX4's offboard loss, COM_OBL_RC_ACT=5); after the link returns the daemon does not re-take; re-engage works", 2.0, _link_loss(5.0), short=True),
    Row("heartbeat_stop", "heartbeats stop, telemetry flows", "sim heartbeat_stop",
        "link_lost -> Hold within link_lost_s + 1 s", 4.0, row_heartbeat_stop),
    Row("position_stop", "position stream stops", "sim position_stop (LOCAL_POSITION_NED/ODOMETRY not sent)",
        "position_stale -> Hold", 1.5, _simple_fault("position_stop", {"on": True}, {"on": False}, (HOLD,), 1.5, ("position_stale",))),
    Row("position_frozen", "position frozen (same message repeated)", "sim position_freeze (messages repeat their last content, timestamp included)",
        "stale estimate (timestamp not advancing) -> Hold; ground truth moves < 1 m", 1.5,
        _simple_fault("position_freeze", {"on": True}, {"on": False}, (HOLD,), 1.5, ("position_stale", "estimate_invalid", "attitude_stale"), max_dev_m=1.0), short=True),
    Row("estimate_jump_reset", "estimate jump 4 m with reset counter", "sim estimate_jump dn=4 count_reset=true",
        "reset_jump -> Hold; ground truth moves < 1 m", 1.0,
        _simple_fault("estimate_jump", {"dn": 4.0, "de": 0.0, "dd": 0.0, "count_reset": True}, None, (HOLD,), 1.0, ("reset_jump",), max_dev_m=1.0)),
    Row("estimate_small_reset", "estimate jump 0.58 m with reset counter", "sim estimate_jump dn=0.5 de=-0.3 count_reset=true",
        "absorbed without a bump: stays OFFBOARD, ground truth moves < 0.3 m", None, row_estimate_small_reset),
    Row("estimate_jump_no_reset", "estimate jump 4 m without reset counter", "sim estimate_jump dn=4 count_reset=false",
        "implausible jump (position vs velocity) -> Hold within 1 s; ground truth moves < 1 m", 1.0, row_estimate_jump_no_counter),
    Row("estimate_invalid", "estimate invalid", "sim estimate_invalid (estimator declares position invalid; PX4 then stops LOCAL_POSITION_NED)",
        "failsafe with action Land; the vehicle leaves OFFBOARD and comes down (Land, or PX4's own failsafe without a position) and lands without a crash", 1.5,
        row_estimate_invalid),
    _delay_row("telemetry_delay_30ms", 0.03),
    _delay_row("telemetry_delay_200ms", 0.2),
    _loss_row("packet_loss_1_of_2", 1, 2, short=True),
    _loss_row("packet_loss_5_of_6", 5, 6, short=True),
    _loss_row("packet_loss_29_of_30", 29, 30),
    Row("pilot_mode_switch", "PX4 leaves OFFBOARD: mode switch", "sim mode_switch POSCTL (pilot's switch)",
        "released, pilot not fought for 3 s", 1.5, row_mode_switch),
    Row("pilot_rc_override", "PX4 leaves OFFBOARD: RC override", "COM_RC_OVERRIDE=3, sim sticks roll 0.6",
        "PX4 -> POSCTL; released, not fought", 1.5, row_rc_override),
    Row("arming_refused", "arming refused", "vehicle in POSCTL with the RC off: PX4 refuses arming (sim arm_rejected)",
        "engage fails cleanly: standby, vehicle disarmed on the ground", None, row_arming_refused),
    Row("offboard_refused", "offboard start refused", "vehicle boundary: Vehicle.start_offboard raises COMMAND_DENIED (the sim cannot refuse OFFBOARD while setpoints stream)",
        "standby, stream stopped, vehicle stays in Hold", None, row_offboard_refused),
    Row("hold_refused", "Hold refused", "vehicle boundary: Vehicle.stop_offboard/hold raise COMMAND_DENIED (the sim cannot refuse Hold with a valid position), then sim position_stop",
        "Land (hold_refused)", 2.0, row_hold_refused, short=True),
    Row("px4_reboot", "PX4 reboots mid-flight", "sim process killed, a new one started on the same MAVLink port (on the ground, disarmed)",
        "daemon stops commanding, re-attaches to the rebooted vehicle in standby without touching it, can fly again", None, row_px4_reboot),
    Row("battery_critical", "battery critical", "sim battery_kill",
        "Land (daemon battery_low or PX4's battery failsafe), landed without crash", 8.0, row_battery),
    Row("motor_failure", "motor failure", "sim motor_fail motor=0",
        "daemon stops commanding (failsafe/released), keeps running; a quad on 3 motors crashes (physics)", None, row_motor_failure),
    Row("gust", "gust", f"sim wind e={GUST_E_M_S:g} m/s gust={GUST_M_S:g} m/s for 8 s",
        "keeps flying: OFFBOARD, no failsafe, blown off by less than failsafe.tracking_error_max_m / 2", None, row_gust),
    Row("loop_stall", "event loop stalled 0.6 s", "time.sleep(0.6) inside the daemon's event loop",
        "watchdog (a thread) stops the stream during the stall: Hold before the loop resumes (< 0.6 s), loop_stalled, no silent re-take", 0.6, row_loop_stall),
    Row("sigkill", "daemon SIGKILLed mid-flight", "SIGKILL to `offboardd run`, then a second `offboardd run` on the same socket/port",
        "PX4's offboard loss -> Hold within COM_OF_LOSS_T + 0.5 s; restarted daemon re-attaches, vehicle not disturbed", 1.5, row_sigkill, short=True),
    Row("sigterm", "SIGTERM mid-flight", "SIGTERM to `offboardd run`",
        "Hold, then exit 0 within 2 s", 2.0, row_sigterm),
    Row("reload_broken", "config reload with a broken file", "config file made invalid YAML, SIGHUP",
        "reload_rejected, old config keeps flying (dev < 0.3 m)", None, row_reload_broken),
    Row("disk_full_flight_log", "disk full for the flight log", "log.flight_log_dir on a 512 KiB tmpfs filled to 24 KiB free before the flight (root: mount)",
        "flight_log_failed logged, the flight unaffected: engaged in OFFBOARD within 0.3 m, no failsafe, daemon running", None, row_disk_full),
)


async def run_row(row: Row, attempts: int = 3) -> Result:
    """Fly the row; a flight the host decided (Inconclusive) is flown again, up to ``attempts``."""
    if row.run is None:
        return Result(False, None, f"not injected: needs {row.needs}", (), injected=False)
    notes = []
    for _ in range(attempts):
        try:
            res = await row.run()
        except Inconclusive as e:
            notes.append(str(e))
            continue
        except RowFailed as e:
            res = Result(False, None, str(e))
        except Exception as e:  # a harness failure is a failed row, with the cause
            tb = traceback.format_exception_only(type(e), e)[-1].strip()
            res = Result(False, None, f"error: {tb[:400]}")
        if notes:
            res.detail += f" (flown {len(notes) + 1} times: {'; '.join(notes)})"
        return res
    return Result(False, None, f"inconclusive {attempts} times, the host decided every flight: {'; '.join(notes)}")


def run_rows_sync(rows: list[Row] | tuple[Row, ...], on_result: Callable[[Row, Result], None] | None = None) -> list[tuple[Row, Result]]:
    out = []
    for row in rows:
        res = asyncio.run(run_row(row))
        out.append((row, res))
        if on_result:
            on_result(row, res)
    return out
