"""The estimate: errors like EKF2's on SIH by default, validity, rate, delay and its faults."""

from __future__ import annotations

import math
import statistics

import pytest

import simphys_flight as F
from daemon.sim.estimator import EstimatorConfig
from daemon.sim.quad import SimQuad


def test_position_becomes_valid_after_1p7s_unless_instant():
    q = SimQuad("sihsim_quadx", seed=1)
    q.run(1.5)
    assert not q.estimate.pos_valid and q.estimate.attitude_valid
    q.run(0.3)
    assert q.estimate.pos_valid and q.estimate.v_xy_valid
    q2 = SimQuad("sihsim_quadx", seed=1, estimator=EstimatorConfig(instant=True))
    q2.step()
    assert q2.estimate.pos_valid


def test_perfect_estimate_is_the_truth():
    q = F.airborne(seed=2)
    q.run(0.012)  # land on an estimator sample
    e, tr = q.estimate, q.truth
    assert e.pos_ned == pytest.approx(tr.pos_ned, abs=1e-9) or e.t_s < tr.t_s


@pytest.fixture(scope="module")
def default_hover():
    """60 s of Hold with the default estimator: (truth, estimate) pairs at each estimate."""
    q = F.airborne(seed=3, estimator=EstimatorConfig(), settle_s=1.0)
    out = []
    last = None
    for _ in range(int(60.0 / q.dt_s)):
        q.step()
        e = q.estimate
        if e is not last:
            out.append((q.truth, e))
            last = e
    return out


def test_default_position_error_wanders_tens_of_cm_mostly_vertical(default_hover):
    # Compare with the truth at the estimate's own sample time (no delay by default).
    ez = [e.pos_ned[2] - tr.pos_ned[2] for tr, e in default_hover]
    exy = [math.hypot(e.pos_ned[0] - tr.pos_ned[0], e.pos_ned[1] - tr.pos_ned[1]) for tr, e in default_hover]
    assert 0.05 < max(abs(x) for x in ez) < 1.0
    assert statistics.pstdev(ez) > statistics.pstdev([e.pos_ned[0] - tr.pos_ned[0] for tr, e in default_hover])
    assert max(exy) < 0.6
    # Slowly wandering (plus 1 cm white noise): 1 s means move by centimetres, not decimetres.
    n = 83  # samples per second at 83 Hz
    means = [sum(ez[i:i + n]) / n for i in range(0, len(ez) - n, n)]
    assert max(abs(a - b) for a, b in zip(means, means[1:])) < 0.06


def test_default_velocity_error_is_a_tenth_to_a_few_tenths(default_hover):
    ev = [math.hypot(e.vel_ned[0] - tr.vel_ned[0], e.vel_ned[1] - tr.vel_ned[1]) for tr, e in default_hover]
    rms = math.sqrt(sum(x * x for x in ev) / len(ev))
    assert 0.07 < rms < 0.3
    assert max(ev) < 0.7


def test_default_heading_drifts_a_few_degrees(default_hover):
    dh = [math.degrees(math.remainder(e.yaw_rad - tr.yaw_rad, 2 * math.pi)) for tr, e in default_hover]
    assert 0.3 < max(abs(x) for x in dh) < 10.0


@pytest.fixture(scope="module")
def ekf2_hover():
    """60 s of offboard position hold at a fixed setpoint (the sim's model of PX4's position
    controller) with EKF2's errors as fitted to SIH (EstimatorConfig.ekf2_sih()): (setpoint, truth, estimate) at each new estimate."""
    q = F.airborne(seed=3, estimator=EstimatorConfig.ekf2_sih(), settle_s=1.0)
    sp = tuple(round(x, 1) for x in q.estimate.pos_ned)
    out = []
    last = None
    for _ in range(int(60.0 / q.dt_s)):
        q.fly_position(sp, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        q.step()
        e = q.estimate
        if e is not last:
            out.append((sp, q.truth, e))
            last = e
    return out


def _std(v: list[float]) -> float:
    return statistics.pstdev(v)


def _corr(a: list[float], b: list[float]) -> float:
    return statistics.correlation(a, b)


def _tau_1e(x: list[float], dt: float) -> float:
    """The lag at which the autocorrelation of x first falls below 1/e."""
    m = statistics.fmean(x)
    y = [v - m for v in x]
    v0 = sum(a * a for a in y)
    for lag in range(1, len(y)):
        if sum(a * b for a, b in zip(y, y[lag:])) / v0 < math.exp(-1.0):
            return lag * dt
    return math.inf


# The numbers ekf2_sih() is held to are EKF2's on SIH against SIH's ground truth (real PX4 SITL):
# bench/flight_quality.py --vehicle px4 raw runs (2026-12-18, 145 s flights, both controllers) and
# shared/data/px4-sitl-sih (hold_brake brake_hold, attitude_steps, offboard_loss, takeoff_land hold).
# The bounds are those ranges widened for a 60 s sample of one seed.

def test_ekf2_position_error_wanders_like_ekf2_on_sih(ekf2_hover):
    # Compare with the truth at the estimate's own sample time (no delay by default).
    err = [[e.pos_ned[i] - tr.pos_ned[i] for _, tr, e in ekf2_hover] for i in range(3)]
    # PX4: std per axis N/E 0.11-0.22 m, D 0.33-0.40 m (bench), larger vertically
    assert all(0.08 < _std(err[i]) < 0.3 for i in (0, 1))
    assert 0.15 < _std(err[2]) < 0.5 and _std(err[2]) > max(_std(err[0]), _std(err[1]))
    # ...wandering over seconds, neither jitter nor a constant: 1/e after 3.3-5.3 s (N/E), 6-8.5 s (D)
    dt = (ekf2_hover[-1][2].t_s - ekf2_hover[0][2].t_s) / (len(ekf2_hover) - 1)
    assert all(1.0 < _tau_1e(err[i], dt) < 8.0 for i in (0, 1))
    assert 2.0 < _tau_1e(err[2], dt) < 15.0


def test_ekf2_velocity_error_is_a_few_tenths(ekf2_hover):
    # PX4 (traces, |horizontal| rms over a phase): 0.28-0.39 m/s
    ev = [math.hypot(e.vel_ned[0] - tr.vel_ned[0], e.vel_ned[1] - tr.vel_ned[1]) for _, tr, e in ekf2_hover]
    rms = math.sqrt(sum(x * x for x in ev) / len(ev))
    assert 0.2 < rms < 0.45
    assert max(ev) < 1.2  # PX4: up to 0.85 m/s


def test_ekf2_estimate_is_smooth_sample_to_sample(ekf2_hover):
    """EKF2's output on SIH at 30 Hz (ODOMETRY), less a 5-sample running mean: position 0.7-1.6 mm
    rms, velocity 4-13 mm/s (the four traces' hovers): the IMU integrated, not white noise."""
    rows = ekf2_hover[::4]  # the estimate at 125 Hz -> every 32 ms, as ODOMETRY
    for i in range(3):
        for get, bound in ((lambda e: e.pos_ned[i], 0.004), (lambda e: e.vel_ned[i], 0.03)):
            x = [get(e) for _, _, e in rows]
            hf = [x[k] - statistics.fmean(x[k - 2:k + 3]) for k in range(2, len(x) - 2)]
            assert math.sqrt(sum(v * v for v in hf) / len(hf)) < bound


def test_ekf2_position_error_is_the_velocity_error_integrated_and_pulled_back(ekf2_hover):
    """EKF2's position error on SIH is its velocity error integrated and pulled back by the GNSS
    fusion within about a second (least squares over the traces' phases: r^2 0.8-0.99 horizontally
    with time constants 0.5-1.5 s), so its position moves against its own velocity (1 s windows:
    0.11-0.33 m/s rms); an estimate whose velocity were its position's rate shows neither."""
    t = [e.t_s for _, _, e in ekf2_hover]
    for i in (0, 1):
        pe = [e.pos_ned[i] - tr.pos_ned[i] for _, tr, e in ekf2_hover]
        ve = [e.vel_ned[i] - tr.vel_ned[i] for _, tr, e in ekf2_hover]
        x = [0.0]
        for k in range(1, len(t)):
            x.append(x[-1] + (ve[k] - x[-1] / 1.0) * (t[k] - t[k - 1]))
        slope, icept = statistics.linear_regression(x, pe)
        resid = [p - (slope * a + icept) for a, p in zip(x, pe)]
        r2 = 1.0 - sum(r * r for r in resid) / sum((p - statistics.fmean(pe)) ** 2 for p in pe)
        assert r2 > 0.6 and 0.5 < slope < 1.5
        n = int(round(1.0 / ((t[-1] - t[0]) / (len(t) - 1))))
        inc = [(ekf2_hover[k + n][2].pos_ned[i] - ekf2_hover[k][2].pos_ned[i]) / (t[k + n] - t[k])
               - statistics.fmean(e.vel_ned[i] for _, _, e in ekf2_hover[k:k + n + 1]) for k in range(len(t) - n)]
        assert 0.08 < math.sqrt(sum(v * v for v in inc) / len(inc)) < 0.35


def test_ekf2_a_controller_on_the_estimate_holds_off_its_setpoint_on_the_truths_side(ekf2_hover):
    """On PX4 SITL both PX4's own controller and ours hover 0.38 m rms off their setpoint in their
    own estimate, and the truth is further off on the same side: corr(estimate - setpoint,
    truth - estimate) +0.82..+0.94 per axis, in all six 30 s hovers. (The velocity reads an error
    the position only partly follows: the controller flies the velocity, the position lags it.)"""
    for i in (0, 1):
        off = [e.pos_ned[i] - sp[i] for sp, _, e in ekf2_hover]
        ekf = [tr.pos_ned[i] - e.pos_ned[i] for _, tr, e in ekf2_hover]
        assert _std(off) > 0.1
        assert _corr(off, ekf) > 0.25
    h = [math.hypot(e.pos_ned[0] - sp[0], e.pos_ned[1] - sp[1]) for sp, _, e in ekf2_hover]
    assert math.sqrt(sum(x * x for x in h) / len(h)) > 0.15


def test_ekf2_velocity_error_fades_on_the_ground():
    """Armed in Hold on the ground (not taken off): EKF2's velocity error fades there (SIH traces:
    0.02-0.09 m/s before take-off), so the land detector keeps it landed and the motors idle. (What
    stays is the position wander's own rate, ~0.1 m/s vertically; EKF2 there: 0.03 m/s.)"""
    q = SimQuad("sihsim_quadx", seed=1, estimator=EstimatorConfig.ekf2_sih(instant=True))
    q.set_armed(True)
    q.fly_hold()
    q.run(10.0)
    tr, e = q.truth, q.estimate
    assert tr.on_ground and q.landed and max(tr.motors) < 0.05
    assert math.dist(e.vel_ned, tr.vel_ned) < 0.15


def test_delay_and_rate():
    q = SimQuad("sihsim_quadx", seed=4, estimator=EstimatorConfig.perfect(delay_s=0.1, rate_hz=10.0))
    q.set_armed(True)
    q.fly_takeoff(3.0)
    q.run(6.0)  # climbing
    stamps = []
    for _ in range(125):  # 0.5 s
        q.step()
        e, tr = q.estimate, q.truth
        if not stamps or stamps[-1] != e.t_s:
            stamps.append(e.t_s)
        # Its sample time lags the truth by the delay (up to one 100 ms period more).
        assert 0.1 - 1e-9 <= tr.t_s - e.t_s <= 0.2 + 1e-9
    gaps = [b - a for a, b in zip(stamps, stamps[1:])]
    assert len(gaps) >= 4 and all(abs(g - 0.1) < 1e-6 for g in gaps)  # a new estimate every 100 ms


def test_reset_jumps_the_position_and_counts():
    q = F.airborne(seed=5)
    e0 = q.estimate
    q.jump_estimate(1.0, -2.0, 0.5)
    q.run(0.02)
    e1 = q.estimate
    assert e1.xy_reset_counter == e0.xy_reset_counter + 1 and e1.z_reset_counter == e0.z_reset_counter + 1
    assert e1.delta_xy_m == (1.0, -2.0) and e1.delta_z_m == 0.5
    assert e1.pos_ned[0] - q.truth.pos_ned[0] == pytest.approx(1.0, abs=0.05)
    q.jump_estimate(0.0, 0.0, 1.0, count_reset=False)
    q.run(0.02)
    assert q.estimate.z_reset_counter == e1.z_reset_counter


def test_freeze_stops_the_published_estimate_but_px4_flies_on():
    q = F.airborne(seed=6, estimator=EstimatorConfig())
    q.freeze_estimate(True)
    frozen = q.estimate
    q.run(3.0)
    assert q.estimate is frozen
    p0 = q.truth.pos_ned
    q.run(3.0)
    assert math.dist(q.truth.pos_ned, p0) < 0.3  # the vehicle still holds
    q.freeze_estimate(False)
    q.run(0.02)
    assert q.estimate.t_s > frozen.t_s + 5.0


def test_invalidated_estimate_reports_invalid_and_the_vehicle_descends_level():
    q = F.airborne(seed=7)
    q.set_estimate_valid(False)
    q.run(0.02)
    e = q.estimate
    assert not (e.pos_valid or e.v_xy_valid or e.attitude_valid)
    d0 = q.truth.pos_ned[2]
    q.run(2.0)
    assert q.truth.pos_ned[2] > d0 + 0.3 and not q.truth.crashed  # PX4 cannot hold: it sinks
    q.set_estimate_valid(True)
    q.run(0.02)
    assert q.estimate.pos_valid


@pytest.mark.parametrize(
    "kw, match",
    [({"rate_hz": 0.0}, "rate_hz"), ({"delay_s": -1.0}, "delay_s"), ({"pos_offset_sigma_m": (0.1, 0.1)}, "pos_offset_sigma_m"),
     ({"vel_error_tau_s": 0.0}, "vel_error_tau_s"),
     ({"pos_offset_tau_s": (3.0, 3.0, 0.0)}, "pos_offset_tau_s"), ({"vel_error_pos_tau_s": (1.0, 1.0)}, "vel_error_pos_tau_s"),
     ({"vel_error_rate_tau_s": -1.0}, "vel_error_rate_tau_s")],
)
def test_bad_estimator_config_is_refused_by_name(kw, match):
    with pytest.raises(ValueError, match=match):
        EstimatorConfig(**kw)
