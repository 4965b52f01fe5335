"""Waits and judgements shared by the px4 tier (ground truth and PX4's own mode, PX4's clock)."""

from __future__ import annotations

import math
from typing import Any

from daemon.px4sitl.daemon_run import DaemonRun
from daemon.px4sitl.ground_truth import Truth
from daemon.px4sitl.launcher import Px4Sitl

HOLD = "AUTO_LOITER"   # PX4's Hold, as its HEARTBEAT reports it
LAND = "AUTO_LAND"

# PX4's EKF height is 0.1-0.8 m off the truth (../shared/px4-sitl/README.md), and the daemon flies
# the estimate: altitude judged against the truth gets this much slack on top of the tracking.
EKF_HEIGHT_SLACK_M = 1.0


def height(px4: Px4Sitl, tr: Truth, ground_alt_m: float) -> float:
    return tr.alt_m - ground_alt_m


def dist_xy(a: tuple[float, float, float], b: tuple[float, float, float]) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


def speed(tr: Truth) -> float:
    return math.sqrt(sum(v * v for v in tr.vel_ned))


def takeoff(px4: Px4Sitl, d: DaemonRun, alt_m: float = 3.0) -> Truth:
    """``offboardd ctl takeoff ALT``; returns the truth once PX4 reports OFFBOARD, the vehicle
    is within the EKF's slack of ALT above the ground and nearly still."""
    ground = px4.truth.truth().alt_m
    r = d.cli("takeoff", str(alt_m))
    assert r.returncode == 0, f"ctl takeoff: rc {r.returncode}: {r.stdout}{r.stderr}"
    tr = px4.truth.wait_for(
        lambda t: t.armed and t.mode == "OFFBOARD" and abs(t.alt_m - ground - alt_m) < EKF_HEIGHT_SLACK_M
        and speed(t) < 0.3, sim_timeout_s=40.0, what=f"take-off to {alt_m} m (PX4 OFFBOARD, truth)")
    # and the daemon's own take-off is done
    d.wait_status(lambda st: st["state"] == "engaged" and (st.get("setpoint") or {}).get("auto_done"), 20.0,
                  "take-off done")
    return tr


def wait_disarmed_on_ground(px4: Px4Sitl, ground_alt_m: float, sim_timeout_s: float = 60.0) -> Truth:
    return px4.truth.wait_for(lambda t: not t.armed and abs(t.alt_m - ground_alt_m) < 0.3 and speed(t) < 0.2,
                              sim_timeout_s, "landed and disarmed (truth)")


def status_px4_mode(st: dict[str, Any]) -> str:
    return str(st.get("flight_mode"))
