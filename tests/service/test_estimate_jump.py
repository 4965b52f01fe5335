"""An estimate jump WITHOUT a reset counter change (|dpos - v dt| between consecutive samples,
vehicle timestamps) is a failsafe, never a move to fly; noisy normal flight and link gaps are not."""

from __future__ import annotations

import math
import random
from dataclasses import replace

import numpy as np
import pytest

from daemon.config import loads
from daemon.service import supervisor as S
from daemon.service.app import App, unexplained_jump_m
from daemon.vehicle import telemetry as tm


def _od(t_s: float, pos, vel=(0.0, 0.0, 0.0), counter: int = 0) -> tm.Odometry:
    return tm.Odometry(t_s=t_s, pos_ned=np.array(pos, dtype=float), vel_ned=np.array(vel, dtype=float),
                       q_ned_frd=np.array([1.0, 0.0, 0.0, 0.0]), reset_counter=counter)


def _snap(od: tm.Odometry) -> tm.Snapshot:
    return tm.Snapshot(now_mono=od.t_s, connected=True, odom=od, odom_age_s=0.01, q_ned_frd=od.q_ned_frd, att_t_s=od.t_s,
                       att_age_s=0.01, armed=True, flight_mode="OFFBOARD", landed_state="IN_AIR", healthy=True, health_known=True,
                       battery_pct=80.0, rc_available=True, rc_lost_for_s=0.0, rc_fields=None, link_age_s=0.3)


def _engaged() -> S.Supervisor:
    return replace(S.Supervisor(limits=S.Limits(reset_jump_max_m=2.0)), state=S.State.ENGAGED, mode=S.Mode.OFFBOARD)


def _obs(**kw) -> S.Observation:
    return S.Observation(connected=True, armed=True, flight_mode="OFFBOARD", pos_ned=(0.0, 0.0, -2.0), pos_valid=True,
                         healthy=True, pos_age_s=0.02, att_age_s=0.01, link_age_s=0.3, streaming=True, **kw)


def test_uncounted_jump_is_measured_and_counted_one_is_left_to_reset_jump(tmp_path):
    app = App(loads("", "t.yaml"), None, socket_path=str(tmp_path / "s.sock"), env={})
    t, pos, vel = 10.0, np.array([1.0, 2.0, -3.0]), np.array([0.5, 0.0, 0.0])
    app._vehicle_state(_snap(_od(t, pos, vel)))
    app._vehicle_state(_snap(_od(t + 0.012, pos + vel * 0.012, vel)))
    assert app._estimate_jump_m < 0.01
    app._vehicle_state(_snap(_od(t + 0.024, pos + vel * 0.024 + [4.0, 0.0, 0.0], vel)))  # the sim's dn=4, count_reset=False
    assert app._estimate_jump_m == pytest.approx(4.0, abs=1e-6) and app._reset_jump_m == 0.0
    obs = app._observation(_snap(_od(t + 0.024, pos)), None, None, True, 0.0)
    assert obs.estimate_jump_m == pytest.approx(4.0, abs=1e-6)
    # the same jump with the counter changed is the reset_jump check's, not this one's
    app._vehicle_state(_snap(_od(t + 0.036, pos + vel * 0.036 + [8.0, 0.0, 0.0], vel, counter=1)))
    assert app._estimate_jump_m == 0.0 and app._reset_jump_m == pytest.approx(4.0, abs=1e-6)


def test_uncounted_jump_fails_safe_to_hold_with_value_and_bound():
    f, _ = S.check_failsafes(_engaged(), _obs(estimate_jump_m=4.15), 100.0)
    assert f is not None and (f.reason, f.action) == ("estimate_jump", "hold")
    assert f.value == pytest.approx(4.15) and f.bound == pytest.approx(2.0)
    assert S.check_failsafes(_engaged(), _obs(estimate_jump_m=1.9), 100.0)[0] is None
    # the bound is failsafe.reset_jump_max_m, with a noise floor below which nothing is a jump
    lim = S.Limits(reset_jump_max_m=0.05)
    assert S.check_failsafes(replace(_engaged(), limits=lim), _obs(estimate_jump_m=0.9), 100.0)[0] is None
    assert S.check_failsafes(replace(_engaged(), limits=lim), _obs(estimate_jump_m=1.1), 100.0)[0].reason == "estimate_jump"
    assert S.check_failsafes(replace(_engaged(), limits=S.Limits(reset_jump_max_m=None)), _obs(estimate_jump_m=40.0), 100.0)[0] is None


def test_gaps_reboots_and_invalid_samples_are_not_judged():
    a = _od(10.0, (0.0, 0.0, -2.0), (3.0, 0.0, 0.0))
    assert unexplained_jump_m(a, _od(10.6, (0.0, 0.0, -2.0), (3.0, 0.0, 0.0))) == 0.0  # link gap: velocity no longer predicts
    assert unexplained_jump_m(a, _od(10.4, (1.2, 0.0, -2.0), (3.0, 0.0, 0.0))) == pytest.approx(0.0, abs=1e-9)
    assert unexplained_jump_m(a, _od(0.5, (9.0, 0.0, -2.0))) == 0.0  # time backwards: the vehicle rebooted
    assert unexplained_jump_m(a, _od(10.0, (9.0, 0.0, -2.0))) == 0.0
    assert unexplained_jump_m(_od(10.0, (math.nan,) * 3), _od(10.01, (5.0, 0.0, -2.0))) == 0.0
    assert unexplained_jump_m(a, _od(math.nan, (5.0, 0.0, -2.0))) == 0.0


@pytest.mark.parametrize("rate_hz", [30.0, 83.3, 250.0])
def test_noisy_flight_never_looks_like_a_jump(rate_hz):
    """Brisk flight (accelerations to 4 m/s^2, speeds to 9 m/s) with the sim's noisy estimate: white
    velocity noise 0.3 m/s, a wandering position offset of tens of cm, position noise, irregular
    sample spacing (jitter and lost samples up to 0.5 s)."""
    rng = random.Random(7)
    dt0 = 1.0 / rate_hz
    t, p, v, off = 0.0, np.zeros(3), np.zeros(3), np.zeros(3)
    prev = _od(t, p, v)
    worst = 0.0
    for i in range(int(120 * rate_hz)):
        step = dt0 * rng.uniform(0.7, 1.3) * (rng.randint(2, 15) if rng.random() < 0.01 else 1)
        acc = 4.0 * np.array([math.sin(0.7 * t), math.cos(0.45 * t), 0.3 * math.sin(1.3 * t)])
        p, v, t = p + v * step + 0.5 * acc * step * step, v + acc * step, t + step
        off += step * np.array([rng.gauss(0, 0.4) for _ in range(3)]) - off * step / 5.0  # wander, tens of cm
        v_est = v + np.array([rng.gauss(0, 0.3) for _ in range(3)])
        od = _od(t, p + off + np.array([rng.gauss(0, 0.01) for _ in range(3)]), v_est)
        worst = max(worst, unexplained_jump_m(prev, od))
        prev = od
    assert worst < S.ESTIMATE_JUMP_FLOOR_M, worst
