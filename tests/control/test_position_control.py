"""The PositionControl library: validity at the door (512 combinations), P loop, velocity PID,
anti-windup, hover-thrust rescale."""

import itertools
import math

import pytest

from daemon.control.control_math import G
from daemon.control.params import ControlParams
from daemon.control.position_control import PositionControl, input_valid, position_control

NAN = math.nan
P = ControlParams()
GP = (P.xy_vel_p_acc, P.xy_vel_p_acc, P.z_vel_p_acc)
GI = (P.xy_vel_i_acc, P.xy_vel_i_acc, P.z_vel_i_acc)
GD = (P.xy_vel_d_acc, P.xy_vel_d_acc, P.z_vel_d_acc)
ZERO = (0.0, 0.0, 0.0)


def vc(pc, vel_sp, vel=ZERO, vel_dot=ZERO, acc_ff=(NAN, NAN, NAN), dt=0.01, integrate=True, gd=GD):
    return pc.velocity_control(vel_sp, vel, vel_dot, acc_ff, dt, GP, GI, gd, P.tilt_max_air_rad, P.thr_min, P.thr_max, P.thr_xy_marg, integrate)


def test_all_512_setpoint_combinations():
    """Like PX4's PositionControlTest: 2^9 finite/NaN patterns of pos/vel/acc setpoints."""
    n_valid = 0
    for bits in itertools.product([False, True], repeat=9):
        vals = [1.0 if b else NAN for b in bits]
        pos_sp, vel_sp, acc_sp = tuple(vals[0:3]), tuple(vals[3:6]), tuple(vals[6:9])
        every_axis = all(bits[i] or bits[3 + i] or bits[6 + i] for i in range(3))
        pairs = bits[0] == bits[1] and bits[3] == bits[4] and bits[6] == bits[7]
        expected = every_axis and pairs
        got = input_valid(pos_sp, vel_sp, acc_sp, ZERO, ZERO, ZERO)
        assert got == expected, bits
        n_valid += got
        if got:
            vel = position_control(pos_sp, ZERO, vel_sp, 1.0, 1.0, 5.0, 3.0, 1.5)
            res = vc(PositionControl(0.5), vel, acc_ff=acc_sp)
            assert all(map(math.isfinite, res.thr_sp + res.acc_sp))
    # count by hand: each of x/y pair and z choose a non-empty subset of {pos, vel, acc}: 7 * 7
    assert n_valid == 49


def test_invalid_when_controlled_state_unknown():
    assert not input_valid((1.0, 1.0, 1.0), (NAN,) * 3, (NAN,) * 3, (NAN, 0.0, 0.0), ZERO, ZERO)
    assert not input_valid((NAN,) * 3, (1.0, 1.0, 1.0), (NAN,) * 3, ZERO, (0.0, 0.0, NAN), ZERO)
    assert not input_valid((NAN,) * 3, (1.0, 1.0, 1.0), (NAN,) * 3, ZERO, ZERO, (NAN, 0.0, 0.0))
    # an uncontrolled state may be unknown
    assert input_valid((NAN, NAN, 1.0), (NAN,) * 3, (0.0, 0.0, NAN), (NAN, NAN, 0.0), ZERO, ZERO)


def test_position_p_loop_and_feed_forward():
    v = position_control((1.0, 2.0, -3.0), ZERO, (NAN, NAN, NAN), 0.95, 1.0, 12.0, 3.0, 1.5)
    assert v == pytest.approx((0.95, 1.9, -3.0))
    v = position_control((1.0, 0.0, NAN), ZERO, (0.5, 0.0, 0.2), 0.95, 1.0, 12.0, 3.0, 1.5)
    assert v == pytest.approx((1.45, 0.0, 0.2))


def test_horizontal_limit_keeps_p_before_feed_forward():
    # P pulls north (back to the path), a big feed-forward pushes east: P survives whole
    v = position_control((1.0, 0.0, 0.0), ZERO, (0.0, 20.0, NAN), 1.0, 1.0, 5.0, 3.0, 1.5)
    assert math.hypot(v[0], v[1]) == pytest.approx(5.0)
    assert v[0] == pytest.approx(1.0)


def test_vertical_velocity_limits():
    v = position_control((0.0, 0.0, -100.0), ZERO, (NAN,) * 3, 1.0, 1.0, 5.0, 3.0, 1.5)
    assert v[2] == pytest.approx(-3.0)
    v = position_control((0.0, 0.0, 100.0), ZERO, (NAN,) * 3, 1.0, 1.0, 5.0, 3.0, 1.5)
    assert v[2] == pytest.approx(1.5)
    # the takeoff ramp: a negative up limit forces a downward setpoint (lo wins)
    v = position_control((0.0, 0.0, -100.0), ZERO, (NAN,) * 3, 1.0, 1.0, 5.0, -2.0, 1.5)
    assert v[2] == pytest.approx(2.0)


def test_hover_at_zero_error():
    res = vc(PositionControl(0.37), ZERO)
    assert res.thr_sp == pytest.approx((0.0, 0.0, -0.37))


def test_derivative_on_measurement_no_kick_on_setpoint_step():
    pc1, pc2 = PositionControl(0.5), PositionControl(0.5)
    a = vc(pc1, (0.0, 0.0, 0.0), gd=(1.0, 1.0, 1.0))
    b = vc(pc2, (1.0, 0.0, 0.0), gd=(1.0, 1.0, 1.0))
    # only the P term differs: D depends on the measured acceleration, not on the error
    assert b.acc_sp[0] - a.acc_sp[0] == pytest.approx(GP[0] * 1.0)
    assert b.term_d == a.term_d == (0.0, 0.0, 0.0)
    c = vc(PositionControl(0.5), ZERO, vel_dot=(2.0, 0.0, 0.0), gd=(1.0, 1.0, 1.0))
    assert c.term_d[0] == pytest.approx(-2.0)


def test_vertical_conditional_anti_windup():
    pc = PositionControl(0.5)
    for _ in range(500):  # asks for far more climb than thrust max gives
        res = vc(pc, (0.0, 0.0, -50.0))
    assert res.saturated_z
    assert pc.vel_int[2] == 0.0  # never integrated into the saturated side
    pc2 = PositionControl(0.5)
    for _ in range(500):  # and not into the minimum thrust side either
        res = vc(pc2, (0.0, 0.0, 50.0))
    assert pc2.vel_int[2] == 0.0


def test_vertical_integrator_clamped_to_g():
    pc = PositionControl(0.5)
    # a downward feed-forward keeps the output unsaturated while the integral grows upwards:
    # only the +/- g limit stops it (the anti-windup would only at about -24 m/s^2)
    for _ in range(5000):
        res = vc(pc, (0.0, 0.0, -0.2), acc_ff=(NAN, NAN, 15.0), dt=0.04)
    assert pc.vel_int[2] == pytest.approx(-G)
    assert -P.thr_max < res.thr_sp[2] < -P.thr_min


def test_horizontal_tracking_anti_windup():
    pc = PositionControl(0.5)
    for _ in range(1000):
        res = vc(pc, (30.0, 0.0, 0.0))  # saturates the tilt
    assert res.saturated_xy
    # without tracking, 1000 ticks of error 30 would integrate 0.4*30*10 = 120 m/s^2
    assert pc.vel_int[0] < 10.0
    pc_free = PositionControl(0.5)
    for _ in range(1000):
        vc(pc_free, (0.5, 0.0, 0.0))  # unsaturated: integrates normally
    assert pc_free.vel_int[0] == pytest.approx(0.4 * 0.5 * 10.0)


def test_hover_thrust_change_without_bump():
    pc = PositionControl(0.5)
    state = dict(vel_sp=(0.3, 0.0, -0.4), vel=(0.1, 0.0, -0.1))
    for _ in range(50):
        vc(pc, **state)
    pc2 = PositionControl(0.5)
    pc2.vel_int = list(pc.vel_int)
    ref = vc(pc2, integrate=False, **state)
    pc.update_hover_thrust(0.62)
    after = vc(pc, integrate=False, **state)
    assert after.thr_sp[2] == pytest.approx(ref.thr_sp[2], abs=1e-12)
    assert pc.hover_thrust == 0.62
