"""Issue 15 against REAL PX4 SITL, through the real CLI (``offboardd ctl`` processes):

- commands report outcomes: takeoff waits for engaged and climbing, release for PX4's Hold,
  land (PX4's, not engaged) for landed and disarmed;
- the ground station is told: the daemon's STATUSTEXT (component 195) is forwarded by PX4 to a
  ground-station link. PX4's own GCS link sends to 127.0.0.1:14550, shared by every PX4 on the
  machine, so the test starts an extra GCS-mode mavlink instance inside its PX4 to a free port
  (``mavlink start -u <px4 port> -o <our port> -t 127.0.0.1 -f``) and listens there; PX4 forwards
  only to a link that has heard a peer, so the listener says HEARTBEAT;
- takeoff is refused up front, in PX4's own words (its health and arming check report), while
  PX4 is not ready to arm (booted with EKF2_GPS_CTRL=0: no position estimate, never armable).
"""

from __future__ import annotations

import json
import socket

import pytest

from daemon.px4sitl.daemon_run import run_daemon
from daemon.px4sitl.launcher import HOW_TO_GET, find_run_sh, start_px4
from tests.gcs_listener import GcsListener

pytestmark = pytest.mark.timeout(400)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_outcomes_and_the_ground_station_hears_the_daemon_through_px4(px4, daemon):
    gcs = GcsListener()
    px4_port = _free_udp_port()
    px4.mark_dirty("extra GCS mavlink instance")  # not for the next test
    px4.shell("mavlink", "start", "-u", str(px4_port), "-o", str(gcs.port), "-t", "127.0.0.1", "-r", "100000", "-f")
    gcs.set_peer("127.0.0.1", px4_port)
    try:
        d = daemon()
        d.wait_ready()
        ground = px4.truth.truth()
        r = d.cli("takeoff", "3", timeout_s=180)
        assert r.returncode == 0, (r.stdout, r.stderr, d.tail())
        assert r.stdout.startswith("ok takeoff: engaged and climbing (") and "target 3.0 m)" in r.stdout, r.stdout
        tr = px4.truth.truth()
        assert tr.armed and tr.mode == "OFFBOARD" and tr.alt_m - ground.alt_m > 0.3
        t = gcs.wait_text(lambda t: t.text == "offboardd: engaged AUTO", 20.0)
        assert (t.compid, t.severity) == (195, 6)  # the companion's, forwarded by PX4, INFO

        px4.truth.sleep_sim(4.0)
        r = d.cli("release", "--json", timeout_s=120)
        res = json.loads(r.stdout)
        assert r.returncode == 0 and res["outcome"] == "succeeded" and res["reason"] == "released: PX4 in Hold", (r.stdout, r.stderr)
        assert px4.truth.truth().mode == "AUTO_LOITER"
        gcs.wait_text(lambda t: t.text == "offboardd: released -> Hold", 20.0)

        r = d.cli("land", timeout_s=240)
        assert r.returncode == 0 and r.stdout.startswith("ok land: landed and disarmed"), (r.stdout, r.stderr)
        assert not px4.truth.truth().armed
        st = d.status()
        assert st["last_failed"] is None and st["last_refused"] is None
    finally:
        gcs.close()


def test_takeoff_refused_up_front_in_px4s_words_while_px4_is_not_ready(tmp_path):
    if find_run_sh() is None:
        pytest.skip(HOW_TO_GET)
    with start_px4(params={"COM_OBL_RC_ACT": 5, "EKF2_GPS_CTRL": 0}, wait_armable=False) as px4:
        with run_daemon(px4, tmp_path) as d:
            st = d.wait_status(lambda s: s.get("connected") and s.get("vehicle_ready") and s["vehicle_ready"]["arm_problems"], 40.0,
                               "PX4's arming report")
            assert not st["vehicle_ready"]["armable"]
            r = d.cli("takeoff", "3")
            assert r.returncode == 1, (r.stdout, r.stderr)
            assert "takeoff refused: engage AUTO: PX4 is not ready to arm: " in r.stderr, r.stderr
            assert "Navigation error: No valid position estimate" in r.stderr, r.stderr  # PX4's words
            px4.truth.sleep_sim(1.0)
            assert not px4.truth.truth().armed
            assert "PX4 is not ready to arm" in d.status()["last_refused"]["reason"]


def test_our_land_ends_disarmed_soon_after_touchdown_on_real_px4(px4, daemon):
    """The daemon's own land to the end on real PX4: ctl waits for landed and disarmed, and PX4
    disarms soon after touchdown (PX4's own AUTO.LAND: 6.5-7.4 s touchdown to disarm, measured
    with bench/landing_end.py; with a 0.12 idle PX4's land detector never said landed)."""
    d = daemon()
    d.wait_ready()
    ground_alt = px4.truth.truth().alt_m
    r = d.cli("takeoff", "3", timeout_s=180)
    assert r.returncode == 0, (r.stdout, r.stderr)
    px4.truth.wait_for(lambda t: t.alt_m - ground_alt > 2.5 and abs(t.vel_ned[2]) < 0.2, 40.0, "up at 3 m")
    with px4.truth.record() as samples:
        r = d.cli("land", timeout_s=240)
        px4.truth.sleep_sim(0.3)
    assert r.returncode == 0 and r.stdout.startswith("ok land: landed and disarmed"), (r.stdout, r.stderr, d.tail())
    disarm = next(s for s in samples if not s.armed)
    touchdown = None
    for s in reversed([s for s in samples if s.t_s <= disarm.t_s]):
        if s.alt_m - ground_alt > 0.1 or abs(s.vel_ned[2]) > 0.15:
            break
        touchdown = s
    assert touchdown is not None
    # PX4's own AUTO.LAND took 4.0-9.87 s touchdown to disarm on this host (bench/landing_end.py,
    # 8 runs); ours within 1 s of PX4's slowest (a clean-clone CI run saw 8.88 s against 8.5)
    assert disarm.t_s - touchdown.t_s < 9.87 + 1.0, disarm.t_s - touchdown.t_s
