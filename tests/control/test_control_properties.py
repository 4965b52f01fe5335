"""Property tests of the law: random states, setpoints (NaN mixes), sticks, modes and gains.

Whatever comes in: the output is finite, the quaternion is unit, the tilt stays within the
limit in force, the collective thrust within [min, max], the thrust never points down, and a
hover-thrust change gives no output bump.
"""

import copy
import math
from dataclasses import replace

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from daemon.control.controller import PositionController
from daemon.control.params import ControlParams
from daemon.control.types import ControlInput, Follow, Land, Mode, OffboardSetpoint, Sticks, Takeoff, VehicleState, Waypoints

from control_helpers import quat_yaw, tilt_of

NAN = math.nan
SETTINGS = settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.too_slow])

maybe_nan = st.one_of(st.just(NAN), st.floats(-50, 50))
finite_or_nan3 = st.tuples(maybe_nan, maybe_nan, maybe_nan)
bad_float = st.sampled_from([NAN, math.inf, -math.inf, 1e12, -1e12])
any3 = st.one_of(finite_or_nan3, st.tuples(bad_float, maybe_nan, maybe_nan))


@st.composite
def params(draw):
    hover = draw(st.floats(0.1, 0.8))
    thr_min = draw(st.floats(0.0, hover * 0.8))
    thr_max = draw(st.floats(min(1.0, hover + 0.1), 1.0))
    return replace(
        ControlParams(),
        hover_thrust=hover, thr_min=thr_min, thr_max=thr_max,
        xy_p=draw(st.floats(0.0, 10.0)), z_p=draw(st.floats(0.0, 10.0)),
        xy_vel_p_acc=draw(st.floats(0.0, 20.0)), xy_vel_i_acc=draw(st.floats(0.0, 20.0)), xy_vel_d_acc=draw(st.floats(0.0, 5.0)),
        z_vel_p_acc=draw(st.floats(0.0, 30.0)), z_vel_i_acc=draw(st.floats(0.0, 30.0)), z_vel_d_acc=draw(st.floats(0.0, 5.0)),
        tilt_max_air_rad=math.radians(draw(st.floats(5.0, 89.0))),
        tilt_max_lnd_rad=math.radians(draw(st.floats(1.0, 30.0))),
        man_tilt_max_rad=math.radians(draw(st.floats(1.0, 89.0))),
        thr_xy_marg=draw(st.floats(0.0, 0.5)),
        drag_lin_xy=draw(st.floats(0.0, 5.0)), drag_lin_z=draw(st.floats(0.0, 5.0)),
        spoolup_time_s=draw(st.sampled_from([0.0, 0.05])), tko_ramp_t_s=draw(st.sampled_from([0.0, 0.1, 3.0])),
        use_hte=draw(st.sampled_from([0.0, 1.0])),
    )


@st.composite
def vehicle_state(draw):
    yaw = draw(st.one_of(st.floats(-10, 10), st.just(NAN)))
    q = quat_yaw(yaw if math.isfinite(yaw) else 0.3)
    if draw(st.booleans()):
        q = np.array(draw(st.tuples(*[st.floats(-1, 1)] * 4)))  # any (even zero) quaternion
    return VehicleState(
        t_s=0.0, pos_ned=np.array(draw(any3)), vel_ned=np.array(draw(any3)), q_ned_frd=q, yaw_rad=yaw,
        armed=draw(st.booleans()) or True, xy_reset_counter=draw(st.integers(0, 2)), z_reset_counter=draw(st.integers(0, 2)),
    )


sticks_st = st.builds(Sticks, st.floats(-2, 2), st.floats(-2, 2), st.floats(-2, 2), st.floats(-1, 2))
offboard_st = st.builds(
    OffboardSetpoint, any3.map(np.array), any3.map(np.array), any3.map(np.array),
    maybe_nan, maybe_nan, st.booleans().map(lambda b: b and False) | st.just(True),
)
auto_st = st.one_of(
    st.none(), st.builds(Takeoff, st.floats(0.5, 20)), st.just(Land()),
    st.builds(Waypoints, st.lists(st.tuples(maybe_nan, maybe_nan, maybe_nan, maybe_nan), max_size=3).map(tuple), maybe_nan, maybe_nan),
    st.builds(Follow, any3.map(np.array), any3.map(np.array), finite_or_nan3.map(np.array)),
)
inputs_st = st.one_of(
    st.builds(ControlInput, st.sampled_from([Mode.MANUAL, Mode.ALTCTL, Mode.POSCTL]), sticks=st.one_of(sticks_st, st.none())),
    st.builds(ControlInput, st.just(Mode.OFFBOARD), offboard=st.one_of(offboard_st, st.none())),
    st.builds(ControlInput, st.just(Mode.AUTO), auto=auto_st),
)
dt_st = st.one_of(st.floats(-1, 1), st.sampled_from([0.0, 0.01, 0.004, NAN, math.inf]))


def check(out, p: ControlParams, inp: ControlInput):
    vecs = (out.q_ned_frd, out.thrust_ned, out.acc_sp_ned, out.term_p, out.term_i, out.term_d)
    assert all(np.all(np.isfinite(v)) for v in vecs)
    assert all(math.isfinite(x) for x in (out.roll_rad, out.pitch_rad, out.yaw_rad, out.thrust, out.hover_thrust))
    assert abs(np.linalg.norm(out.q_ned_frd) - 1.0) < 1e-9
    assert out.thrust_ned[2] <= 0.0  # never a downward thrust
    assert 0.0 <= out.thrust <= p.thr_max + 1e-9
    flying = out.takeoff_state == "flight"
    tilt = tilt_of(out.q_ned_frd)
    limit = p.tilt_max_air_rad if flying else p.tilt_max_lnd_rad
    if inp.mode in (Mode.MANUAL, Mode.ALTCTL) and not out.failsafe_setpoint:
        limit = p.man_tilt_max_rad if inp.mode is Mode.MANUAL else min(p.man_tilt_max_rad, limit)
    assert tilt <= limit + 1e-7
    if flying and out.thrust > 1e-6:
        assert out.thrust >= min(p.thr_min, p.thr_max) - 1e-9


@SETTINGS
@given(p=params(), states=st.lists(vehicle_state(), min_size=1, max_size=6), inputs=st.lists(inputs_st, min_size=1, max_size=6), dt=dt_st)
def test_output_always_within_bounds(p, states, inputs, dt):
    c = PositionController(p)
    for i in range(max(len(states), len(inputs)) * 2):
        inp = inputs[i % len(inputs)]
        out = c.update(states[i % len(states)], inp, dt)
        check(out, p, inp)


@SETTINGS
@given(
    p=params(),
    pos=st.tuples(st.floats(-20, 20), st.floats(-20, 20), st.floats(-30, -1)),
    vel=st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(-2, 2)),
    sp=st.tuples(st.floats(-20, 20), st.floats(-20, 20), st.floats(-30, -1)),
    new_hover=st.floats(0.1, 0.8),
    ticks=st.integers(1, 40),
)
def test_no_bump_on_hover_thrust_change(p, pos, vel, sp, new_hover, ticks):
    p = replace(p, use_hte=0.0, spoolup_time_s=0.0, tko_ramp_t_s=0.0, thr_max=max(p.thr_max, new_hover + 0.1))
    c = PositionController(p)
    st_ = VehicleState(0.0, np.array(pos), np.array(vel), quat_yaw(0.0), 0.0, True)
    inp = ControlInput(Mode.OFFBOARD, offboard=OffboardSetpoint(pos_ned=np.array(sp)))
    c.update(st_, ControlInput(Mode.OFFBOARD, offboard=OffboardSetpoint(pos_ned=np.array(pos) - [0, 0, 1])), 0.01)
    for _ in range(ticks):
        out = c.update(st_, inp, 0.01)
    if out.takeoff_state != "flight":
        return
    twin = copy.deepcopy(c)
    c.set_params(replace(p, hover_thrust=new_hover))
    a, b = c.update(st_, inp, 0.01), twin.update(st_, inp, 0.01)
    if abs(c._pc.vel_int[2]) >= 9.80665 - 1e-6:
        return  # the integrator limit (+/- g) cannot absorb a change that large
    assert a.hover_thrust == new_hover
    assert np.allclose(a.thrust_ned, b.thrust_ned, atol=1e-9)


junk = st.sampled_from([None, "x", (), (1.0,), [1.0, 2.0], {"a": 1}, object(), np.zeros(5), math.nan, 1e300])


@settings(max_examples=150, deadline=None)
@given(
    pos=st.one_of(junk, any3.map(np.array)), vel=st.one_of(junk, any3.map(np.array)), q=junk, yaw=junk,
    counter=junk, armed=st.one_of(junk, st.booleans()), mode=st.one_of(junk, st.sampled_from(list(Mode))),
    sticks=st.one_of(junk, sticks_st, st.builds(Sticks, junk, junk, junk, junk)),
    offboard=st.one_of(junk, offboard_st, st.builds(OffboardSetpoint, junk, junk, junk, junk, junk, junk)),
    auto=st.one_of(junk, auto_st, st.builds(Takeoff, junk), st.builds(Waypoints, junk, junk, junk), st.builds(Follow, junk, junk, junk)),
    dt=st.one_of(junk, dt_st),
)
def test_malformed_inputs_never_raise_and_output_stays_finite(pos, vel, q, yaw, counter, armed, mode, sticks, offboard, auto, dt):
    """Bad telemetry or commands are invalid input: the failsafe flies, nothing raises."""
    c = PositionController(ControlParams())
    good = VehicleState(0.0, np.array([0.0, 0.0, -5.0]), np.zeros(3), quat_yaw(0.0), 0.0, True)
    bad = VehicleState(0.0, pos, vel, q, yaw, armed, counter, counter)
    inp = ControlInput(mode, sticks=sticks, offboard=offboard, auto=auto)
    for s in (good, bad, good, bad):
        out = c.update(s, inp, dt)
        assert np.all(np.isfinite(out.q_ned_frd)) and math.isfinite(out.thrust)
        assert abs(np.linalg.norm(out.q_ned_frd) - 1.0) < 1e-9 and out.thrust_ned[2] <= 0.0


# ---- anti-windup as a property: whatever the gains, hover thrust, state and history, a vertical
# velocity error that saturates the thrust never moves the vertical integrator (into that side)
@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    hover=st.floats(0.2, 0.8), gp=st.floats(1.0, 8.0), gi=st.floats(0.2, 3.0), gd=st.floats(0.0, 0.5),
    warmup=st.lists(st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0)), min_size=0, max_size=30),
    demand=st.lists(st.tuples(st.floats(-3.0, 3.0), st.floats(60.0, 200.0), st.booleans()), min_size=1, max_size=40),
    dt=st.floats(0.004, 0.04),
)
def test_vertical_integrator_never_winds_into_saturation(hover, gp, gi, gd, warmup, demand, dt):
    from daemon.control.position_control import PositionControl

    p = ControlParams()
    gains = ((p.xy_vel_p_acc, p.xy_vel_p_acc, gp), (p.xy_vel_i_acc, p.xy_vel_i_acc, gi), (p.xy_vel_d_acc, p.xy_vel_d_acc, gd))
    pc = PositionControl(hover)
    nan3 = (math.nan, math.nan, math.nan)

    def step(vz_sp, vz):
        return pc.velocity_control((0.0, 0.0, vz_sp), (0.0, 0.0, vz), (0.0, 0.0, 0.0), nan3, dt, *gains,
                                   p.tilt_max_air_rad, p.thr_min, p.thr_max, p.thr_xy_marg, True)

    for vz_sp, vz in warmup:  # an ordinary history: some integral built up
        step(vz_sp, vz)
    for vz, err, climb in demand:  # then errors of 60-200 m/s: far beyond what thrust can give (any gains, hover)
        before = pc.vel_int[2]
        res = step(vz - err if climb else vz + err, vz)
        assert res.saturated_z
        assert pc.vel_int[2] == before, (climb, before, pc.vel_int[2])


# ---- horizontal tracking anti-windup as a property: a horizontal velocity error the tilt limit
# cannot follow, held for 5 s, must not wind the integrator up towards it (free integration would
# reach gi * error * 5 s, i.e. 30-600 m/s^2 here); the tracking keeps it under what the tilt limit
# can use at all, g tan(tilt_max)
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(hover=st.floats(0.2, 0.8), gp=st.floats(0.5, 3.0), gi=st.floats(0.3, 2.0), gd=st.floats(0.0, 0.5),
       dt=st.floats(0.004, 0.04), err=st.floats(20.0, 60.0), axis=st.sampled_from([0, 1]), sign=st.sampled_from([1.0, -1.0]))
def test_horizontal_integrator_does_not_wind_up_against_the_tilt_limit(hover, gp, gi, gd, dt, err, axis, sign):
    from daemon.control.control_math import G
    from daemon.control.position_control import PositionControl

    p = ControlParams()
    gains = ((gp, gp, p.z_vel_p_acc), (gi, gi, p.z_vel_i_acc), (gd, gd, p.z_vel_d_acc))
    pc = PositionControl(hover)
    sp = [0.0, 0.0, 0.0]
    sp[axis] = sign * err
    for _ in range(int(5.0 / dt)):
        res = pc.velocity_control(tuple(sp), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (math.nan,) * 3, dt, *gains,
                                  p.tilt_max_air_rad, p.thr_min, p.thr_max, p.thr_xy_marg, True)
    assert res.saturated_xy
    assert sign * pc.vel_int[axis] <= G * math.tan(p.tilt_max_air_rad), pc.vel_int
