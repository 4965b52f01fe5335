"""The fault matrix against REAL PX4 SITL: each row flies ``offboardd run`` (a subprocess) against
PX4's SIH quadrotor, injects one fault and judges the outcome by PX4's ground truth and PX4's own
reported mode (HEARTBEAT on the ground-truth link at 20 Hz), on PX4's simulation clock.

Faults come from what can be done to a real PX4 without changing it: the relay
(``daemon/px4sitl/relay.py``) on the onboard link, signals to the daemon, mode commands as a
ground station would send them (PX4's own shell: ``commander mode ...``, the command a GCS's
DO_SET_MODE ends in), PX4 parameters (battery simulator, RC input mode). One expected outcome per
row, decided by the fault's size against the daemon's bounds (position_stale_s 0.3,
link_latency_max_s 0.15, link_lost_s 3: the defaults; position/attitude_stale_s 0.5 and loop_stall_s
0.6: daemon_run.BASE_CONFIG, for the shared host) and PX4's (COM_OF_LOSS_T 1.0 s,
COM_OBL_RC_ACT 5 = Hold).

Time to safe: PX4 seconds from the injection (the newest truth sample when it was done) to the
first truth sample whose HEARTBEAT mode is the expected one (resolution ~0.05 s).

The px4 test tier (``tests/px4/``) runs some rows as tests; ``bench/fault_matrix.py --vehicle px4``
runs them all and writes the table in docs/RELIABILITY.md. Rows only the built-in simulator can
inject are listed in ``SIM_ONLY`` with why.
"""

from __future__ import annotations

import contextlib
import math
import signal
import threading
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

from daemon.px4sitl.daemon_run import DaemonRun, run_daemon
from daemon.px4sitl.ground_truth import Truth
from daemon.px4sitl.launcher import Px4Sitl, start_px4
from daemon.px4sitl.relay import Relay
# the row's verdict and its check are the simulator matrix's: one Result shape for both tables
from tests.reliability.matrix import Result, RowFailed, check

HOLD = "AUTO_LOITER"
LAND = "AUTO_LAND"
OFFBOARD = "OFFBOARD"
ALT_M = 3.0
EKF_HEIGHT_SLACK_M = 1.0   # PX4's EKF height is 0.1-0.8 m off the truth
# Hover judged against the truth: PX4's EKF wanders against it within a flight and the daemon flies
# the estimate. Measured 2026-12-17, hovers through the relay right after the take-off, from the
# hover point: clean 0.64 and 1.43 m in 8 s (the first flight after PX4's boot: the estimate itself
# moved 0.89 m, the EKF-vs-truth offset 0.60 m), 0.63-1.55 m in 8 s under 20 % loss, 50 %
# duplication, 20 % reordering or 50 ms delay (load 2-12), 1.97 m after 12 s of degraded_link. So
# the truth only bounds a fly-away, with PX4's own slack (2.5 m, as for PX4's Hold in the sigkill
# row); the daemon's share is judged on its estimate against its setpoint (HOVER_TRACK_M), and
# degraded_link judges each 3 s phase from where it began.
HOVER_TRUTH_M = 2.5
# The daemon's tracking in a hover: |estimate - its position setpoint| from its status. Clean and
# under the link faults above: 0.24-0.68 m max (2026-12-17).
HOVER_TRACK_M = 1.0


@dataclass
class Ctx:
    """What a row gets: the PX4, a directory, and starters whose products are cleaned up."""

    px4: Px4Sitl
    tmp: Path
    stack: contextlib.ExitStack = field(default_factory=contextlib.ExitStack)
    daemons: list[DaemonRun] = field(default_factory=list)
    retried_takeoff: bool = False

    def daemon(self, config: str = "", url: str | None = None, **kw: Any) -> DaemonRun:
        d = self.stack.enter_context(run_daemon(self.px4, self.tmp, config, url=url, name=f"daemon{len(self.daemons) + 1}", **kw))
        self.daemons.append(d)
        return d

    def relay(self) -> Relay:
        return self.stack.enter_context(Relay.for_px4(self.px4))


@contextlib.contextmanager
def context(px4: Px4Sitl, tmp: Path) -> Iterator[Ctx]:
    ctx = Ctx(px4, tmp)
    with ctx.stack:
        yield ctx


# ---------------------------------------------------------------------------- helpers
def speed(tr: Truth) -> float:
    return math.sqrt(sum(v * v for v in tr.vel_ned))


def dist(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    return math.sqrt(sum((x - y) ** 2 for x, y in zip(a, b)))


def takeoff(px4: Px4Sitl, d: DaemonRun, alt_m: float = ALT_M) -> Truth:
    """``offboardd ctl takeoff ALT`` (the real command line); the truth once PX4 reports OFFBOARD,
    the vehicle is up ALT (within the EKF's slack) and nearly still, and the daemon's take-off is done."""
    ground = px4.truth.truth().alt_m
    r = d.cli("takeoff", f"{alt_m:g}")
    check(r.returncode == 0, f"ctl takeoff: rc {r.returncode}: {r.stdout}{r.stderr}")
    tr = px4.truth.wait_for(
        lambda t: t.armed and t.mode == OFFBOARD and abs(t.alt_m - ground - alt_m) < EKF_HEIGHT_SLACK_M and speed(t) < 0.3,
        sim_timeout_s=40.0, what=f"take-off to {alt_m} m (PX4 OFFBOARD, truth)")
    d.wait_status(lambda st: st["state"] == "engaged" and bool((st.get("setpoint") or {}).get("auto_done")), 20.0,
                  "take-off done")
    return px4.truth.truth()


def fly(ctx: Ctx, config: str = "", url: str | None = None, **kw: Any) -> tuple[DaemonRun, Truth]:
    """A daemon hovering at ALT_M. The row's subject is the fault after this, not the take-off
    (tests/px4/test_px4_flight.py judges that): when the daemon refused its own take-off cleanly
    (``engage_failed``: e.g. PX4's OFFBOARD not confirmed in time on a host at load 20+) and PX4 is
    back disarmed on the ground, the take-off is tried once more."""
    d = ctx.daemon(config, url=url, **kw)
    d.wait_ready()
    try:
        return d, takeoff(ctx.px4, d)
    except Exception:
        if not any(ev.get("event") == "engage_failed" for ev in d.events()):
            raise
    px4 = ctx.px4
    px4.truth.wait_for(lambda t: not t.armed and speed(t) < 0.2, 20.0, "disarmed after the refused take-off")
    d.wait_status(lambda st: st["state"] == "standby" and not st["armed"], 20.0, "standby after the refused take-off")
    ctx.retried_takeoff = True
    return d, takeoff(px4, d)


def first_mode(samples: list[Truth], modes: tuple[str, ...], t0: float) -> Truth | None:
    return next((s for s in samples if s.t_s >= t0 and s.mode in modes), None)


def reach_mode(px4: Px4Sitl, modes: tuple[str, ...], t0: float, bound_s: float, samples: list[Truth]) -> float:
    """PX4 s from ``t0`` to the first sample in ``modes`` (recorded in ``samples``); fails past the bound."""
    with contextlib.suppress(Exception):
        px4.truth.wait_for(lambda t: t.mode in modes, bound_s + 2.0, f"mode {modes}")
    s = first_mode(samples, modes, t0)
    seen = sorted({x.mode for x in samples if x.t_s >= t0})
    check(s is not None, f"PX4 not in {modes} within {bound_s + 2.0:g} s; modes seen {seen}")
    dt = s.t_s - t0  # type: ignore[union-attr]
    check(dt <= bound_s, f"PX4 in {s.mode} after {dt:.2f} s > bound {bound_s:g} s")  # type: ignore[union-attr]
    return dt


def stays(px4: Px4Sitl, mode: str, seconds: float, what: str) -> list[Truth]:
    """Watch ``seconds`` of PX4 time; every sample in ``mode`` (never re-taken, never fought)."""
    with px4.truth.record() as rec:
        px4.truth.sleep_sim(seconds)
    bad = sorted({s.mode for s in rec if s.mode != mode})
    check(not bad, f"{what}: left {mode} within {seconds:g} s: {bad}")
    return rec


def hovered_within(rec: list[Truth], p0: tuple[float, float, float], bound_m: float) -> float:
    dev = max(dist(s.pos_ned, p0) for s in rec)
    check(dev <= bound_m, f"moved {dev:.2f} m > {bound_m:g} m from the hover point (truth)")
    return dev


class TrackWatch:
    """Polls the daemon's status (10 Hz, a thread) while a fault is on: the largest distance
    between its position estimate and its position setpoint, i.e. how well it flies what it
    believes, apart from the EKF's wander against the truth."""

    def __init__(self, d: DaemonRun) -> None:
        self.d = d
        self.errs: list[float] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="track-watch", daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            with contextlib.suppress(Exception):  # a status that cannot be had is no sample
                st = self.d.status()
                sp = (st.get("setpoint") or {}).get("pos_sp_ned")
                if sp and st.get("position_ned"):
                    self.errs.append(dist(st["position_ned"], sp))
            self._stop.wait(0.1)

    def __enter__(self) -> "TrackWatch":
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=10.0)

    def check(self, bound_m: float, what: str) -> float:
        check(len(self.errs) >= 5, f"{what}: only {len(self.errs)} status samples with a position setpoint")
        worst = max(self.errs)
        check(worst <= bound_m, f"{what}: estimate {worst:.2f} m from the daemon's setpoint > {bound_m:g} m")
        return worst


def failsafe_reasons(d: DaemonRun) -> tuple[str, ...]:
    return tuple(str(ev.get("reason")) for ev in d.events() if ev.get("event") == "failsafe")


def alive(d: DaemonRun) -> dict[str, Any]:
    check(d.proc.poll() is None, f"daemon exited with {d.proc.returncode}\n{d.tail()}")
    return d.status()


def not_engaged(d: DaemonRun, what: str) -> dict[str, Any]:
    st = alive(d)
    check(st["state"] in ("failsafe", "released", "standby"), f"{what}: daemon still {st['state']}")
    return st


# ---------------------------------------------------------------------------- rows
def row_sigterm(ctx: Ctx) -> Result:
    px4 = ctx.px4
    d, _ = fly(ctx)
    with px4.truth.record() as rec:
        t0 = px4.truth.truth().t_s
        d.signal(signal.SIGTERM)
        dt = reach_mode(px4, (HOLD,), t0, 2.0, rec)
        try:
            d.proc.wait(20.0)
        except Exception:
            raise RowFailed("daemon did not exit within 20 s of SIGTERM")
    check(d.proc.returncode == 0, f"exit status {d.proc.returncode}\n{d.tail()}")
    evs = [ev for ev in d.events() if ev.get("event") == "shutdown_hold"]
    check(bool(evs) and evs[0].get("result") == "ok", f"no shutdown_hold ok in the log: {evs}")
    stays(px4, HOLD, 2.0, "after exit")
    return Result(True, dt, "Hold, exit 0", ("shutdown_hold",))


def row_sigkill(ctx: Ctx) -> Result:
    px4 = ctx.px4
    d, hover = fly(ctx)
    loss_t = float(px4.param_get("COM_OF_LOSS_T"))
    with px4.truth.record() as rec:
        t0 = px4.truth.truth().t_s
        d.kill()
        dt = reach_mode(px4, (HOLD,), t0, loss_t + 0.5, rec)
    p_hold = px4.truth.truth().pos_ned
    # a second daemon re-attaches and does not touch the vehicle
    d2 = ctx.daemon()
    st = d2.wait_status(lambda s: s.get("connected") and s.get("position_ned") is not None
                        and s.get("flight_mode") not in (None, "UNKNOWN"), 40.0, "restarted daemon attached")
    rec2 = stays(px4, HOLD, 3.0, "restarted daemon")
    check(all(s.armed for s in rec2), "disarmed by the restarted daemon")
    st = alive(d2)
    check(st["state"] in ("standby", "released"), f"restarted daemon in {st['state']}")
    check(st["loop"]["setpoints_sent"] == 0, f"restarted daemon sent {st['loop']['setpoints_sent']} setpoints")
    # PX4's own Hold on its EKF wanders by a metre or so against the truth: the bound is PX4's, the
    # proof that the daemon kept its hands off is the 0 setpoints and the unchanged mode
    dev = hovered_within(rec2, p_hold, 2.5)
    return Result(True, dt, f"PX4 offboard loss -> Hold {dt:.2f} s after the kill (COM_OF_LOSS_T {loss_t:g}); "
                  f"restarted daemon {st['state']}, 0 setpoints, vehicle moved {dev:.2f} m", ())


def _gcs_mode(ctx: Ctx, px4_cmd: str, want: str) -> Result:
    px4 = ctx.px4
    d, _ = fly(ctx)
    with px4.truth.record() as rec:
        t0 = px4.truth.truth().t_s
        px4.shell("commander", "mode", px4_cmd)
        dt = reach_mode(px4, (want,), t0, 1.0, rec)
    st = d.wait_status(lambda s: s["state"] != "engaged", 3.0, "daemon released after the GCS mode switch")
    rec = stays(px4, want, 3.0, "after the GCS mode switch (daemon must not fight)")
    st = alive(d)
    check(st["state"] == "released", f"daemon {st['state']} (want released)")
    ev = [e for e in d.events() if e.get("event") == "vehicle_taken_over"]
    check(bool(ev), "no vehicle_taken_over in the daemon's log")
    check(all(s.armed for s in rec), "disarmed")
    return Result(True, dt, f"PX4 {want}; daemon released (by {st.get('released_by')}), not fought for 3 s",
                  ("vehicle_taken_over",))


def row_gcs_hold(ctx: Ctx) -> Result:
    return _gcs_mode(ctx, "auto:loiter", HOLD)


def row_gcs_posctl(ctx: Ctx) -> Result:
    """Measured: PX4 refuses POSCTL from a ground station's command when it has no manual control
    input (no RC, no joystick MANUAL_CONTROL here): it logs 'notify negative' and stays OFFBOARD.
    Then nothing is taken from the daemon, which must simply keep flying."""
    px4 = ctx.px4
    d, hover = fly(ctx)
    mark = len(px4.log_text())
    px4.shell("commander", "mode", "posctl")
    rec = stays(px4, OFFBOARD, 3.0, "after the refused POSCTL switch")
    said = px4.log_text()[mark:]
    check("notify negative" in said, f"PX4 did not log its refusal: {said.strip()[-300:]}")
    st = alive(d)
    check(st["state"] == "engaged", f"daemon {st['state']}")
    dev = hovered_within(rec, hover.pos_ned, HOVER_TRUTH_M)
    return Result(True, None, f"PX4 refused POSCTL (no manual control): stayed OFFBOARD, daemon engaged, dev {dev:.2f} m", ())


def row_loop_stall(ctx: Ctx) -> Result:
    px4 = ctx.px4
    # Measured with the watchdog's stop disabled: PX4's own offboard loss fires 1.00 s into the stall
    # ("Failsafe activated" in PX4's log), so a Hold within 0.7 s with no PX4 failsafe is the watchdog's.
    stall_s = 0.9
    d, _ = fly(ctx, "failsafe:\n  loop_stall_s: 0.4\n", argv=["-m", "tests.px4.stall_probe", "run"],
               env_extra={"OFFBOARDD_STALL_S": str(stall_s)})
    log_mark = len(px4.log_text())
    with px4.truth.record() as rec:
        t0 = px4.truth.truth().t_s
        d.signal(signal.SIGUSR1)
        dt = reach_mode(px4, (HOLD,), t0, 0.7, rec)
    stays(px4, HOLD, 3.0, "after the stall (no silent re-take)")
    reasons = failsafe_reasons(d)
    check("loop_stalled" in reasons, f"failsafe reasons {reasons}")
    px4_said = px4.log_text()[log_mark:]
    check("Failsafe" not in px4_said and "offboard" not in px4_said.lower(),
          f"PX4 saw the stream go stale (its own failsafe): {px4_said.strip()[-400:]}")
    alive(d)
    return Result(True, dt, f"watchdog -> Hold {dt:.2f} s into a {stall_s} s stall; PX4 logged no failsafe", ("loop_stalled",))


def _relay_fly(ctx: Ctx, config: str = "") -> tuple[Relay, DaemonRun, Truth]:
    relay = ctx.relay()
    d, hover = fly(ctx, config, url=relay.daemon_url)
    return relay, d, hover


def row_link_loss_short(ctx: Ctx) -> Result:
    """Telemetry gone 0.8 s (down only): longer than position_stale_s (0.5 here), and PX4 keeps
    getting setpoints (no offboard loss of its own): a Hold can only be the daemon's."""
    px4 = ctx.px4
    relay, d, _ = _relay_fly(ctx)
    with px4.truth.record() as rec:
        t0 = px4.truth.truth().t_s
        relay.set_fault("down", blackhole=True)
        px4.truth.sleep_sim(0.8)
        relay.clear()
        dt = reach_mode(px4, (HOLD,), t0, 1.0, rec)
    stays(px4, HOLD, 3.0, "after the link returned (no re-take)")
    reasons = failsafe_reasons(d)
    check(any(r in ("position_stale", "attitude_stale") for r in reasons), f"failsafe reasons {reasons}")
    alive(d)
    return Result(True, dt, "daemon's stale-position failsafe -> Hold", reasons)


def row_link_loss_long(ctx: Ctx) -> Result:
    """Both ways gone 5 s: the daemon's Hold cannot reach PX4, PX4's own offboard loss holds; when
    the link returns the daemon must not re-take (PX4 would return to OFFBOARD on new setpoints)."""
    px4 = ctx.px4
    relay, d, _ = _relay_fly(ctx)
    loss_t = float(px4.param_get("COM_OF_LOSS_T"))
    with px4.truth.record() as rec:
        t0 = px4.truth.truth().t_s
        relay.set_fault("both", blackhole=True)
        dt = reach_mode(px4, (HOLD,), t0, loss_t + 0.5, rec)
        px4.truth.sleep_sim(max(0.0, 5.0 - (px4.truth.truth().t_s - t0)))
        relay.clear()
    stays(px4, HOLD, 4.0, "after the link returned (no re-take)")
    reasons = failsafe_reasons(d)
    check(bool(reasons), "no failsafe in the daemon's log")
    st = not_engaged(d, "after link loss")
    return Result(True, dt, f"PX4 offboard loss -> Hold; link back after 5 s: not re-taken, daemon {st['state']}", reasons)


def row_heartbeat_loss(ctx: Ctx) -> Result:
    """Only PX4's HEARTBEATs dropped (telemetry flows): link_lost after link_lost_s (3 s)."""
    px4 = ctx.px4
    relay, d, _ = _relay_fly(ctx)
    with px4.truth.record() as rec:
        t0 = px4.truth.truth().t_s
        relay.set_fault("down", drop_pct=100, msg_ids=["HEARTBEAT"])
        dt = reach_mode(px4, (HOLD,), t0, 4.0, rec)
    relay.clear()
    stays(px4, HOLD, 3.0, "after the heartbeats returned")
    reasons = failsafe_reasons(d)
    check("link_lost" in reasons, f"failsafe reasons {reasons}")
    alive(d)
    return Result(True, dt, "link_lost -> Hold", reasons)


def row_odometry_loss(ctx: Ctx) -> Result:
    """Only ODOMETRY (the daemon's position source) dropped: position_stale -> Hold."""
    px4 = ctx.px4
    relay, d, _ = _relay_fly(ctx)
    with px4.truth.record() as rec:
        t0 = px4.truth.truth().t_s
        relay.set_fault("down", drop_pct=100, msg_ids=["ODOMETRY", "LOCAL_POSITION_NED"])
        dt = reach_mode(px4, (HOLD,), t0, 1.0, rec)
    relay.clear()
    stays(px4, HOLD, 3.0, "after the position stream returned")
    reasons = failsafe_reasons(d)
    check("position_stale" in reasons, f"failsafe reasons {reasons}")
    alive(d)
    return Result(True, dt, "position_stale -> Hold", reasons)


def row_delay_200ms(ctx: Ctx) -> Result:
    """0.2 s each way (0.4 s round trip) > link_latency_max_s 0.15: link_latency -> Hold."""
    px4 = ctx.px4
    relay, d, _ = _relay_fly(ctx)
    with px4.truth.record() as rec:
        t0 = px4.truth.truth().t_s
        relay.set_fault("both", delay_s=0.2)
        dt = reach_mode(px4, (HOLD,), t0, 6.0, rec)
    relay.clear()
    stays(px4, HOLD, 3.0, "after the delay ended")
    reasons = failsafe_reasons(d)
    # samples keep coming, 0.2 s late (an age under position_stale_s): only the round trip shows it
    check(reasons[:1] == ("link_latency",), f"failsafe reasons {reasons} (want link_latency first)")
    alive(d)
    return Result(True, dt, "link_latency -> Hold", reasons)


def row_position_frozen(ctx: Ctx) -> Result:
    """ODOMETRY and LOCAL_POSITION_NED keep arriving but repeat one frame (the relay's freeze_ids:
    same bytes, so the same vehicle timestamp: a frozen estimate). The daemon drops a repeated
    timestamp, so the estimate's age grows: position_stale (0.5 s here) -> Hold."""
    px4 = ctx.px4
    relay, d, hover = _relay_fly(ctx)
    with px4.truth.record() as rec:
        t0 = px4.truth.truth().t_s
        relay.set_fault("down", freeze_ids=["ODOMETRY", "LOCAL_POSITION_NED"])
        dt = reach_mode(px4, (HOLD,), t0, 1.0, rec)
        px4.truth.sleep_sim(1.0)
    relay.clear()
    stays(px4, HOLD, 3.0, "after the estimate moved again (no re-take)")
    reasons = failsafe_reasons(d)
    check(reasons[:1] == ("position_stale",), f"failsafe reasons {reasons} (want position_stale first)")
    check(any(ev.get("event") == "position_timestamp_repeated" for ev in d.events()), "no position_timestamp_repeated in the log")
    dev = hovered_within(rec, hover.pos_ned, HOVER_TRUTH_M)
    alive(d)
    s = relay.stats["down"]
    return Result(True, dt, f"position_stale -> Hold; moved {dev:.2f} m (truth); {s.frozen} frames frozen", reasons)


def _keeps_flying(ctx: Ctx, seconds: float, bound_m: float, **fault: Any) -> Result:
    px4 = ctx.px4
    relay, d, hover = _relay_fly(ctx)
    relay.set_fault("both", **fault)
    try:
        with TrackWatch(d) as tw:
            rec = stays(px4, OFFBOARD, seconds, f"under {fault}")
    finally:
        relay.clear()
    track = tw.check(HOVER_TRACK_M, f"under {fault}")
    dev = hovered_within(rec, hover.pos_ned, bound_m)
    st = alive(d)
    check(st["state"] == "engaged", f"daemon {st['state']}")
    check(not failsafe_reasons(d), f"failsafe {failsafe_reasons(d)}")
    s = relay.stats
    return Result(True, None, f"kept flying OFFBOARD {seconds:g} s, max dev {dev:.2f} m (truth), tracking {track:.2f} m (estimate); relay "
                  f"down {s['down'].as_dict()} up {s['up'].as_dict()}", ())


def row_delay_50ms(ctx: Ctx) -> Result:
    return _keeps_flying(ctx, 8.0, HOVER_TRUTH_M, delay_s=0.05)


def row_packet_loss_20(ctx: Ctx) -> Result:
    # 20 % of every message id, never two in a row: random 20 % loss also loses two of PX4's 1 Hz
    # heartbeats in a row now and then (a 3 s gap: MAVSDK's disconnect, the daemon's link_lost;
    # measured 2026-12-17: link_lost 3.02 s into one such run), so it has no single outcome.
    return _keeps_flying(ctx, 8.0, HOVER_TRUTH_M, drop_1_in=5)


def row_duplication_50(ctx: Ctx) -> Result:
    return _keeps_flying(ctx, 8.0, HOVER_TRUTH_M, dup_pct=50)


def row_reorder_20(ctx: Ctx) -> Result:
    return _keeps_flying(ctx, 8.0, HOVER_TRUTH_M, reorder_pct=20)


def row_degraded_link(ctx: Ctx) -> Result:
    """One flight through the relay: 3 s each of 20 % loss, 50 % duplication, 20 % reordering and a
    50 ms delay each way (all below the daemon's bounds: keeps flying OFFBOARD), then the link cut
    both ways (PX4's offboard loss -> Hold; not re-taken when it returns). The tier's share of the
    link rows; the matrix flies each separately too."""
    px4 = ctx.px4
    relay, d, hover = _relay_fly(ctx)
    phases = (("loss 20 %", {"drop_1_in": 5}), ("dup 50 %", {"dup_pct": 50}), ("reorder 20 %", {"reorder_pct": 20}),
              ("delay 50 ms", {"delay_s": 0.05}))
    devs = []
    for what, fault in phases:
        relay.set_fault("both", **fault)
        with TrackWatch(d) as tw:
            rec = stays(px4, OFFBOARD, 3.0, f"under {what}")
        track = tw.check(HOVER_TRACK_M, f"under {what}")
        devs.append(f"{what} {max(dist(s.pos_ned, rec[0].pos_ned) for s in rec):.2f} m (tracking {track:.2f} m)")
        hovered_within(rec, rec[0].pos_ned, HOVER_TRUTH_M)
    relay.clear()
    check(not failsafe_reasons(d), f"failsafe under a degraded link: {failsafe_reasons(d)}")
    check(alive(d)["state"] == "engaged", "not engaged after the degraded phases")
    loss_t = float(px4.param_get("COM_OF_LOSS_T"))
    with px4.truth.record() as rec:
        t0 = px4.truth.truth().t_s
        relay.set_fault("both", blackhole=True)
        dt = reach_mode(px4, (HOLD,), t0, loss_t + 0.5, rec)
        px4.truth.sleep_sim(2.0)
        relay.clear()
    stays(px4, HOLD, 3.0, "after the link returned (no re-take)")
    not_engaged(d, "after the cut")
    return Result(True, dt, f"kept flying (max dev: {', '.join(devs)}); cut -> PX4 Hold; not re-taken", failsafe_reasons(d))


def row_px4_reboot(ctx: Ctx) -> Result:
    """PX4 dies mid-flight (its process stopped) and a fresh PX4 boots on the same instance (same
    ports, system id, fresh parameters; SIH starts it on the ground): the daemon stops commanding,
    re-attaches to the new PX4 in standby without touching it (no arm, no setpoint, PX4 stays in
    its boot Hold), and flies it again only when asked (a new take-off)."""
    px4 = ctx.px4
    d, _ = fly(ctx)
    inst, params = px4.instance, dict(px4.boot_params)
    px4.mark_dirty("rebooted by the px4_reboot row")
    px4.close()
    t_kill = time.monotonic()
    # no PX4, so no PX4 clock: a wall bound, generous (MAVSDK's disconnect alone is 3 s)
    st = alive(d)
    while st["state"] == "engaged" and time.monotonic() - t_kill < 15.0:
        time.sleep(0.1)
        st = alive(d)
    t_left = time.monotonic() - t_kill
    check(st["state"] != "engaged", "still engaged 15 s after PX4 died")
    reasons = failsafe_reasons(d)
    new = ctx.stack.enter_context(start_px4(params=params, preferred_instance=inst))
    check(new.instance == inst, f"instance {inst} was taken meanwhile (got {new.instance}): the daemon listens on {inst}'s port")
    d.px4 = new
    ctx.px4 = new
    st = d.wait_status(lambda s: s["state"] == "standby" and bool(s.get("connected")) and s.get("position_ned") is not None
                       and s.get("flight_mode") not in (None, "UNKNOWN"), 40.0, "re-attached to the rebooted PX4")
    sent = st["loop"]["setpoints_sent"]
    rec = stays(new, HOLD, 3.0, "the rebooted PX4 (the daemon must not touch it)")
    check(not any(s.armed for s in rec), "the rebooted PX4 got armed")
    st = alive(d)
    check(st["state"] == "standby", f"daemon {st['state']} beside the rebooted PX4")
    check(st["loop"]["setpoints_sent"] == sent, f"{st['loop']['setpoints_sent'] - sent} setpoints sent to the rebooted PX4")
    d.wait_ready()
    takeoff(new, d)  # re-engaged on request: flies the new PX4
    return Result(True, None, f"left engaged {t_left:.1f} s (wall) after PX4 died ({', '.join(reasons) or 'no failsafe'}); "
                  f"re-attached in standby, 0 setpoints and PX4 in Hold for 3 s; take-off on request flew it", reasons)


def row_battery(ctx: Ctx) -> Result:
    """PX4's battery simulator drains in flight (SIM_BAT_DRAIN 30 s, floor SIM_BAT_MIN_PCT 0):
    the daemon's battery_land_pct (15 %) comes before PX4's critical 7 % -> the daemon lands."""
    px4 = ctx.px4
    d, _ = fly(ctx)
    px4.mark_dirty("battery drained")
    px4.param_set("SIM_BAT_MIN_PCT", 0)
    px4.param_set("SIM_BAT_DRAIN", 30)
    with px4.truth.record() as rec:
        t0 = px4.truth.truth().t_s
        dt = reach_mode(px4, (LAND,), t0, 40.0, rec)
        ground = min(s.alt_m for s in rec) - 0.0
    reasons = failsafe_reasons(d)
    check("battery_low" in reasons, f"failsafe reasons {reasons}")
    tr = px4.truth.wait_for(lambda t: not t.armed and speed(t) < 0.2, 60.0, "landed and disarmed")
    pct = [e.get("value") for e in d.events() if e.get("event") == "failsafe" and e.get("reason") == "battery_low"]
    alive(d)
    return Result(True, dt, f"battery_low at {pct[0] if pct else '?'} % -> PX4 Land, landed and disarmed", reasons)


def row_geofence(ctx: Ctx) -> Result:
    """The daemon's own fence 3 m north of the hover point; flying north at 1 m/s breaches it."""
    px4 = ctx.px4
    n = px4.truth.truth().pos_ned[0]
    fence_n = round(n + 3.0, 1)
    cfg = f"failsafe:\n  geofence:\n    enabled: true\n    north_m: [-500.0, {fence_n}]\n"
    d, hover = fly(ctx, cfg)
    with px4.truth.record() as rec:
        r = d.cli("velocity", "1", "0", "0", "--for", "8")
        check(r.returncode in (0, 1), f"ctl velocity: {r.stdout}{r.stderr}")  # 1: it may wait and report the failsafe
        # from when the vehicle is moving north (the ctl process itself takes seconds on a loaded host)
        moving = next((s for s in rec if s.vel_ned[0] > 0.5), None)
        if moving is None:
            moving = px4.truth.wait_for(lambda t: t.vel_ned[0] > 0.5 or t.mode == HOLD, 10.0, "moving north")
        dt = reach_mode(px4, (HOLD,), moving.t_s, 10.0, rec)
    stays(px4, HOLD, 2.0, "after the breach")
    reasons = failsafe_reasons(d)
    check("geofence_north" in reasons, f"failsafe reasons {reasons}")
    tr = px4.truth.truth()
    check(tr.pos_ned[0] < fence_n + 4.0, f"stopped {tr.pos_ned[0] - fence_n:.2f} m past the fence")
    return Result(True, None, f"geofence_north -> Hold {dt:.2f} s after it began to move north (1 m/s, fence 3 m ahead); stopped "
                  f"{tr.pos_ned[0] - fence_n:+.2f} m from the fence (truth)", reasons)


def row_arming_refused(ctx: Ctx) -> Result:
    """A pre-arm check failing in PX4: POSCTL chosen on the ground (a ground station's mode
    command) with no manual control input (no RC, no joystick): PX4's ``commander check`` fails
    and PX4 refuses to arm. ``ctl takeoff`` must end in a clean refusal carrying PX4's answer;
    the vehicle stays disarmed, unmoved, in the mode it was put in."""
    px4 = ctx.px4
    px4.shell("commander", "mode", "posctl")
    px4.truth.wait_for(lambda t: t.mode == "POSCTL", 5.0, "POSCTL on the ground")
    ok, said = False, ""
    for _ in range(10):  # commander re-runs its checks for the new mode within a second or so
        ok, said = px4.preflight_ok()
        if not ok:
            break
        px4.truth.sleep_sim(0.5)
    check(not ok, f"PX4's pre-arm check passes in POSCTL with no manual control: {said}")
    d = ctx.daemon()
    d.wait_ready(armable=False)  # PX4 is not ready to arm here: that is the row
    t_before = px4.truth.truth()
    n_ev = len(d.events())
    with px4.truth.record() as rec:
        r = d.cli("takeoff", "3")
        # Either the daemon refuses up front (PX4 reports itself not armable: ctl exits non-zero with
        # the reason) or it tries, PX4 refuses the arm and the daemon logs engage_failed.
        if r.returncode == 0:
            d.wait_status(lambda s: s["state"] == "standby" and any(e.get("event") == "engage_failed" for e in d.events()[n_ev:]),
                          15.0, "engage failed, back in standby")
        px4.truth.sleep_sim(2.0)
    check(not any(s.armed for s in rec), "PX4 armed")
    check(all(s.mode == t_before.mode for s in rec), f"mode changed: {sorted({s.mode for s in rec})}")
    check(max(dist(s.pos_ned, t_before.pos_ned) for s in rec) < 0.2, "the vehicle moved")
    ev = [e for e in d.events()[n_ev:] if e.get("event") == "engage_failed"]
    if r.returncode == 0:
        err = str(ev[-1].get("error"))
        check("arm" in err.lower(), f"engage_failed without the arming refusal: {ev[-1]}")
    else:
        err = (r.stdout + r.stderr).strip()
        check(bool(err) and r.returncode not in (64, 69), f"ctl takeoff rc {r.returncode} without a reason: {err!r}")
    st = alive(d)
    check(st["state"] == "standby", f"daemon {st['state']}")
    return Result(True, None, f"refused: {err[:160]!r}; ctl rc {r.returncode}; PX4 disarmed in {t_before.mode}, unmoved; PX4 said: "
                  f"{said.splitlines()[-1] if said else ''}", ("engage_failed" if ev else "refused up front",))


@dataclass(frozen=True)
class Row:
    name: str
    fault: str
    how: str
    expected: str
    bound_s: float | None
    run: Callable[[Ctx], Result]


ROWS: tuple[Row, ...] = (
    Row("sigterm", "SIGTERM mid-flight", "SIGTERM to `offboardd run`", "Hold, then exit 0 (shutdown_hold ok)", 2.0, row_sigterm),
    Row("sigkill", "daemon SIGKILLed mid-flight", "SIGKILL to `offboardd run`, then a second `offboardd run`",
        "PX4's offboard loss (COM_OBL_RC_ACT=5) -> Hold within COM_OF_LOSS_T + 0.5 s; the restarted daemon attaches, sends no setpoint, vehicle stays armed in Hold (within 2.5 m: PX4's Hold on its EKF)", 1.5, row_sigkill),
    Row("gcs_hold", "ground station switches to Hold", "`commander mode auto:loiter` in PX4 (what a GCS's DO_SET_MODE ends in)",
        "PX4 Hold; daemon released (vehicle_taken_over), not fought for 3 s", 1.0, row_gcs_hold),
    Row("gcs_posctl", "ground station switches to Position", "`commander mode posctl` in PX4",
        "PX4 refuses POSCTL with no manual control input (no RC/joystick here): stays OFFBOARD, daemon keeps flying (within 2.5 m, truth)", None, row_gcs_posctl),
    Row("loop_stall", "event loop stalled 0.9 s", "loop_stall_s 0.4; SIGUSR1 -> time.sleep(0.9) inside the daemon's event loop (tests/px4/stall_probe.py)",
        "watchdog thread -> Hold during the stall (within 0.7 s of its start, before PX4's 1 s offboard loss could), loop_stalled; PX4 logs no failsafe; no re-take", 0.7, row_loop_stall),
    Row("link_loss_short", "telemetry lost 0.8 s", "relay: PX4 -> daemon blackholed 0.8 s (setpoints still reach PX4)",
        "position_stale (0.5 s) -> the daemon's Hold (PX4 has no offboard loss of its own here); no re-take after", 1.0, row_link_loss_short),
    Row("link_loss_long", "link lost both ways 5 s", "relay: both directions blackholed 5 s",
        "PX4's offboard loss -> Hold within COM_OF_LOSS_T + 0.5 s; link back: not re-taken", 1.5, row_link_loss_long),
    Row("heartbeat_loss", "heartbeats lost, telemetry flows", "relay: HEARTBEAT frames dropped PX4 -> daemon",
        "link_lost -> Hold within link_lost_s + 1 s", 4.0, row_heartbeat_loss),
    Row("position_loss", "position stream lost", "relay: ODOMETRY and LOCAL_POSITION_NED frames dropped",
        "position_stale -> Hold", 1.0, row_odometry_loss),
    Row("position_frozen", "position frozen (same message repeated)", "relay: ODOMETRY and LOCAL_POSITION_NED frames replaced by the first one after the injection (freeze_ids)",
        "repeated vehicle timestamps dropped -> position_stale (0.5 s) -> Hold within 1 s; no re-take", 1.0, row_position_frozen),
    Row("delay_200ms", "link delayed 200 ms each way", "relay: delay_s 0.2 both directions",
        "0.4 s round trip (PING) > link_latency_max_s 0.15: link_latency -> Hold", 6.0, row_delay_200ms),
    Row("delay_50ms", "link delayed 50 ms each way", "relay: delay_s 0.05 both directions, 8 s",
        "0.1 s round trip < 0.15: keeps flying OFFBOARD, no failsafe, within 2.5 m (truth) and 1 m of its setpoint (estimate)", None, row_delay_50ms),
    Row("packet_loss_20", "packet loss 20 %", "relay: every 5th frame of each message id lost, both directions (drop_1_in 5: never two heartbeats in a row), 8 s",
        "keeps flying OFFBOARD, no failsafe, within 2.5 m (truth) and 1 m of its setpoint (estimate) (a 0.5 s gap needs ~20 losses in a row)", None, row_packet_loss_20),
    Row("duplication_50", "datagrams duplicated 50 %", "relay: dup_pct 50 both directions, 8 s",
        "keeps flying OFFBOARD, no failsafe, within 2.5 m (truth) and 1 m of its setpoint (estimate)", None, row_duplication_50),
    Row("reorder_20", "datagrams reordered 20 %", "relay: reorder_pct 20 both directions (held back past the next), 8 s",
        "keeps flying OFFBOARD, no failsafe, within 2.5 m (truth) and 1 m of its setpoint (estimate)", None, row_reorder_20),
    Row("degraded_link", "loss, duplication, reordering, delay, then a cut", "relay, both ways, 3 s each: 20 % loss (every 5th frame of each id), 50 % dup, 20 % reorder, 50 ms delay; then blackholed 2 s",
        "keeps flying OFFBOARD within 2.5 m (truth) and 1 m of its setpoint (estimate) through the four; the cut -> PX4's offboard loss Hold within COM_OF_LOSS_T + 0.5 s, not re-taken", 1.5, row_degraded_link),
    Row("px4_reboot", "PX4 restarted mid-flight", "PX4's process stopped in a hover, a fresh PX4 started on the same instance (on the ground)",
        "daemon leaves engaged, re-attaches in standby without touching the new PX4 (0 setpoints, Hold, disarmed, 3 s); a take-off on request flies it", None, row_px4_reboot),
    Row("battery_drain", "battery drained by PX4's simulator", "SIM_BAT_MIN_PCT 0, SIM_BAT_DRAIN 30 s in flight",
        "daemon battery_low (15 %) -> PX4 Land, landed and disarmed", 40.0, row_battery),
    Row("geofence", "the daemon's geofence breached", "fence north_m max 3 m ahead; `ctl velocity 1 0 0 --for 8`",
        "geofence_north -> Hold, stopped within 4 m past the fence (truth)", None, row_geofence),
    Row("arming_refused", "arming refused by PX4", "`commander mode posctl` on the ground with no manual control input: PX4's pre-arm check fails; `ctl takeoff 3`",
        "engage fails with PX4's refusal; standby, vehicle disarmed, unmoved, mode unchanged", None, row_arming_refused),
)

# sim rows that real PX4 SITL cannot produce without changing PX4 (name: why)
SIM_ONLY: dict[str, str] = {
    "estimate_jump_reset": "not flown: needs an EKF2 reset on demand (the sim's estimate_jump); none tried from outside PX4",
    "estimate_small_reset": "as estimate_jump_reset",
    "estimate_jump_no_reset": "as estimate_jump_reset",
    "estimate_invalid": "not flown: needs EKF2 to declare its position invalid in flight (a GPS loss in SIH); not tried here",
    "pilot_rc_override": "not flown: no RC in this SITL (the override needs stick input, an RC or MANUAL_CONTROL)",
    "offboard_refused": "sim row injects at the daemon's vehicle boundary: PX4 does not refuse OFFBOARD while setpoints stream",
    "hold_refused": "sim row injects at the daemon's vehicle boundary: PX4 does not refuse Hold with a valid position",
    "motor_failure": "not flown: PX4's `failure motor` (SYS_FAILURE_EN) against SIH not tried here",
    "strong_gust": "not flown: no wind injection into SIH tried here",
    "reload_broken": "vehicle-independent (config reload): the sim row covers it",
    "disk_full_flight_log": "vehicle-independent (flight-log disk): the sim row covers it",
    "telemetry_delay_200ms": "flown here as delay_200ms (the relay delays each direction)",
    "packet_loss_50": "at 50 % a stale-position gap is a matter of chance (no single outcome); packet_loss_20 flown",
}


def run_row(row: Row, px4: Px4Sitl, tmp: Path) -> Result:
    try:
        with context(px4, tmp) as ctx:
            res = row.run(ctx)
            if ctx.retried_takeoff:
                res.detail += " (take-off before the fault retried once: engage_failed on the loaded host)"
            return res
    except (RowFailed, AssertionError) as e:
        px4.mark_dirty(f"row {row.name} failed")
        return Result(False, None, str(e).splitlines()[0][:400])
    except Exception as e:  # a harness failure is a failed row, with the cause
        px4.mark_dirty(f"row {row.name} errored")
        tb = traceback.format_exception_only(type(e), e)[-1].strip()
        return Result(False, None, f"error: {tb[:400]}")


def row_by_name(name: str) -> Row:
    return next(r for r in ROWS if r.name == name)
