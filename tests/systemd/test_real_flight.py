"""offboardd.service flying a simulated vehicle under a real systemd (a booted container):
the watchdog restart, reload, and stop while flying.

Issue 14, points 4, 5 and 6. Each test starts its own vehicle (its own ports) and its own
daemon start in the module's container. Judged by the simulator's ground truth and commander
events, by what systemd reports and by the daemon's journal; waits are bounded in sim time.
"""

from __future__ import annotations

import math
import re
import time

import pytest

from tests.systemd.realsys import HOLD, WALL_S, Service, restart_on, takeoff, wait_status

pytestmark = pytest.mark.timeout(600)

HANG_DROPIN = "/etc/systemd/system/offboardd.service.d/50-test-hang.conf"
# commander events that mean someone acted on the vehicle (tests/ops/test_ops_restart.py)
DISTURBING = {"mode", "armed", "disarmed", "arm_rejected", "disarm_rejected", "mode_rejected", "failsafe_cleared", "takeoff_done"}
HOLD_MARGIN_M = 0.5  # the estimate the vehicle holds wanders ~0.1 m; a stray setpoint moves it far more


def dist(a, b) -> float:
    return math.sqrt(sum((float(x) - float(y)) ** 2 for x, y in zip(a, b)))


@pytest.fixture
def stop_after(box):
    """Stop the daemon and the vehicles a test started, whatever happened."""
    started = []
    yield started
    box.c.run(["systemctl", "stop", "offboardd.service"], check=False)
    box.c.run(["systemctl", "reset-failed", "offboardd.service"], check=False)
    for sim in started:
        sim.stop()


@pytest.fixture
def hang_hook(box):
    """The daemon's fault hook on (SIGUSR2 blocks its event loop): only the environment changes,
    in a drop-in; the shipped unit file and its hardening stay as they are."""
    box.c.write(HANG_DROPIN, "[Service]\nEnvironment=OFFBOARDD_TEST_HANG_S=120\n")
    box.c.run(["systemctl", "daemon-reload"])
    yield
    box.c.run(["rm", "-f", HANG_DROPIN])
    box.c.run(["systemctl", "daemon-reload"])


def test_a_hung_loop_is_killed_by_the_watchdog_and_the_restart_reattaches_without_commanding(box, hang_hook, stop_after):
    """Point 4: WatchdogSec=2 and Restart=on-failure. The event loop blocks (no WATCHDOG=1);
    systemd kills the daemon, starts a new one, and the new one attaches to the vehicle PX4
    holds without sending it a single setpoint."""
    sim = box.start_sim(seed=3)
    stop_after.append(sim)
    f = restart_on(box, sim)
    svc = f.service
    assert "test_hang_armed" in [e["event"] for e in svc.events(f.cursor)]
    takeoff(svc, sim, 2.0)
    pid1 = svc.main_pid()
    cursor = box.cursor()
    box.c.run(["systemctl", "kill", "--kill-whom=main", "--signal=SIGUSR2", svc.unit])

    # the daemon's own watchdog thread ends the setpoint stream at once: PX4 holds
    tr = sim.control.wait_for(lambda t: t["mode"] == HOLD, 5.0)
    assert tr["armed"] and not tr["crashed"], tr
    # systemd: no WATCHDOG=1 for 2 s -> SIGABRT -> a restart; the new daemon comes up READY
    t_end = sim.control.truth()["t_s"] + 40.0
    wall_end = time.monotonic() + WALL_S
    while True:
        p = svc.show("MainPID", "ActiveState", "SubState", "NRestarts")
        if p["MainPID"] not in ("0", str(pid1)) and (p["ActiveState"], p["SubState"]) == ("active", "running"):
            break
        assert sim.control.truth()["t_s"] < t_end and time.monotonic() < wall_end, f"no restart: {p}"
        time.sleep(0.1)
    at_restart = sim.control.truth()
    _, events_next = sim.control.events()
    said = svc.systemd_says(cursor)
    print("systemd:\n  " + "\n  ".join(said))
    assert any(re.match(r"offboardd.service: Watchdog timeout \(limit 2s\)!", m) for m in said), said
    assert any("Failed with result 'watchdog'" in m for m in said), said
    assert any("Scheduled restart job, restart counter is at 1" in m for m in said), said
    assert p["NRestarts"] == "1", p
    hung = [e for e in svc.events(cursor) if e["event"] == "test_hang"]
    assert len(hung) == 1, hung  # it was the hang, not something else, that got it killed

    # the new daemon: connected, standby, sees PX4's Hold, and leaves it alone
    st = wait_status(svc, sim, lambda s: s["connected"] and s["flight_mode"] != "UNKNOWN" and s["position_ned"] is not None,
                     20.0, "the restarted daemon attached")
    assert st["state"] == "standby" and st["flight_mode"] == "HOLD" and st["armed"], st
    p_hold = at_restart["pos_ned"]
    worst, states = 0.0, set()
    t_watch = sim.control.truth()["t_s"]
    while True:
        tr = sim.control.sleep_sim(0.25)
        worst = max(worst, dist(tr["pos_ned"], p_hold))
        states.add(svc.status()["state"])
        assert tr["mode"] == HOLD and tr["armed"] and not tr["crashed"], tr
        if tr["t_s"] >= t_watch + 5.0:
            break
    print(f"restarted daemon watched {tr['t_s'] - t_watch:.1f} s sim: states {states}, worst drift {worst:.3f} m")
    assert states == {"standby"}
    assert worst < HOLD_MARGIN_M
    assert tr["last_setpoint_t_s"] == at_restart["last_setpoint_t_s"]  # not one setpoint since the restart
    later, _ = sim.control.events(since=events_next)
    assert not [e for e in later if e["event"] in DISTURBING], later
    new_events = [e["event"] for e in svc.events(cursor) if e.get("event")]
    assert "ready" in new_events and "engaged" not in new_events


def _with_profile(text: str, name: str = "gentle", xy_p: float = 0.8) -> str:
    """The example config with one more profile under `profiles:` (not flown unless chosen)."""
    new, n = re.subn(r"^profiles:\n", f"profiles:\n  {name}:\n    extends: sim\n    MPC_XY_P: {xy_p}\n", text, count=1, flags=re.M)
    assert n == 1
    return new


def _flying(text: str, profile: str) -> str:
    new, n = re.subn(r"^(  profile:\s*)\S+", rf"\g<1>{profile}", text, count=1, flags=re.M)
    assert n == 1
    return new


def test_reload_applies_a_valid_config_and_a_broken_one_is_rejected_while_flying(box, stop_after):
    """Point 5: `systemctl reload` (ExecReload=kill -HUP, RELOADING=1 ... READY=1)."""
    sim = box.start_sim(seed=1)
    stop_after.append(sim)
    f = restart_on(box, sim, edit=_with_profile)
    svc = f.service
    takeoff(svc, sim, 2.0)
    pid = svc.main_pid()
    assert svc.status()["profile"] == "sim"
    path = "/etc/offboardd/offboardd.yaml"
    good = _flying(box.c.read(path), "gentle")
    box.c.write(path, good, 0o644)
    cursor = box.cursor()
    r = box.c.run(["systemctl", "reload", svc.unit], check=False, timeout=WALL_S)
    assert r.returncode == 0, r.stderr
    st = wait_status(svc, sim, lambda s: s["profile"] == "gentle", 5.0, "the reloaded profile")
    assert st["state"] == "engaged", (st["last_failsafe"], st)
    assert [e["profile"] for e in svc.events(cursor) if e["event"] == "reloaded"] == ["gentle"]
    p = svc.show("MainPID", "ActiveState", "SubState")
    assert (p["MainPID"], p["ActiveState"], p["SubState"]) == (str(pid), "active", "running"), p
    said = svc.systemd_says(cursor)
    assert any(m.startswith("Reloaded offboardd.service") for m in said), said  # the reload job succeeded

    # a broken file: rejected, the old config keeps flying, the journal says why
    held = sim.control.truth()["pos_ned"]
    broken = re.sub(r"^(  rate_hz:\s*)\S+", r"\g<1>fast", good, count=1, flags=re.M)
    assert broken != good
    box.c.write(path, broken, 0o644)
    cursor = box.cursor()
    r = box.c.run(["systemctl", "reload", svc.unit], check=False, timeout=WALL_S)
    assert r.returncode == 0, r.stderr  # the signal was delivered; the daemon decides
    rejected = []
    t_end = sim.control.truth()["t_s"] + 5.0
    while not rejected:
        rejected = [e for e in svc.events(cursor, "-p", "err") if e["event"] == "reload_rejected"]
        assert sim.control.truth()["t_s"] < t_end, svc.events(cursor)
        time.sleep(0.1)
    print("journalctl -p err:", rejected)
    assert rejected[0]["file"] == path and "rate_hz" in rejected[0]["error"] and "fast" in rejected[0]["error"], rejected
    assert rejected[0]["_PRIORITY"] == 3
    tr = sim.control.sleep_sim(3.0)
    st = svc.status()
    assert st["profile"] == "gentle" and st["state"] == "engaged", (st["last_failsafe"], st)
    assert tr["mode"] == "OFFBOARD" and not tr["crashed"] and dist(tr["pos_ned"], held) < HOLD_MARGIN_M, (tr, held)
    p = svc.show("MainPID", "ActiveState", "SubState")
    assert (p["MainPID"], p["ActiveState"], p["SubState"]) == (str(pid), "active", "running"), p


def test_stop_while_flying_hands_the_vehicle_to_hold_before_the_process_exits(box, stop_after):
    """Point 6: SIGTERM from `systemctl stop`: Hold commanded, then exit (TimeoutStopSec=5)."""
    sim = box.start_sim(seed=2)
    stop_after.append(sim)
    f = restart_on(box, sim)
    svc = f.service
    tr = takeoff(svc, sim, 2.0)
    svc.ok("goto", n=6.0, e=0.0, d=tr["pos_ned"][2])
    sim.control.wait_for(lambda t: math.hypot(*t["vel_ned"][:2]) > 0.8, 10.0)  # moving, under our control
    _, nxt = sim.control.events()
    cursor = box.cursor()
    r = box.c.run(["systemctl", "stop", svc.unit], check=False, timeout=WALL_S)
    assert r.returncode == 0, r.stderr
    stopped = sim.control.truth()
    p = svc.show("MainPID", "ActiveState", "Result", "ExecMainStatus", "ExecMainCode")
    assert (p["MainPID"], p["ActiveState"], p["Result"]) == ("0", "inactive", "success"), p
    assert p["ExecMainStatus"] == "0", p  # it exited by itself, not killed (code 1 = exited)

    # by the time systemctl returned, PX4 was in Hold, commanded (not its offboard-loss failsafe)
    events, _ = sim.control.events(since=nxt)
    print("vehicle events:", events)
    modes = [e for e in events if e["event"] == "mode"]
    assert stopped["mode"] == HOLD and modes and modes[-1]["nav"] == HOLD, (stopped["mode"], events)
    assert not [e for e in events if e["event"] == "failsafe"], events
    assert stopped["armed"] and not stopped["on_ground"] and not stopped["crashed"], stopped
    # and before the process ended: the daemon logged the handover, then its exit
    ev = [e["event"] for e in svc.events(cursor)]
    hold = [e for e in svc.events(cursor) if e["event"] == "shutdown_hold"]
    assert hold and hold[0]["result"] == "ok", hold
    assert ev.index("stop_requested") < ev.index("shutdown_hold") < ev.index("offboardd_stopped"), ev
    said = svc.systemd_says(cursor)
    assert any("Deactivated successfully" in m for m in said), said
    assert not [m for m in said if "SIGKILL" in m or "timed out" in m], said
    # no setpoint after the handover: the vehicle keeps holding by itself
    tr = sim.control.sleep_sim(2.0)
    assert tr["mode"] == HOLD and tr["last_setpoint_t_s"] == stopped["last_setpoint_t_s"], tr
