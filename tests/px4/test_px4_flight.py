"""`offboardd run` flies real PX4: connect, parameter cross-check, take-off, hover, goto,
waypoints, velocity, follow, land, PX4 disarms; the flight log replays bit-exact.

Judged by PX4's ground truth and its own reported mode, on PX4's clock."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest

from daemon.px4sitl.daemon_run import REPO
from daemon.px4sitl.launcher import Px4Sitl

from .helpers import EKF_HEIGHT_SLACK_M, dist_xy, speed, takeoff, wait_disarmed_on_ground

# PX4's EKF is off the truth horizontally too (GPS noise; ~1 m seen within a flight): a position
# is judged in the daemon's estimate tightly and against the truth with that slack.
EKF_XY_SLACK_M = 1.5


def settled_at(px4: Px4Sitl, d, n: float, e: float, sim_timeout_s: float, what: str) -> None:
    """The daemon's estimate within 0.5 m of (n, e) and still; the truth within the EKF's slack."""
    st = d.wait_status(lambda s: s["position_ned"] and dist_xy(s["position_ned"], (n, e, 0)) < 0.5
                       and math.hypot(*s["velocity_ned"][:2]) < 0.3, sim_timeout_s, what)
    tr = px4.truth.truth()
    # the estimate and the truth share PX4's local origin to within the EKF's error
    est_minus_truth = (st["position_ned"][0] - tr.pos_ned[0], st["position_ned"][1] - tr.pos_ned[1])
    assert math.hypot(*est_minus_truth) < EKF_XY_SLACK_M + 1.0, f"{what}: estimate {st['position_ned']} vs truth {tr.pos_ned}"
    assert tr.mode == "OFFBOARD", f"{what}: PX4 in {tr.mode}"


@pytest.mark.timeout(900)  # every wait inside is bounded on PX4's clock; this only backs them up on a slow host
def test_fly_the_whole_repertoire_then_land_and_replay(px4: Px4Sitl, daemon, tmp_path: Path) -> None:
    d = daemon()
    st = d.wait_ready()
    assert st["flight_mode"] == "HOLD" and not st["armed"]
    # COM_OBL_RC_ACT=5 (the fixture's boot value): no offboard-loss warning
    assert not any(ev.get("event") == "px4_offboard_loss_action_not_hold" for ev in d.events())

    t_ground = px4.truth.truth()
    ground = t_ground.alt_m
    tr = takeoff(px4, d, 3.0)
    assert dist_xy(tr.pos_ned, t_ground.pos_ned) < 1.0, "take-off drifted sideways"

    # hover: 5 s of PX4 time in OFFBOARD. The altitude hold is judged in the estimate the daemon
    # flies (within 0.3 m of its setpoint); the truth only within the EKF's height slack of the
    # target: right after a take-off PX4's EKF height is still settling, and the truth was seen
    # to climb 1.1-1.3 m in these 5 s while the estimate held 3 m (4 of 7 runs, 2026-12-17).
    # The take-off is judged done a little short of the target (PX4's NAV_MC_ALT_RAD-like
    # acceptance; on PX4 the estimate was 0.48 m short and closed it in ~3 s): hover from settled.
    def settled(s_: dict) -> bool:
        sp_ = (s_.get("setpoint") or {}).get("pos_sp_ned")
        return bool(s_.get("position_ned") and sp_ and math.isfinite(sp_[2]) and abs(s_["position_ned"][2] - sp_[2]) < 0.15
                    and abs(s_["velocity_ned"][2]) < 0.2)
    d.wait_status(settled, 20.0, "settled at the take-off altitude (estimate)")
    tr = px4.truth.truth()
    est_dz: list[float] = []
    with px4.truth.record() as hover:
        t_end = px4.truth.truth().t_s + 5.0
        while px4.truth.truth().t_s < t_end:
            s_ = d.status()
            sp = (s_.get("setpoint") or {}).get("pos_sp_ned")
            if s_.get("position_ned") and sp and math.isfinite(sp[2]):
                est_dz.append(abs(s_["position_ned"][2] - sp[2]))
            px4.truth.sleep_sim(0.2)
    assert all(s.mode == "OFFBOARD" and s.armed for s in hover)
    assert max(dist_xy(s.pos_ned, tr.pos_ned) for s in hover) < EKF_XY_SLACK_M
    # 0.5 m: EKF2's vertical velocity error moves both controllers in their own estimate; in some
    # of its noise realizations PX4's own position controller hovers 0.23 m rms off its setpoint in
    # its estimate, and ours 0.21-0.22 m (bench/flight_quality.py --vehicle px4, runs r0 of
    # 2026-12-18 00:06 and 03:45). CI saw a 0.34 m peak. A lost altitude hold is metres.
    assert len(est_dz) >= 5 and max(est_dz) < 0.5, f"altitude hold in the estimate: {est_dz}"
    assert max(abs(s.alt_m - ground - 3.0) for s in hover) < EKF_HEIGHT_SLACK_M + 0.5

    # goto 4 m north, 2 m east of the take-off point, 4 m up (the daemon's local NED = PX4's)
    st = d.status()
    n0, e0 = st["position_ned"][0], st["position_ned"][1]
    t0 = px4.truth.truth()
    r = d.cli("goto", f"{n0 + 4:.2f}", f"{e0 + 2:.2f}", "-4")
    assert r.returncode == 0, r.stdout + r.stderr
    settled_at(px4, d, n0 + 4, e0 + 2, 30.0, "goto reached")
    tr = px4.truth.truth()
    assert abs(dist_xy(tr.pos_ned, t0.pos_ned) - math.hypot(4, 2)) < EKF_XY_SLACK_M, "goto: truth did not fly ~4.5 m"

    # waypoints: 6 m west, then back to the take-off point, where it stops. The first point is
    # 5.4 m off the straight line from here to the last one, so a flight that skipped it
    # (straight home) cannot pass the check below (bound 2 m).
    first_est = (n0 + 4.0, e0 - 4.0)
    wp = tmp_path / "wp.yaml"
    wp.write_text(f"points:\n  - [{first_est[0]:.2f}, {first_est[1]:.2f}, -3]\n  - [{n0:.2f}, {e0:.2f}, -3.5]\n"
                  "cruise_speed_m_s: 2.0\nacceptance_radius_m: 0.5\n")
    st, tr = d.status(), px4.truth.truth()  # the estimate's frame against the truth's, now
    first = (first_est[0] - (st["position_ned"][0] - tr.pos_ned[0]), first_est[1] - (st["position_ned"][1] - tr.pos_ned[1]))
    with px4.truth.record() as wp_track:  # from before the command: the ctl waits until it arrived
        r = d.cli("waypoints", str(wp))
        assert r.returncode == 0 and r.stdout.startswith("ok waypoints: arrived at point 2 of 2"), r.stdout + r.stderr
        d.wait_status(lambda s: (s.get("setpoint") or {}).get("kind") == "waypoints"
                      and (s.get("setpoint") or {}).get("auto_done") is True, 60.0, "waypoints done")
        settled_at(px4, d, n0, e0, 20.0, "waypoints: last point")
    # the truth went to the first point (not straight back): the daemon switches at
    # acceptance_radius_m (0.5) in its estimate, which drifts up to the EKF's slack off the truth
    # during the legs (a clean-clone CI run saw 1.87 m); the straight line home is 5.4 m off it
    passed = min(dist_xy(s.pos_ned, (*first, 0)) for s in wp_track)
    print(f"waypoints: the truth passed {passed:.2f} m from the first point (bound {0.5 + EKF_XY_SLACK_M} m; straight home: 5.4 m)")
    assert passed < 0.5 + EKF_XY_SLACK_M, f"waypoints: the truth passed {passed:.2f} m from the first point (skipped it?)"

    # velocity 1 m/s north for 3 s (the real command line), renewed by nobody: it moves north, and
    # a hold over the socket before its time to live runs out keeps the daemon engaged
    t0 = px4.truth.truth()
    r = d.cli("velocity", "1", "0", "0", "--for", "3")
    assert r.returncode == 0, r.stdout + r.stderr
    px4.truth.wait_for(lambda t: t.vel_ned[0] > 0.7, 5.0, "velocity: moving north")
    px4.truth.sleep_sim(1.0)
    r = d.ctl("hold")
    assert r["ok"], r
    tr = px4.truth.wait_for(lambda t: speed(t) < 0.3, 20.0, "velocity then hold: stopped")
    moved = tr.pos_ned[0] - t0.pos_ned[0]
    assert 1.0 < moved < 4.5, f"velocity 1 m/s for about 2 s moved {moved:.2f} m north (truth)"
    assert abs(tr.pos_ned[1] - t0.pos_ned[1]) < EKF_XY_SLACK_M, "velocity north: drifted sideways (truth)"
    assert tr.mode == "OFFBOARD"

    # follow a target moving east at 1 m/s (updates at 5 Hz, as a tracker would send them)
    st = d.status()
    n, e = st["position_ned"][0], st["position_ned"][1]
    t0 = px4.truth.truth()
    for k in range(25):
        tgt_e = e + 0.2 * k
        r = d.ctl("follow", n=n, e=tgt_e, d=-3.0, vn=0.0, ve=1.0, vd=0.0)
        assert r["ok"], r
        px4.truth.sleep_sim(0.2)
    tr = px4.truth.truth()
    moved_e = tr.pos_ned[1] - t0.pos_ned[1]
    assert 3.0 < moved_e < 6.5, f"follow east 1 m/s for 5 s moved {moved_e:.2f} m east (truth)"
    assert abs(tr.pos_ned[0] - t0.pos_ned[0]) < EKF_XY_SLACK_M, "follow east: drifted north/south (truth)"
    assert tr.mode == "OFFBOARD"
    # and hold there, engaged (before the follow target's time to live runs out)
    r = d.ctl("hold")
    assert r["ok"], r

    # land: the daemon's own landing (in OFFBOARD), PX4's land detector disarms
    r = d.cli("land")
    assert r.returncode == 0, r.stdout + r.stderr
    tr = wait_disarmed_on_ground(px4, ground, 60.0)
    st = d.wait_status(lambda s: not s["armed"], 20.0, "daemon sees disarmed")
    assert abs(tr.alt_m - ground) < EKF_HEIGHT_SLACK_M
    assert not any(ev.get("event") == "failsafe" for ev in d.events()), [ev for ev in d.events() if ev.get("event") == "failsafe"]

    # the flight log replays bit-exact
    rc = d.stop()
    assert rc == 0, d.tail()
    logs = [p for p in d.flight_logs() if p.suffix == ".ulg" and not p.name.endswith("-standby.ulg")]
    assert logs, f"no flight log in {d.flight_log_dir}"
    r = subprocess.run([sys.executable, "-m", "daemon", "replay", str(logs[-1])], capture_output=True, text=True,
                       timeout=120, cwd=REPO)
    assert r.returncode == 0, r.stdout + r.stderr
