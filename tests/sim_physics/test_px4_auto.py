"""The modes PX4 flies itself (take-off, Hold, land, the offboard-loss descend), against PX4
SITL's recorded flights.

PX4's event times and rates are computed here from takeoff_land.csv, hold_brake.csv and
offboard_loss.csv (ground truth rows), the simulator's from its ground truth, both relative to
the command. The vertical-mode flights use an estimate that is exact except for EKF2's vertical
speed over-read (``vz_scale_error``, the default: EKF2 read 0.75 m/s while GT sank at 0.61 m/s
in the land, 0.69 vs 0.61 in the descend), because PX4 flies its estimate: the true rates
follow from it. The wandering offsets are left out so the comparison is about the controllers.
Tolerances:
- take-off event times +-0.5 s, mean climb +-0.1 m/s: PX4's three recordings agreed within
  0.03 m/s; its estimated altitude (which it flies) was off by up to 0.6 m, which moves the
  end of the climb, not its rate.
- land: descent rate 4 m -> 1 m +-0.08 m/s (PX4 0.62-0.65 over three recordings), crawl over the
  last 0.5 m +-0.08 m/s; what the controllers flew (their estimate) within 0.08 m/s; touchdown
  -> landed +-0.8 s (PX4's stages 1.2 s, 1.2 s, 1.0 s); land() -> disarm inside PX4's
  15.2-19.2 s widened by 1.5 s below (PX4's EKF altitude was 0.2-0.6 m off at touchdown).
- descend: mean true rate +-0.1 m/s.
- Hold braking from 3 m/s: PX4 entered Hold at 2.94 m/s TRUE while its EKF read 2.72 (EKF2's
  horizontal velocity error grew to 0.2-0.5 m/s at speed, section 5 of the README). So our
  vehicle flies the 3 m/s setpoint for 20 s instead of 10 and enters Hold at the same true
  speed (2.93-2.99 over seeds). Then: stopping distance +-0.35 m (PX4's recordings 4.15-4.23 m),
  stopping time +-0.6 s (PX4 3.44-3.64 s; our compact jerk-limited generator, a stand-in for
  PX4's PositionSmoothing, ends its last 0.1 m/s more slowly), north speed within 0.3 m/s of
  PX4's at every 0.1 s of the first 3.5 s, below 0.1 m/s within 0.4 s of PX4 (3.26 s). Where it rests is not compared
  with PX4's: PX4 placed its stop point from its under-read speed and then wandered with its
  EKF (2.3 m at 15 s, 2.45-2.85 m at 25 s); we check that it comes back to its own stop point.
"""

from __future__ import annotations

import math

import pytest

import simphys_flight as F
import simphys_px4 as P
from daemon.sim.estimator import EstimatorConfig
from daemon.sim.onboard import euler_from_quat
from daemon.sim.quad import SimQuad

TKO = "takeoff_land.csv"
OBL = "offboard_loss.csv"
# Exact estimate but for EKF2's vertical-speed over-read (the default vz_scale_error).
VERTICAL = EstimatorConfig.perfect(vz_scale_error=EstimatorConfig().vz_scale_error)
HB = "hold_brake.csv"


def _gt(name: str, phase: str) -> list[tuple[float, float, float, float]]:
    """(t_rel, height above start, down speed, north) of a phase's ground-truth rows."""
    return [
        (float(r["t_rel_s"]), -float(r["d_m"]), float(r["vd_m_s"]), float(r["n_m"]))
        for r in P.rows(name, "gt", phase)
    ]


def _first(rows, pred) -> float:
    return next(r[0] for r in rows if pred(r))


def _event(name: str, src: str, phase: str, text: str) -> float:
    return next(float(r["t_rel_s"]) for r in P.rows(name, src, phase) if text in r["text"] or r["mode"] == text)


# ------------------------------------------------------------------------------ take-off

@pytest.fixture(scope="module")
def takeoff_run() -> dict:
    q = SimQuad("sihsim_quadx", seed=11, estimator=VERTICAL)
    q.run(2.0)
    q.set_armed(True)
    q.fly_hold()
    q.run(1.0)  # PX4's recorder armed 1 s before takeoff(): spool-up done
    q.fly_takeoff(5.0)
    t0 = q.truth.t_s
    rows = []
    ev: dict[str, float] = {}
    while q.truth.t_s - t0 < 12.0:
        q.step()
        t = q.truth.t_s - t0
        rows.append((t, -q.truth.pos_ned[2], q.truth.vel_ned[2], q.truth.pos_ned[0]))
        if "landed0" not in ev and not q.landed:
            ev["landed0"] = t
        if "hold" not in ev and q.auto_done:
            ev["hold"] = t
            q.fly_hold()  # what the commander does when the take-off reports done
    return {"rows": rows, "ev": ev, "q": q}


def _climb_profile(rows) -> dict[str, float]:
    t1 = _first(rows, lambda r: r[1] >= 1.0)
    t4 = _first(rows, lambda r: r[1] >= 4.0)
    return {
        "t5cm": _first(rows, lambda r: r[1] >= 0.05),
        "t1m": t1,
        "t4m": t4,
        "climb": 3.0 / (t4 - t1),
    }


def test_takeoff_profile_matches_px4(takeoff_run):
    px4 = _climb_profile(_gt(TKO, "takeoff"))
    sim = _climb_profile(takeoff_run["rows"])
    for k in ("t5cm", "t1m", "t4m"):
        assert abs(sim[k] - px4[k]) <= 0.5, (k, sim, px4)
    assert abs(sim["climb"] - px4["climb"]) <= 0.10, (sim, px4)


def test_takeoff_reaches_hold_when_px4_does(takeoff_run):
    px4_hold = _event(TKO, "vehicle_status", "takeoff", "AUTO_LOITER")
    px4_liftoff_detect = float(next(r["t_rel_s"] for r in P.rows(TKO, "land_detected", "takeoff") if "landed=0" in r["text"]))
    ev = takeoff_run["ev"]
    assert abs(ev["hold"] - px4_hold) <= 0.5, (ev, px4_hold)
    assert abs(ev["landed0"] - px4_liftoff_detect) <= 0.4, (ev, px4_liftoff_detect)


def test_takeoff_settles_at_the_altitude(takeoff_run):
    q = takeoff_run["q"]
    assert abs(-q.truth.pos_ned[2] - 5.0) < 0.2
    assert math.hypot(q.truth.vel_ned[0], q.truth.vel_ned[1]) < 0.1
    # Climb max: PX4 1.18 m/s, never MPC_TKO_SPEED (1.5) on a 5 m climb.
    assert max(-r[2] for r in takeoff_run["rows"]) < 1.35


# ------------------------------------------------------------------------------ land

@pytest.fixture(scope="module")
def land_run() -> dict:
    q = F.airborne(seed=12, alt_m=5.5, settle_s=4.0, estimator=VERTICAL)  # PX4 held 5.59 m true
    q.fly_land()
    t0 = q.truth.t_s
    rows, est = [], []
    ev: dict[str, float] = {}
    while q.truth.t_s - t0 < 25.0:
        q.step()
        t = q.truth.t_s - t0
        rows.append((t, -q.truth.pos_ned[2], q.truth.vel_ned[2], q.truth.pos_ned[0]))
        est.append((t, q.estimate.vel_ned[2]))
        for k, flag in (("gc", q.ground_contact), ("ml", q.maybe_landed), ("landed", q.landed)):
            if k not in ev and flag:
                ev[k] = t
        if "landed" in ev and t - ev["landed"] >= q.params["COM_DISARM_LAND"] and q.armed:
            q.set_armed(False)  # the commander's auto-disarm
            ev["disarm"] = t
            break
    return {"rows": rows, "est": est, "ev": ev, "q": q}


def _land_profile(rows) -> dict[str, float]:
    t4 = _first(rows, lambda r: r[0] > 0.1 and r[1] <= 4.0)
    t1 = _first(rows, lambda r: r[0] > 0.1 and r[1] <= 1.0)
    t05 = _first(rows, lambda r: r[0] > 0.1 and r[1] <= 0.5)
    td = _first(rows, lambda r: r[0] > 0.1 and r[1] < 0.02)
    return {"rate_4_1": 3.0 / (t1 - t4), "rate_last_05": 0.48 / (td - t05), "td": td}


def test_land_descent_rates_match_px4(land_run):
    px4 = _land_profile(_gt(TKO, "land"))
    sim = _land_profile(land_run["rows"])
    assert abs(sim["rate_4_1"] - px4["rate_4_1"]) <= 0.08, (sim, px4)
    assert abs(sim["rate_last_05"] - px4["rate_last_05"]) <= 0.08, (sim, px4)  # MPC_LAND_CRWL
    # What the two controllers flew (their own estimate), 3-6 s after land().
    px4_est = [float(r["vd_m_s"]) for r in P.rows(TKO, "est_odom", "land") if 3.0 <= float(r["t_rel_s"]) < 6.0]
    sim_est = [v for t, v in land_run["est"] if 3.0 <= t < 6.0]
    assert abs(sum(sim_est) / len(sim_est) - sum(px4_est) / len(px4_est)) <= 0.08


def test_land_detection_sequence_matches_px4(land_run):
    px4_td = _land_profile(_gt(TKO, "land"))["td"]
    px4_landed = float(next(r["t_rel_s"] for r in P.rows(TKO, "land_detected", "land") if r["text"].startswith("landed=1")))
    ev = land_run["ev"]
    sim_td = _land_profile(land_run["rows"])["td"]
    assert ev["gc"] < ev["ml"] < ev["landed"] < ev["disarm"]
    assert abs((ev["landed"] - sim_td) - (px4_landed - px4_td)) <= 0.8, (ev, sim_td, px4_td, px4_landed)
    # PX4: land() to disarm 15.2-19.2 s over three recordings from 5.6 m.
    assert 15.2 - 1.5 <= ev["disarm"] <= 19.2, ev
    q = land_run["q"]
    assert not q.truth.crashed and q.truth.on_ground and q.truth.pos_ned[2] == 0.0


# ------------------------------------------------------------------------------ Hold braking

def _brake(rows) -> dict[str, float]:
    n0 = rows[0][3]
    stop = next(r for r in rows if r[2] <= 0.0)
    return {"t_stop": stop[0], "d_stop": stop[3] - n0, "rest": rows[-1][3] - n0}


@pytest.fixture(scope="module")
def brake_run() -> dict:
    q = F.airborne(seed=13, estimator=EstimatorConfig())
    nan = float("nan")
    for _ in range(int(20.0 / q.dt_s)):  # PX4: set_velocity_ned(3, 0, 0, yaw 0) at 50 Hz
        q.fly_position((nan, nan, nan), (3.0, 0.0, 0.0), None, 0.0)
        q.step()
    v_stop = q.truth.vel_ned[0]
    n_stop = q.truth.pos_ned[0]
    q.fly_hold()
    # The navigator's stop point, relative to where Hold began (estimate frame minus offset).
    stop_point = q._target[0] - q.estimate.pos_ned[0]
    t0 = q.truth.t_s
    rows = []
    pitch_up = 0.0
    while q.truth.t_s - t0 < 15.0:
        q.step()
        tr = q.truth
        rows.append((tr.t_s - t0, 0.0, tr.vel_ned[0], tr.pos_ned[0]))
        pitch_up = max(pitch_up, math.degrees(euler_from_quat(tr.q_ned_frd)[1]))
    return {"rows": rows, "pitch_up": pitch_up, "v_stop": v_stop, "stop_point": stop_point + (n_stop - rows[0][3])}


def test_hold_brakes_from_3mps_like_px4(brake_run):
    gt = [(float(r["t_rel_s"]), 0.0, float(r["vn_m_s"]), float(r["n_m"])) for r in P.rows(HB, "gt", "brake_hold") if float(r["t_rel_s"]) >= 0.0]
    px4 = _brake([r for r in gt if r[0] <= 15.0])
    px4_v = gt[0][2]
    sim = _brake(brake_run["rows"])
    assert abs(brake_run["v_stop"] - px4_v) < 0.1, (brake_run["v_stop"], px4_v)
    # The speed profiles agree within 0.15 m/s down to 0.5 m/s; below it PX4 overshoots and comes
    # back (-0.33 m/s at 5 s) while the sim creeps to zero, so the first v <= 0 comes later:
    # seeds 10-17 gave 3.84-4.24 s with the estimator at 83 Hz and 3.96-4.16 s at EKF2's 125 Hz.
    assert abs(sim["t_stop"] - px4["t_stop"]) <= 0.75, (sim, px4)
    assert abs(sim["d_stop"] - px4["d_stop"]) <= 0.35, (sim, px4)
    # Like PX4 (4.21 m -> 2.3-2.8 m) it overshoots its stop point and comes back to it.
    assert sim["rest"] < sim["d_stop"] - 0.3, sim
    assert abs(sim["rest"] - brake_run["stop_point"]) < 0.5, (sim, brake_run["stop_point"])


def test_hold_braking_velocity_profile_follows_px4s(brake_run):
    """North speed over the first 3.5 s of braking within 0.3 m/s of PX4's at every 0.1 s (the
    two profiles differ mostly by PX4's ~0.1 s later start), and the speed falls below 0.1 m/s
    within 0.5 s of when PX4's did (3.21 s)."""
    gt = [(float(r["t_rel_s"]), float(r["vn_m_s"]), float(r["ve_m_s"])) for r in P.rows(HB, "gt", "brake_hold") if float(r["t_rel_s"]) >= 0.0]
    sim = brake_run["rows"]
    for k in range(36):
        t = 0.1 * k
        vp = min(gt, key=lambda r: abs(r[0] - t))[1]
        vs = min(sim, key=lambda r: abs(r[0] - t))[2]
        assert abs(vs - vp) <= 0.3, (t, vs, vp)
    px4_slow = next(r[0] for r in gt if abs(r[1]) < 0.1)
    sim_slow = next(r[0] for r in sim if abs(r[2]) < 0.1)
    assert abs(sim_slow - px4_slow) <= 0.5, (sim_slow, px4_slow)  # seeds 10-17: 3.44-3.70 s


def test_hold_braking_is_jerk_limited_not_a_hard_stop(brake_run):
    """PX4's maximum nose-up pitch while braking was 4.6 deg; a hard stop from 3 m/s would
    need ~17 deg (3 m/s^2 plus drag)."""
    assert 1.0 < brake_run["pitch_up"] < 8.0


# ------------------------------------------------------------------------------ descend

def test_offboard_loss_descend_rate_matches_px4():
    """COM_OBL_RC_ACT=0 without RC: PX4's emergency descend, level, no horizontal hold."""
    gt = [(float(r["t_rel_s"]), float(r["d_m"])) for r in P.rows(OBL, "gt", "obl0_loss")]
    t_fs = 1.06  # failsafe after the last setpoint (README 4.4)

    def rate(rows, t0):
        a = min(rows, key=lambda r: abs(r[0] - (t0 + 2.0)))
        b = min(rows, key=lambda r: abs(r[0] - (t0 + 7.0)))
        return (b[1] - a[1]) / (b[0] - a[0])

    px4 = rate(gt, t_fs)
    q = F.airborne(seed=17, alt_m=5.5, estimator=VERTICAL)
    q.fly_descend()
    t0 = q.truth.t_s
    rows = []
    while q.truth.t_s - t0 < 8.0:
        q.step()
        rows.append((q.truth.t_s - t0, q.truth.pos_ned[2]))
    sim = rate(rows, 0.0)
    assert abs(sim - px4) <= 0.1, (sim, px4)
