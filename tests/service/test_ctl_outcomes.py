"""Issue 15 through the real CLI: ``offboardd ctl`` processes against ``offboardd run`` and the
built-in simulated vehicle, judged by exit code, printed text, the daemon's status, the sim's
ground truth and what a ground station on the sim's GCS link receives.

- commands report their outcome (engaged and climbing, arrived, released, landed and disarmed),
  or their failure with the reason (a failsafe), with --json, --no-wait and --timeout;
- takeoff is refused up front while PX4 (the sim) is not ready to arm, in its words;
- status keeps the last refused and failed command and the last failsafe (also in --watch);
- the ground station hears the daemon: engaged, released, the failsafe with its action, the
  vehicle-side refusal; the sim forwards the companion's STATUSTEXT as PX4 does (only once the
  ground station has said HEARTBEAT);
- the daemon's land ends like PX4's (touchdown to disarm, by ground truth).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time

import pytest

from daemon.sim.testing import start_sim
from tests.gcs_listener import GcsListener
from tests.service.harness import HOLD, daemon_process

pytestmark = pytest.mark.timeout(420)

MAV_SEVERITY_CRITICAL, MAV_SEVERITY_WARNING, MAV_SEVERITY_INFO = 2, 4, 6


def ctl(d, *argv: str, timeout_s: float = 240.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "daemon", "ctl", "--socket", d.sock, *argv],
                          capture_output=True, text=True, timeout=timeout_s, stdin=subprocess.DEVNULL)


@pytest.fixture
def flight():
    sim = start_sim()
    gcs = GcsListener(sim.gcs_port, peer=("127.0.0.1", sim.info["gcs_bind"]))
    try:
        with daemon_process(sim) as d:
            d.wait_ready(lambda s: s["state"] == "standby" and s["flight_mode"] != "UNKNOWN" and (s["vehicle_ready"] or {}).get("armable"))
            yield sim, d, gcs
    finally:
        gcs.close()
        sim.close()


def test_commands_report_their_outcomes_and_the_ground_station_hears_the_daemon(flight):
    sim, d, gcs = flight
    ground_d = sim.control.truth()["pos_ned"][2]

    r = ctl(d, "takeoff", "3")
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("ok takeoff: engaged and climbing (") and "target 3.0 m)" in r.stdout, r.stdout
    tr = sim.control.truth()
    assert tr["armed"] and ground_d - tr["pos_ned"][2] > 0.3  # really up and climbing
    hb = gcs.wait_text(lambda t: t.text == "offboardd: engaged AUTO")
    assert hb.severity == MAV_SEVERITY_INFO and hb.sysid == 1

    # --timeout bounds the wait: exit 1 with what was last seen; the goto goes on (far: 40 m)
    r = ctl(d, "goto", "40", "0", "-3", "--timeout", "0.3")
    assert r.returncode == 1 and "goto: no outcome within 0.3 s (last: flying to (40, 0, -3))" in r.stderr, (r.returncode, r.stderr)

    # A goto a waiting ctl follows, replaced by another: the first fails (superseded) and its ctl
    # says so. The replacement goes over the socket the moment the first is accepted (command 3:
    # takeoff 1, the goto above 2): a second ctl process would race the vehicle, since on a
    # loaded host a process start can take longer than the flight (the goto above arrived at
    # 40 m before the next ctl was up: the daemon was right to say "arrived").
    first = subprocess.Popen([sys.executable, "-m", "daemon", "ctl", "--socket", d.sock, "goto", "-30", "0", "-3", "--timeout", "60"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)
    try:
        end = time.monotonic() + 120
        while not d.ctl("outcome", id=3)["ok"]:
            assert first.poll() is None and time.monotonic() < end, first.communicate(timeout=5)
            time.sleep(0.02)
        assert d.ctl("goto", n=3.0, e=0.0, d=-3.0)["ok"]  # command 4, >= 30 m before the first could arrive
        out, err = first.communicate(timeout=120)
    finally:
        if first.poll() is None:
            first.kill()
            first.wait(5)
    assert first.returncode == 1 and "goto failed: superseded by command 4 (goto)" in err, (first.returncode, out, err)
    # the goto that replaced it arrives (nobody waits for it: asked over the socket) ...
    end = time.monotonic() + 120
    while (b := d.ctl("outcome", id=4)["state"])["outcome"] == "pending":
        assert time.monotonic() < end, b
        time.sleep(0.1)
    assert b["outcome"] == "succeeded" and b["reason"] == "arrived at (3, 0, -3)", b
    # ... and a goto there again, waited for, as JSON
    r = ctl(d, "goto", "3", "0", "-3", "--json")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert res["ok"] is True and res["outcome"] == "succeeded" and res["reason"] == "arrived at (3, 0, -3)" and res["id"] == 5, res
    # "arrived" is the estimate within the acceptance radius, maybe still moving (an overshoot):
    # the truth settles near (the estimate wanders), judged on the sim's clock
    sim.control.wait_for(lambda t: math.hypot(t["pos_ned"][0] - 3.0, t["pos_ned"][1]) < 1.5 and math.hypot(*t["vel_ned"][:2]) < 0.3, 20.0)

    st = json.loads(ctl(d, "status", "--json").stdout)
    assert st["last_failed"] is not None and st["last_failed"]["cmd"] == "goto", st["last_failed"]
    assert st["last_failed"]["id"] == 3 and st["last_failed"]["reason"] == "superseded by command 4 (goto)", st["last_failed"]

    r = ctl(d, "release")
    assert r.returncode == 0 and r.stdout.startswith("ok release: released: PX4 in Hold"), (r.stdout, r.stderr)
    assert sim.control.truth()["mode"] == HOLD
    assert gcs.wait_text(lambda t: t.text == "offboardd: released -> Hold").severity == MAV_SEVERITY_INFO

    # not engaged: the landing is PX4's; ctl still waits for landed and disarmed
    r = ctl(d, "land")
    assert r.returncode == 0 and r.stdout.startswith("ok land: landed and disarmed"), (r.stdout, r.stderr)
    tr = sim.control.truth()
    assert not tr["armed"] and tr["on_ground"]
    assert all(t.sysid == 1 and t.compid == 195 and t.text.startswith("offboardd: ") for t in gcs.ours())


def test_takeoff_before_px4s_first_health_report_is_refused_saying_so():
    """Right after connecting, PX4's health (SYS_STATUS, 1 Hz in standby) may not have come yet:
    the refusal must say that, not that PX4's pre-arm checks fail."""
    sim = start_sim()
    try:
        sim.control.inject("health_stop", on=True)  # before the daemon connects: it never had one
        with daemon_process(sim) as d:
            st = d.wait_ready(lambda s: s["state"] == "standby" and s["flight_mode"] != "UNKNOWN" and s["position_ned"] is not None)
            assert st["vehicle_ready"]["health_reported"] is False and st["vehicle_ready"]["armable"] is False, st["vehicle_ready"]
            r = ctl(d, "takeoff", "3")
            assert r.returncode == 1, (r.stdout, r.stderr)
            assert "takeoff refused: engage AUTO: PX4's health has not been reported yet (no SYS_STATUS since the daemon connected" in r.stderr, r.stderr
            assert "pre-arm" not in r.stderr and not sim.control.truth()["armed"]
            sim.control.inject("health_stop", on=False)
            st = d.wait_ready(lambda s: s["vehicle_ready"]["armable"])
            assert st["vehicle_ready"]["health_reported"] is True
    finally:
        sim.close()


def test_refusal_up_front_failsafe_failure_status_and_our_landing(flight):
    sim, d, gcs = flight
    sim.control.inject("estimate_invalid", on=True)
    d.wait_ready(lambda s: not s["vehicle_ready"]["armable"])
    r = ctl(d, "takeoff", "3")
    assert r.returncode == 1
    assert "takeoff refused: engage AUTO: PX4 is not ready to arm: " in r.stderr, r.stderr
    assert not sim.control.truth()["armed"]  # nothing happened
    assert gcs.wait_text(lambda t: t.text == "offboardd: takeoff refused: PX4 not ready to arm").severity == MAV_SEVERITY_WARNING
    st = json.loads(ctl(d, "status", "--json").stdout)
    assert st["last_refused"]["cmd"] == "takeoff" and "PX4 is not ready to arm" in st["last_refused"]["reason"]
    assert st["last_refused"]["age_s"] >= 0 and st["last_refused"]["utc"].endswith("+00:00")

    sim.control.inject("estimate_invalid", on=False)
    d.wait_ready(lambda s: s["vehicle_ready"]["armable"] and s["position_ned"] is not None)
    r = ctl(d, "takeoff", "3", "--no-wait")  # today's behaviour: accepted, at once
    assert r.returncode == 0 and r.stdout.startswith("ok state=engaging") and " id=" in r.stdout, r.stdout
    cid = int(r.stdout.rsplit("id=", 1)[1])
    end = time.monotonic() + 120
    while d.ctl("outcome", id=cid)["state"]["outcome"] == "pending":
        assert time.monotonic() < end
        time.sleep(0.2)
    assert d.ctl("outcome", id=cid)["state"]["outcome"] == "succeeded"

    # a failsafe during a goto: the goto fails with the failsafe's reason and action
    proc = subprocess.Popen([sys.executable, "-m", "daemon", "ctl", "--socket", d.sock, "goto", "20", "0", "-3"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    d.wait_ready(lambda s: s["setpoint"]["kind"] == "goto")
    sim.control.inject("position_stop", on=True)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 1, (out, err)
    assert "goto failed: failsafe: position stale -> Hold" in err, err
    notice = gcs.wait_text(lambda t: t.text == "offboardd: position stale -> Hold")
    assert notice.severity == MAV_SEVERITY_CRITICAL
    sim.control.inject("position_stop", on=False)
    st = json.loads(ctl(d, "status", "--json").stdout)
    assert st["last_failsafe"]["reason"] == "position_stale" and st["last_failed"]["cmd"] == "goto"
    assert st["last_failed"]["reason"] == "failsafe: position stale -> Hold"

    # status --watch (not a terminal: plain blocks) shows them
    w = subprocess.Popen([sys.executable, "-m", "daemon", "ctl", "--socket", d.sock, "status", "--watch", "--interval", "0.5"],
                         stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        lines = []
        for line in w.stdout:
            lines.append(line.rstrip())
            if line.startswith("config"):
                break
    finally:
        w.kill()
        w.wait(5)
    block = "\n".join(lines)
    assert "last_failed.reason" in block and "failsafe: position stale -> Hold" in block, block
    assert "last_refused.cmd" in block and "last_failsafe.reason" in block and "last_engage_failure" in block

    # the daemon's own land, to the end: touchdown to disarm as PX4's (the sim's PX4: ~5 s)
    d.wait_ready(lambda s: s["flight_mode"] == "HOLD" and s["position_age_s"] is not None and s["position_age_s"] < 0.2)
    r = ctl(d, "engage", "OFFBOARD")
    assert r.returncode == 0 and r.stdout.startswith("ok engage: engaged OFFBOARD"), (r.stdout, r.stderr)
    samples = []
    _, ev_next = sim.control.events()
    proc = subprocess.Popen([sys.executable, "-m", "daemon", "ctl", "--socket", d.sock, "land"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    ground = None
    while proc.poll() is None:
        tr = sim.control.truth()
        samples.append((tr["t_s"], tr["on_ground"], tr["vel_ned"][2], tr["armed"]))
        time.sleep(0.05)
    out, err = proc.communicate()
    assert proc.returncode == 0 and out.startswith("ok land: landed and disarmed"), (out, err)
    tr = sim.control.truth()
    samples.append((tr["t_s"], tr["on_ground"], tr["vel_ned"][2], tr["armed"]))
    # the disarm on the sim's clock from its own event (a truth poll on a loaded host can come
    # late); the touchdown from the polled truth (a late poll only makes the interval shorter)
    disarm = next(e["t_s"] for e in sim.control.events(ev_next)[0] if e["event"] == "disarmed")
    for t, on_ground, vd, _ in reversed([s for s in samples if s[0] <= disarm]):
        if not (on_ground and abs(vd) < 0.1):
            break
        ground = t
    assert ground is not None
    # PX4's chain after ground contact: LNDMC_TRIG_TIME stages + COM_DISARM_LAND 2 s ~= 5 s in the
    # sim (bench/landing_end.py); before the ground-contact idle thrust the daemon took 6.8 s.
    assert disarm - ground < 6.0, (disarm - ground, samples[-40:])
