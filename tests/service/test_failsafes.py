"""Failsafe triggers injected through the simulated vehicle, end to end.

Each case: inject the fault while the daemon flies, wait (bounded in sim time) until the
vehicle is in Hold (or Land), check no crash and the named reason, remove the fault and engage
again: the daemon keeps running and can fly again. The sim time from injection to PX4's mode
change is printed (``fs_times``) and bounded per case.
"""

from __future__ import annotations

import asyncio

import pytest

from daemon.service import supervisor as S
from tests.service.harness import HOLD, daemon_with_sim

pytestmark = pytest.mark.timeout(300)

LAND = "AUTO_LAND"


async def _mode_source(h, t0: float, nav: str) -> str:
    """Who put the vehicle into ``nav`` after t0: "command" (us) or PX4's own failsafe."""
    events, _ = await asyncio.to_thread(h.sim.control.events)
    for e in events:
        if e.get("event") == "mode" and e.get("nav") == nav and e["t_s"] >= t0:
            return e.get("source", "?")
        if e.get("event") == "failsafe" and e["t_s"] >= t0:
            return f"failsafe:{e.get('reason')}"
    return "none"


async def _case(h, name, inject, clear, reason, bound_s, want_mode=HOLD, reengage=True, times=None, by="command"):
    t0 = (await h.truth())["t_s"]
    await inject()
    tr = await h.wait_truth(lambda t: t["mode"] == want_mode, bound_s)
    dt = tr["t_s"] - t0
    await h.until_state(lambda a: a.sv.last_failsafe is not None and a.sv.last_failsafe.t_s >= 0 and not a.sv.commanding, 5.0)
    fs = h.app.sv.last_failsafe
    print(f"fs_times {name}: reason={fs.reason} value={fs.value:.3f} bound={fs.bound} -> {tr['mode']} after {dt:.2f} s sim")
    if times is not None:
        times[name] = round(dt, 2)
    assert fs.reason in ((reason,) if isinstance(reason, str) else reason), (name, fs)
    assert not tr["crashed"]
    src = await _mode_source(h, t0, want_mode)
    assert src.startswith(by), (name, src)
    if clear is not None:
        await clear()
    if reengage:
        await h.sleep_sim(1.0)
        await h.wait_truth(lambda t: sum(v * v for v in t["vel_ned"]) < 0.04, 15.0)  # Hold has braked
        await h.until_state(lambda a: a.last_snap is not None and a.last_snap.connected and a.last_snap.odom_age_s < 0.2 and a.last_snap.link_age_s < 1.5, 10.0)
        await h.ok("engage", mode="OFFBOARD")
        await h.until_state(lambda a: a.sv.state == S.State.ENGAGED, 8.0)
        await h.sleep_sim(1.0)
        assert (await h.truth())["mode"] == "OFFBOARD"


CONFIG = """
failsafe:
  link_lost_s: 1.6  # heartbeats come at 1 Hz
  geofence:
    down_m: [-4.0, 5.0]
"""


def test_recoverable_failsafes():
    times: dict[str, float] = {}

    async def main():
        async with daemon_with_sim(CONFIG) as h:
            await h.takeoff(2.0)
            await _case(h, "position_stale", lambda: h.inject("position_stop", on=True), lambda: h.inject("position_stop", on=False), "position_stale", 1.5, times=times)
            await _case(h, "reset_jump", lambda: h.inject("estimate_jump", dn=4.0, de=0.0, dd=0.0, count_reset=True), None, "reset_jump", 1.0, times=times)
            await _case(h, "link_lost", lambda: h.inject("heartbeat_stop", on=True), lambda: h.inject("heartbeat_stop", on=False), "link_lost", 2.5, times=times)
            # whole link down: our Hold cannot arrive; PX4's own offboard loss (COM_OBL_RC_ACT=5) holds
            await _case(h, "link_drop", lambda: h.inject("link_drop", on=True), lambda: h.inject("link_drop", on=False), ("position_stale", "attitude_stale"), 2.0, times=times, by="failsafe:offboard_lost")
            assert h.app.sv.state == S.State.ENGAGED
            # a slow link (0.2 s each way): samples keep arriving, younger than position_stale_s
            # at arrival, so only the TIMESYNC round trip shows it
            await _case(h, "link_latency", lambda: h.inject("link_delay", delay_s=0.2), lambda: h.inject("link_delay", delay_s=0.0), "link_latency", 2.0, times=times)
            assert h.app.sv.state == S.State.ENGAGED
            # geofence: climb through the ceiling at 4 m; Hold overshoots a little, and engaging
            # outside the fence is refused
            await _case(h, "geofence", lambda: h.ok("velocity", vn=0.0, ve=0.0, vd=-1.0, ttl_s=10.0), None, "geofence_down", 6.0, times=times, reengage=False)
            await h.wait_truth(lambda t: sum(v * v for v in t["vel_ned"]) < 0.04, 15.0)
            if h.app.last_snap.odom.pos_ned[2] < -4.0:
                rep = await h.ctl("engage", mode="OFFBOARD")
                assert not rep["ok"] and "geofence" in rep["error"]
            assert h.app.sv.state == S.State.FAILSAFE and (await h.truth())["mode"] == HOLD
    asyncio.run(main())
    print("fs_times", times)


def test_tracking_error_then_battery_low_lands():
    times: dict[str, float] = {}
    config = """
failsafe:
  tracking_error_max_m: 1.0
  tracking_error_time_s: 0.5
"""

    async def main():
        async with daemon_with_sim(config, params={"BAT_EMERGEN_THR": 0.0}) as h:
            await h.takeoff(2.0)
            # a strong wind gust pushes the vehicle off its hold point for longer than allowed
            await _case(h, "tracking", lambda: h.inject("wind", n=0.0, e=9.0, d=0.0), lambda: h.inject("wind", n=0.0, e=0.0, d=0.0), "tracking_error", 8.0, times=times)
            # battery empty -> our land (the sim's own emergency threshold is set to 0 so that
            # it is the daemon's trigger that acts, not PX4's battery failsafe)
            await _case(h, "battery", lambda: h.inject("battery_kill"), None, "battery_low", 8.0, want_mode=LAND, reengage=False, times=times)
            tr = await h.wait_truth(lambda t: t["on_ground"], 40.0)
            assert not tr["crashed"]
            rep = await h.ctl("status")
            lf = rep["state"]["last_failsafe"]
            assert rep["ok"] and lf["reason"] == "battery_low" and lf["value"] < lf["bound"] and lf["age_s"] > 0 and lf["utc"].endswith("+00:00")
    asyncio.run(main())
    print("fs_times", times)


def test_tilt_on_motor_failure():
    """A motor stops: the vehicle tilts beyond the bound; the daemon lets go at once and commands
    Hold. (A quadrotor without a motor is not flyable, by PX4's Hold either: no claim about
    the landing, only that the daemon acts and keeps running.)"""

    async def main():
        async with daemon_with_sim("failsafe:\n  tilt_max_deg: 50\n") as h:
            await h.takeoff(3.0)
            t0 = (await h.truth())["t_s"]
            await h.inject("motor_fail", motor=0)
            await h.until_state(lambda a: a.sv.state == S.State.FAILSAFE, 3.0)
            fs = h.app.sv.last_failsafe
            tr = await h.truth()
            print(f"fs_times tilt: reason={fs.reason} value={fs.value:.1f} bound={fs.bound} at {fs.t_s - h.app.sv.since_s:.2f}; truth {tr['mode']} t={tr['t_s'] - t0:.2f} s sim")
            assert fs.reason == "tilt" and fs.value > 50.0
            assert not h.app.sv.commanding
            await h.wait_truth(lambda t: t["mode"] == HOLD or t["crashed"] or not t["armed"], 3.0)
            assert (await _mode_source(h, t0, HOLD)) in ("command", "none")
            assert (await h.ctl("status"))["ok"]  # still running and answering
    asyncio.run(main())
