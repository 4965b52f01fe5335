"""OFB_SHAPE_AUTO's jerk-limited reference generator and OFB_ATT_LAG's lead (daemon/control/smoothing.py).

The generator alone: a jumping target is reached without overshoot inside the velocity,
acceleration and jerk limits; a consistently moving target passes through unchanged. In the loop
(control_quadsim.Quad with an attitude lag): a 5 m follow step no longer overshoots, and the lead
shrinks the lag on a circle.
"""

import math
from dataclasses import replace

import numpy as np
import pytest

from daemon.control.auto import AutoState, Setpoint, auto_setpoint, shift_auto_state
from daemon.control.controller import PositionController
from daemon.control.params import ControlParams
from daemon.control.smoothing import ShapeLimits, ShapeState, attitude_lag_lead, shape_step
from daemon.control.types import ControlInput, Follow, Mode, Waypoints

from control_quadsim import Quad, fly

NAN = math.nan
DT = 0.02
PX4_AUTO = ShapeLimits(vel_xy=12.0, vel_up=3.0, vel_dn=1.5, acc_xy=3.0, acc_up=4.0, acc_dn=3.0, jerk=4.0)  # PX4 defaults
SITL = PX4_AUTO._replace(acc_xy=5.0, jerk=10.0)  # profile sitl_sih_quadx


def step_run(lim: ShapeLimits, target, seconds=15.0, dt=DT):
    st = ShapeState((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    rows = []
    for _ in range(int(seconds / dt)):
        out, st = shape_step(st, target, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), lim, dt)
        rows.append(out)
    return rows


@pytest.mark.parametrize("lim", [PX4_AUTO, SITL, PX4_AUTO._replace(acc_xy=2.0, jerk=2.0), SITL._replace(jerk=30.0)],
                         ids=["px4_defaults", "sitl", "slow", "stiff"])
@pytest.mark.parametrize("target", [(5.0, 0.0, 0.0), (0.2, 0.0, 0.0), (20.0, 0.0, 0.0), (-3.0, 4.0, 0.0),
                                    (0.0, 0.0, -3.0), (0.0, 0.0, 3.0), (3.0, 0.0, -2.0)])
def test_step_reaches_target_without_overshoot_within_limits(lim, target):
    rows = step_run(lim, target)
    tgt = np.array(target)
    dist0 = float(np.linalg.norm(tgt))
    along = [float(np.dot(np.array(r.pos), tgt)) / dist0 for r in rows]
    assert max(along) <= dist0 * 1.005 + 1e-3  # no overshoot (0.5 %)
    assert np.linalg.norm(np.array(rows[-1].pos) - tgt) < 0.02 * dist0  # and gets there
    for r, prev in zip(rows[1:], rows):
        vxy, axy = math.hypot(*r.vel[:2]), math.hypot(*r.acc[:2])
        assert vxy <= lim.vel_xy + 1e-6
        assert axy <= lim.acc_xy + 1e-6
        assert -lim.vel_up - 1e-6 <= r.vel[2] <= lim.vel_dn + 1e-6
        assert -lim.acc_up - 1e-6 <= r.acc[2] <= lim.acc_dn + 1e-6
        jxy = math.hypot(r.acc[0] - prev.acc[0], r.acc[1] - prev.acc[1]) / DT
        assert jxy <= lim.jerk * 1.001 + 1e-6
        assert abs(r.acc[2] - prev.acc[2]) / DT <= lim.jerk * 1.001 + 1e-6


def test_5m_step_is_fast_with_the_sitl_limits():
    """What the profile buys: 10-90 % of 5 m in under 1.7 s (PX4's own offboard step: ~1.9 s)."""
    rows = step_run(SITL, (5.0, 0.0, 0.0))
    t10 = next(i for i, r in enumerate(rows) if r.pos[0] >= 0.5) * DT
    t90 = next(i for i, r in enumerate(rows) if r.pos[0] >= 4.5) * DT
    assert t90 - t10 < 1.7


def test_consistent_moving_target_passes_unchanged():
    """A target whose position advances by its own velocity (a follow target, a trajectory) is
    the reference: position, velocity and acceleration as given."""
    w, r = 2.0 / 3.0, 3.0
    st = ShapeState()
    worst = 0.0
    for k in range(int(20.0 / DT)):
        t = k * DT
        p = (r * math.cos(w * t), r * math.sin(w * t), -5.0)
        v = (-r * w * math.sin(w * t), r * w * math.cos(w * t), 0.0)
        a = (-r * w * w * math.cos(w * t), -r * w * w * math.sin(w * t), 0.0)
        out, st = shape_step(st, p, v, a, PX4_AUTO, DT)
        worst = max(worst, float(np.linalg.norm(np.subtract(out.pos, p))), float(np.linalg.norm(np.subtract(out.vel, v))))
    assert worst < 2e-3


def test_nan_target_passes_through():
    out, st = shape_step(ShapeState(), (NAN, NAN, -3.0), (1.0, 0.0, NAN), (NAN, NAN, NAN), PX4_AUTO, DT)
    assert math.isnan(out.pos[0]) and out.pos[2] == -3.0 and out.vel[0] == 1.0


def test_shaping_is_off_by_default_and_follow_then_passes_the_target():
    p = ControlParams()
    assert p.shape_auto == 0.0 and p.att_lag_s == 0.0
    f = Follow(np.array([5.0, 0.0, -10.0]), np.array([0.0, 0.0, 0.0]))
    sp, _ = auto_setpoint(f, AutoState(), (0.0, 0.0, -10.0), False, p, (0.0, 0.0, 0.0), DT)
    assert sp.pos == (5.0, 0.0, -10.0) and math.isnan(sp.jerk[0])


def test_follow_jump_is_shaped_from_the_vehicle_and_estimator_reset_moves_the_reference():
    p = replace(ControlParams(), shape_auto=1.0, acc_hor=5.0, jerk_auto=10.0)
    f = Follow(np.array([5.0, 0.0, -10.0]), np.array([0.0, 0.0, 0.0]))
    s = AutoState()
    sp, s = auto_setpoint(f, s, (0.0, 0.0, -10.0), False, p, (0.0, 0.0, 0.0), DT)
    assert sp.pos[0] == pytest.approx(0.0, abs=1e-3)  # starts where the vehicle is
    for _ in range(10):
        sp, s = auto_setpoint(f, s, (0.0, 0.0, -10.0), False, p, (0.0, 0.0, 0.0), DT)
    assert 0.0 < sp.pos[0] < 0.2 and sp.vel[0] > 0.0 and sp.acc[0] > 0.0 and sp.jerk[0] > 0.0
    s2 = shift_auto_state(s, (1.0, 0.0, 0.0))
    assert s2.shape.pos[0] == pytest.approx(s.shape.pos[0] + 1.0)
    wp = Waypoints(((5.0, 0.0, -10.0, NAN),), cruise_speed_m_s=2.0, acceptance_radius_m=0.3)
    s = AutoState()
    for _ in range(80):
        sp, s = auto_setpoint(wp, s, (0.0, 0.0, -10.0), False, p, (0.0, 0.0, 0.0), DT)
    assert sp.vel[0] == pytest.approx(2.0, abs=0.05)  # goto: the cruise speed limits the reference


def test_attitude_lag_lead():
    acc, vel = attitude_lag_lead((1.0, 2.0, NAN), (10.0, NAN, 0.0), (3.0, 1.0, 0.5), 0.1)
    assert acc[0] == pytest.approx(2.0) and vel[0] == pytest.approx(3.1)
    assert acc[1] == 2.0 and vel[1] == 1.0  # no jerk: unchanged
    assert math.isnan(acc[2]) and vel[2] == 0.5
    assert attitude_lag_lead((1.0, 2.0, 3.0), (1.0, 1.0, 1.0), (0.0, 0.0, 0.0), 0.0) == ((1.0, 2.0, 3.0), (0.0, 0.0, 0.0))


# ------------------------------------------------------------------ in the loop
def _hover(p, quad):
    c = PositionController(p)
    hold = ControlInput(Mode.AUTO, auto=Follow(np.array([0.0, 0.0, -5.0]), np.array([0.0, 0.0, 0.0])))
    fly(c, quad, hold, 8.0 + p.spoolup_time_s + p.tko_ramp_t_s)
    assert np.linalg.norm(quad.pos - [0.0, 0.0, -5.0]) < 0.2
    return c


def _step_overshoot(shape: float, lag_s: float) -> tuple[float, float]:
    p = replace(ControlParams(), use_hte=0.0, shape_auto=shape, att_lag_s=lag_s, acc_hor=5.0, jerk_auto=10.0,
                drag_lin_xy=1.0, drag_lin_z=1.0)
    q = Quad(drag=1.0, tau_att_s=0.08)
    c = _hover(p, q)
    xs, ts = [], []
    fly(c, q, ControlInput(Mode.AUTO, auto=Follow(np.array([5.0, 0.0, -5.0]), np.array([0.0, 0.0, 0.0]))), 8.0,
        on_step=lambda qd, o: (xs.append(qd.pos[0]), ts.append(qd.t_s)))
    t10 = next(t for x, t in zip(xs, ts) if x >= 0.5)
    t90 = next(t for x, t in zip(xs, ts) if x >= 4.5)
    return (max(xs) / 5.0 - 1.0) * 100.0, t90 - t10


def test_shaped_follow_step_overshoots_less_in_the_loop():
    """The profile's settings (shaped, 0.1 s lead) against the raw step, with a 0.08 s attitude lag:
    less overshoot (measured 1.95 % against 2.96 %; the rest is the velocity integrator winding up
    while the vehicle trails the accelerating reference) at a rise under PX4's ~1.9 s."""
    ov_shaped, rise_shaped = _step_overshoot(1.0, 0.1)
    ov_raw, _ = _step_overshoot(0.0, 0.1)
    assert ov_shaped < 2.5
    assert ov_raw > ov_shaped + 0.7
    assert rise_shaped < 1.8


def _circle_rms(lag_s: float) -> float:
    p = replace(ControlParams(), use_hte=0.0, shape_auto=1.0, att_lag_s=lag_s, drag_lin_xy=1.0, drag_lin_z=1.0)
    r, w = 3.0, 2.0 / 3.0
    q = Quad(drag=1.0, tau_att_s=0.1, pos=np.array([r, 0.0, 0.0]))
    c = PositionController(p)
    fly(c, q, ControlInput(Mode.AUTO, auto=Follow(np.array([r, 0.0, -5.0]), np.array([0.0, 0.0, 0.0]))), 10.0)
    t0 = q.t_s
    errs = []

    def sp(quad):
        t = quad.t_s - t0
        pos = np.array([r * math.cos(w * t), r * math.sin(w * t), -5.0])
        if t > 8.0:
            errs.append(float(np.linalg.norm(quad.pos[:2] - pos[:2])))
        vel = np.array([-r * w * math.sin(w * t), r * w * math.cos(w * t), 0.0])
        acc = np.array([-r * w * w * math.cos(w * t), -r * w * w * math.sin(w * t), 0.0])
        return ControlInput(Mode.AUTO, auto=Follow(pos, vel, target_acc_ned=acc))

    fly(c, q, sp, 20.0)
    return float(np.sqrt(np.mean(np.square(errs))))


def test_attitude_lag_lead_shrinks_the_circle_error():
    lead, none = _circle_rms(0.1), _circle_rms(0.0)
    assert lead < 0.7 * none


# ------------------------------------------------------------------ hover thrust after a payload
def _hte_error_5s(noise: float) -> float:
    from test_control_closed_loop import goto, hover_at

    p = replace(ControlParams(), hte_ht_noise=noise, hover_thrust=0.49)
    c, q = hover_at((0.0, 0.0, -10.0), params=p, seconds=15.0)
    q.payload(1.2)
    hs = []
    fly(c, q, goto((0.0, 0.0, -10.0)), 5.0, on_step=lambda qd, o: hs.append(o.hover_thrust))
    return abs(hs[-1] / q.hover_thrust - 1.0)


def test_profile_hte_noise_finds_a_payload_within_5s():
    """sitl_sih_quadx's HTE_HT_NOISE 0.05: within 3 % of the true hover thrust 5 s after +20 %
    mass (issue 13's goal); PX4's default 0.0036 is still ~10 % off then."""
    assert _hte_error_5s(0.05) < 0.03
    assert _hte_error_5s(0.0036) > 0.05
