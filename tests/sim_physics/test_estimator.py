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
     ({"vel_error_tau_s": 0.0}, "vel_error_tau_s")],
)
def test_bad_estimator_config_is_refused_by_name(kw, match):
    with pytest.raises(ValueError, match=match):
        EstimatorConfig(**kw)
