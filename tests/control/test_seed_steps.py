"""One or more tests per step of the seed's loop (docs/SEED_MAP.md maps step -> function -> test).

Each test drives the public ``PositionController.update`` and checks what the step is for; the
few that look inside name the private field they read.
"""

import math
from dataclasses import replace

import numpy as np
import pytest

from daemon.control.controller import PositionController
from daemon.control.modes import MODE_FLAGS, begin_tick
from daemon.control.params import ControlParams
from daemon.control.types import ControlInput, Mode

from control_helpers import CENTRE, FAST, NAN, airborne, body_z, ofb, state, sticks, tilt_of, yaw_of

DT = 0.01


def run(c, st, inp, n, dt=DT):
    out = None
    for _ in range(n):
        out = c.update(st, inp, dt)
    return out


# --- 1. arming edge -------------------------------------------------------------------------
def test_arming_edge_resets_position_setpoint():
    a, b = state(pos=(0.0, 0.0, -10.0)), state(pos=(5.0, 5.0, -10.0))
    c = airborne(st=a)
    run(c, a, sticks(Mode.POSCTL), 20)  # position hold engaged at A
    run(c, state(pos=(5.0, 5.0, -10.0), armed=False), sticks(Mode.POSCTL), 3)
    # re-armed at B, throttle up to take off: the hold is at B, not at the old A
    out = run(c, b, sticks(Mode.POSCTL, throttle=1.0), 3)
    assert out.takeoff_state == "flight"
    assert out.pos_sp_ned[:2] == pytest.approx([5.0, 5.0])


def test_arming_edge_resets_yaw_setpoint_and_integrators():
    c = airborne()
    run(c, state(yaw=0.0), ofb(vel=(1.0, 0.0, 0.0)), 200)  # holds yaw 0, builds integral
    assert abs(c._pc.vel_int[0]) > 0.1
    run(c, state(yaw=1.0, armed=False), ofb(vel=(1.0, 0.0, 0.0)), 2)
    out = c.update(state(yaw=1.0), ofb(pos=(0.0, 0.0, -10.0)), DT)
    assert out.yaw_rad == pytest.approx(1.0)  # heading hold starts at the current heading
    assert np.all(out.term_i == 0.0)


# --- 2. per-mode flags ----------------------------------------------------------------------
def test_mode_flags_table():
    f = MODE_FLAGS
    assert not f[Mode.MANUAL].climb_rate and not f[Mode.MANUAL].velocity and f[Mode.MANUAL].manual
    assert f[Mode.ALTCTL].climb_rate and f[Mode.ALTCTL].altitude and not f[Mode.ALTCTL].velocity
    assert f[Mode.POSCTL].velocity and f[Mode.POSCTL].position and f[Mode.POSCTL].manual
    assert f[Mode.OFFBOARD].offboard and f[Mode.OFFBOARD].velocity and not f[Mode.OFFBOARD].manual
    assert f[Mode.AUTO].auto and f[Mode.AUTO].position


def test_begin_tick_clears_holds_outside_their_modes():
    lf = begin_tick(Mode.ALTCTL, True, True)
    assert lf.run_pos_control and lf.run_alt_control
    assert not lf.pos_hold_engaged and lf.alt_hold_engaged
    lf = begin_tick(Mode.OFFBOARD, True, True)
    assert not lf.pos_hold_engaged and not lf.alt_hold_engaged
    lf = begin_tick(Mode.POSCTL, True, True)
    assert lf.pos_hold_engaged and lf.alt_hold_engaged


def test_manual_mode_runs_no_velocity_loop():
    c = airborne()
    a = c.update(state(vel=(0.0, 0.0, 0.0)), sticks(Mode.MANUAL), DT)
    b = c.update(state(vel=(4.0, 3.0, 1.0)), sticks(Mode.MANUAL), DT)
    assert np.allclose(a.thrust_ned, b.thrust_ned)  # velocity does not matter: sticks fly


# --- 3. sticks ------------------------------------------------------------------------------
def test_stick_dead_zone_gives_hold():
    c = airborne()
    out = run(c, state(), sticks(Mode.POSCTL, roll=0.05, pitch=-0.08), 5)
    assert out.pos_sp_ned[0] == pytest.approx(0.0) and out.vel_sp_ned[:2] == pytest.approx([0.0, 0.0], abs=1e-6)
    out = run(c, state(), sticks(Mode.POSCTL, pitch=0.5), 300)
    assert out.vel_sp_ned[0] > 0.5 and math.isnan(out.pos_sp_ned[0])


def test_stick_expo_and_velocity_rotated_by_yaw():
    from daemon.control.sticks import stick_velocity_xy
    from daemon.control.types import Sticks
    p = ControlParams()
    v = stick_velocity_xy(Sticks(0.0, 0.55, 0.0, 0.5), 0.0, p)  # 0.5 after the dead zone
    assert v[0] == pytest.approx((0.4 * 0.5 + 0.6 * 0.125) * p.vel_manual)
    assert stick_velocity_xy(Sticks(0.0, 1.0, 0.0, 0.5), 0.0, p)[0] == pytest.approx(p.vel_manual)
    v = stick_velocity_xy(Sticks(0.0, 1.0, 0.0, 0.5), math.pi / 2, p)  # facing east, stick forward
    assert v == pytest.approx((0.0, p.vel_manual), abs=1e-9)
    v = stick_velocity_xy(Sticks(1.0, 1.0, 0.0, 0.5), 0.0, p)
    assert math.hypot(*v) == pytest.approx(p.vel_manual)  # diagonal no faster


def test_climb_rate_from_throttle():
    from daemon.control.sticks import stick_climb_rate
    from daemon.control.types import Sticks
    p = ControlParams()
    assert stick_climb_rate(Sticks(0, 0, 0, 1.0), p) == pytest.approx(-p.z_vel_max_up)
    assert stick_climb_rate(Sticks(0, 0, 0, 0.0), p) == pytest.approx(p.z_vel_max_dn)
    assert stick_climb_rate(Sticks(0, 0, 0, 0.53), p) == 0.0  # dead zone


def test_position_hold_engages_only_when_slow():
    c = airborne()
    out = run(c, state(pos=(3.0, 0.0, -10.0), vel=(2.0, 0.0, 0.0)), sticks(Mode.POSCTL), 5)
    assert math.isnan(out.pos_sp_ned[0])  # centred but too fast: brake with velocity control
    assert out.vel_sp_ned[0] < 2.0
    out = run(c, state(pos=(3.0, 0.0, -10.0), vel=(0.3, 0.0, 0.0)), sticks(Mode.POSCTL), 1)
    assert out.pos_sp_ned[0] == pytest.approx(3.0)  # engaged where the vehicle is


def test_uncontrolled_axis_takes_current_position_so_hold_engages_there():
    """Seed: where position is not controlled, take the current position as the setpoint."""
    c = airborne()
    run(c, state(pos=(0.0, 0.0, -10.0)), sticks(Mode.POSCTL), 10)  # hold at 0
    for x in np.linspace(0.0, 6.0, 30):  # fly north with the stick
        c.update(state(pos=(x, 0.0, -10.0), vel=(3.0, 0.0, 0.0)), sticks(Mode.POSCTL, pitch=0.5), DT)
    out = run(c, state(pos=(6.05, 0.0, -10.0), vel=(0.1, 0.0, 0.0)), sticks(Mode.POSCTL), 1)
    assert out.pos_sp_ned[0] == pytest.approx(6.0)  # the last position tracked, not back to 0


def test_altitude_hold_engages_when_throttle_centred():
    c = airborne()
    out = run(c, state(pos=(0, 0, -10.0)), sticks(Mode.ALTCTL), 5)
    assert out.pos_sp_ned[2] == pytest.approx(-10.0)  # held at -10
    for z in np.linspace(-10.0, -12.0, 20):  # climb with the throttle
        out = c.update(state(pos=(0, 0, z), vel=(0, 0, -1.0)), sticks(Mode.ALTCTL, throttle=0.9), DT)
    assert math.isnan(out.pos_sp_ned[2]) and out.vel_sp_ned[2] < 0
    out = run(c, state(pos=(0, 0, -12.0), vel=(0, 0, -0.2)), sticks(Mode.ALTCTL), 1)
    assert out.pos_sp_ned[2] == pytest.approx(-12.0)  # held where the climb stopped


def test_heading_hold_and_yaw_rate_limited():
    p = FAST
    c = airborne()
    run(c, state(yaw=0.0), sticks(Mode.POSCTL), 5)
    out = run(c, state(yaw=0.3), sticks(Mode.POSCTL), 5)
    assert out.yaw_rad == pytest.approx(0.0, abs=1e-9)  # holds the heading (0) as the vehicle drifts
    # full yaw stick: the setpoint advances at MPC_MAN_Y_MAX but never leads by more than
    # max_rate / MC_YAW_P
    yaw_sp = [c.update(state(yaw=0.0), sticks(Mode.POSCTL, yaw=1.0), DT).yaw_rad for _ in range(100)]
    steps = np.diff(yaw_sp)
    assert steps.max() == pytest.approx(p.man_yaw_max_rad_s * DT, rel=1e-6)
    assert max(yaw_sp) <= p.man_yaw_max_rad_s / 2.8 + 1e-9


def test_roll_pitch_from_sticks_limited_by_man_tilt_max():
    p = FAST
    c = airborne()
    out = c.update(state(), sticks(Mode.MANUAL, roll=1.0), DT)
    assert out.roll_rad == pytest.approx(p.man_tilt_max_rad)
    out = c.update(state(), sticks(Mode.MANUAL, pitch=1.0), DT)
    assert out.pitch_rad == pytest.approx(-p.man_tilt_max_rad)  # forward = nose down
    out = c.update(state(), sticks(Mode.MANUAL, roll=1.0, pitch=1.0), DT)
    assert tilt_of(out.q_ned_frd) <= p.man_tilt_max_rad + 1e-9
    out = c.update(state(), sticks(Mode.ALTCTL, roll=-1.0), DT)
    assert out.roll_rad == pytest.approx(-p.man_tilt_max_rad, abs=1e-6)


def test_throttle_in_manual():
    p = FAST
    c = airborne()
    assert c.update(state(), sticks(Mode.MANUAL, throttle=0.5), DT).thrust == pytest.approx(p.hover_thrust)
    assert c.update(state(), sticks(Mode.MANUAL, throttle=1.0), DT).thrust == pytest.approx(p.thr_max)
    assert c.update(state(), sticks(Mode.MANUAL, throttle=0.0), DT).thrust == pytest.approx(p.thr_min)


# --- 4. position P loop and limits ----------------------------------------------------------
def test_position_p_loop_gives_velocity_setpoint():
    c = airborne()
    out = run(c, state(), ofb(pos=(1.0, 0.0, -10.5)), 100)
    assert out.vel_sp_ned == pytest.approx([FAST.xy_p * 1.0, 0.0, FAST.z_p * -0.5])


def test_velocity_limits_horizontal_and_vertical():
    c = airborne(replace(FAST, acc_hor_max=20.0, acc_up_max=20.0))
    out = run(c, state(), ofb(pos=(100.0, 100.0, -200.0)), 300)
    assert np.hypot(*out.vel_sp_ned[:2]) == pytest.approx(FAST.xy_vel_max)
    assert out.vel_sp_ned[2] == pytest.approx(-FAST.z_vel_max_up)
    out = run(c, state(vel=(0.0, 0.0, 1.5)), ofb(pos=(0.0, 0.0, 100.0)), 300)
    assert out.vel_sp_ned[2] == pytest.approx(FAST.z_vel_max_dn)


# --- 5. acceleration limiting against vel_sp_prev -------------------------------------------
def test_acceleration_limiting_horizontal_up_down():
    p = FAST
    c = airborne()
    out = c.update(state(), ofb(vel=(5.0, 0.0, 0.0)), DT)
    assert out.vel_sp_ned[0] == pytest.approx(p.acc_hor_max * DT)
    c = airborne()
    out = c.update(state(), ofb(vel=(0.0, 0.0, -3.0)), DT)
    assert out.vel_sp_ned[2] == pytest.approx(-p.acc_up_max * DT)
    c = airborne()
    out = c.update(state(), ofb(vel=(0.0, 0.0, 1.5)), DT)
    assert out.vel_sp_ned[2] == pytest.approx(p.acc_down_max * DT)


# --- 6. velocity PID: derivative on measured velocity, integral resets, bumpless entry ------
def test_derivative_acts_on_filtered_measured_velocity():
    c = airborne(replace(FAST, acc_hor_max=20.0))
    c.update(state(vel=(0.0, 0.0, 0.0)), ofb(vel=(0.0, 0.0, 0.0)), DT)
    out = c.update(state(vel=(0.1, 0.0, 0.0)), ofb(vel=(0.1, 0.0, 0.0)), DT)  # no error, a velocity step
    raw = 0.1 / DT * FAST.xy_vel_d_acc
    assert out.term_p[0] == pytest.approx(0.0, abs=1e-9)
    assert 0.0 < -out.term_d[0] < raw  # low-passed (MPC_VELD_LP), not the raw derivative


def test_integral_xy_reset_on_posctl_entry_not_z_from_altctl():
    c = airborne()
    run(c, state(), ofb(vel=(1.0, 0.0, 0.3)), 200)  # builds xy and z integral
    iz = c._pc.vel_int[2]
    assert abs(c._pc.vel_int[0]) > 0.1 and abs(iz) > 0.1
    out = c.update(state(), sticks(Mode.ALTCTL), DT)  # climb rate stays enabled: z kept
    assert out.term_i[2] == pytest.approx(iz, abs=0.05)
    out = c.update(state(), sticks(Mode.POSCTL), DT)
    assert out.term_i[0] == pytest.approx(0.0, abs=1e-6) and out.term_i[1] == pytest.approx(0.0, abs=1e-6)


def test_integral_z_reset_on_altctl_entry_from_manual():
    c = airborne()
    run(c, state(), ofb(vel=(0.0, 0.0, 0.3)), 200)
    assert abs(c._pc.vel_int[2]) > 0.1
    c.update(state(), sticks(Mode.MANUAL), DT)
    assert abs(c._pc.vel_int[2]) > 0.1  # the seed resets on entry, not in manual
    out = c.update(state(), sticks(Mode.ALTCTL), DT)
    assert out.term_i[2] == pytest.approx(0.0, abs=1e-6)  # seed: thrust_int(2) = -thr_hover


@pytest.mark.parametrize("from_mode", [Mode.MANUAL, Mode.ALTCTL])
def test_bumpless_entry_into_posctl(from_mode):
    c = airborne()
    moving = state(vel=(3.0, 2.0, 0.0))
    before = run(c, moving, sticks(from_mode, roll=0.4, pitch=0.3, throttle=0.55), 10)
    first = c.update(moving, sticks(Mode.POSCTL), DT)
    assert np.allclose(first.thrust_ned, before.thrust_ned, atol=5e-3)
    second = c.update(moving, sticks(Mode.POSCTL), DT)
    assert np.linalg.norm(second.thrust_ned - first.thrust_ned) < 0.02  # then walks smoothly


# --- 7. acceleration -> thrust, limits -------------------------------------------------------
def test_hover_thrust_at_zero_error_and_tilt_compensation():
    p = replace(FAST, hover_thrust=0.42, use_hte=0.0)
    c = airborne(p)
    out = run(c, state(), ofb(pos=(0.0, 0.0, -10.0)), 3)
    assert out.thrust == pytest.approx(0.42, abs=2e-4)
    out = run(c, state(), ofb(acc=(3.0, 0.0, NAN), vel=(NAN, NAN, 0.0)), 3)
    assert out.thrust_ned[2] == pytest.approx(-0.42, abs=1e-3)  # vertical still carries the weight
    assert out.thrust > 0.42


def test_tilt_limit_air_and_landed():
    p = FAST
    c = airborne()
    out = run(c, state(), ofb(acc=(100.0, 0.0, 0.0)), 3)
    assert tilt_of(out.q_ned_frd) == pytest.approx(p.tilt_max_air_rad, abs=1e-6)


def test_never_downward_thrust():
    c = airborne()
    out = run(c, state(), ofb(acc=(0.0, 0.0, 50.0)), 3)
    assert out.thrust_ned[2] < 0.0 and out.thrust == pytest.approx(FAST.thr_min, abs=1e-6)


def test_estimator_reset_shifts_setpoints():
    c = airborne()
    hold = sticks(Mode.POSCTL)
    ref = run(c, state(pos=(0.0, 0.0, -10.0)), hold, 20)
    # the estimate jumps 3 m north and 1 m down with a reset: nothing should be flown
    out = c.update(state(pos=(3.0, 0.0, -9.0), xy_reset=1, z_reset=1), hold, DT)
    assert out.pos_sp_ned == pytest.approx([3.0, 0.0, -9.0], abs=1e-6)
    assert np.allclose(out.thrust_ned, ref.thrust_ned, atol=1e-3)
    # a jump without a reset counter change is flown (it is a real position error)
    out = c.update(state(pos=(6.0, 0.0, -9.0), xy_reset=1, z_reset=1), hold, DT)
    assert out.pos_sp_ned[0] == pytest.approx(3.0, abs=1e-6)


def test_estimator_reset_shifts_unchanged_offboard_position():
    c = airborne()
    sp = ofb(pos=(0.0, 0.0, -10.0))
    run(c, state(), sp, 10)
    out = c.update(state(pos=(2.0, 0.0, -10.0), xy_reset=1), sp, DT)
    assert out.pos_sp_ned[0] == pytest.approx(2.0)
    out = c.update(state(pos=(2.0, 0.0, -10.0), xy_reset=1), ofb(pos=(1.0, 0.0, -10.0)), DT)
    assert out.pos_sp_ned[0] == pytest.approx(1.0)  # a new setpoint is taken as given


def test_set_params_hover_change_without_bump():
    p = replace(FAST, use_hte=0.0)
    c = airborne(p)
    inp = ofb(pos=(0.5, 0.0, -10.2))
    st = state(vel=(0.1, 0.0, -0.05))
    run(c, st, inp, 30)
    before = c.update(st, inp, DT)
    c.set_params(replace(p, hover_thrust=0.6, z_vel_p_acc=6.0, xy_vel_p_acc=2.5))
    after = c.update(st, inp, DT)
    assert after.hover_thrust == 0.6
    assert after.thrust_ned[2] == pytest.approx(before.thrust_ned[2], abs=2e-3)


# --- 8. takeoff and land detector -----------------------------------------------------------
def test_takeoff_spoolup_idle_then_smooth_ramp():
    p = ControlParams()
    c = PositionController(p)
    ground = state(pos=(0.0, 0.0, 0.0))
    outs = [c.update(ground, ofb(pos=(3.0, 0.0, -5.0)), DT) for _ in range(int(p.spoolup_time_s / DT) - 2)]
    assert all(o.takeoff_state == "spoolup" for o in outs)
    assert max(o.thrust for o in outs) < 0.01  # idle while the motors spool up
    assert all(np.all(o.term_i == 0.0) for o in outs)  # no integration on the ground
    assert all(tilt_of(o.q_ned_frd) < 1e-9 for o in outs)
    ramp = [c.update(ground, ofb(pos=(3.0, 0.0, -5.0)), DT) for _ in range(int(p.tko_ramp_t_s / DT) + 5)]
    assert ramp[5].takeoff_state == "rampup" and ramp[-1].takeoff_state == "flight"
    thr = np.array([o.thrust for o in ramp])
    assert np.max(np.abs(np.diff(thr))) < 0.02  # thrust grows smoothly, no step
    assert thr[0] < 0.05 and thr[-1] > p.hover_thrust
    # the ramp, not just the acceleration limit, sets the pace: still below hover at 40 %
    assert thr[: int(0.4 * p.tko_ramp_t_s / DT)].max() < p.hover_thrust
    assert max(tilt_of(o.q_ned_frd) for o in ramp[:-10]) <= p.tilt_max_lnd_rad + 1e-9


def test_no_integration_on_ground_without_takeoff_request():
    c = PositionController(FAST)
    out = run(c, state(pos=(0.0, 0.0, 0.0)), ofb(vel=(1.0, 0.0, 0.0)), 300)  # no upward demand
    assert out.takeoff_state == "ready_for_takeoff" and np.all(out.term_i == 0.0)
    assert out.thrust < 0.01 and out.landed


def test_land_detector_window_and_averaged_velocity():
    from daemon.control.land_detector import LandDetectorState, land_detector_step
    p = ControlParams()
    args = dict(hover_thrust=0.5, thr_min=0.12, dt=0.01, z_vel_max=p.lnd_z_vel_max, xy_vel_max=p.lnd_xy_vel_max, trig_time_s=p.lnd_trig_time_s)
    s = LandDetectorState(landed=False)
    for _ in range(500):  # descending at 1 m/s with low thrust: not landed
        s = land_detector_step(s, True, 0.15, vel=(0.0, 0.0, 1.0), **args)
    assert not s.landed
    n = 0
    while not s.landed:  # touch down: still, low thrust
        s = land_detector_step(s, True, 0.15, vel=(0.0, 0.0, 0.0), **args)
        n += 1
        assert n < 1000
    # the averaged velocity has to settle too: longer than the trigger time alone
    assert n * 0.01 > p.lnd_trig_time_s * 1.5
    s = land_detector_step(s, True, 0.45, vel=(0.0, 0.0, 0.0), **args)
    assert not s.landed  # thrust up: leaves landed at once
    s2 = LandDetectorState(landed=False)
    for _ in range(1000):  # hovering still at hover thrust is not landed
        s2 = land_detector_step(s2, True, 0.5, vel=(0.0, 0.0, 0.0), **args)
    assert not s2.landed


# --- 10. hover-thrust estimator -------------------------------------------------------------
def test_hover_thrust_estimator_converges_and_gates():
    from daemon.control.hover_thrust_estimator import hte_init, hte_step
    p = ControlParams()
    rng = np.random.default_rng(3)
    s = hte_init(0.5, p.hte_ht_err_init)
    truth = 0.6
    for i in range(3000):
        thrust = truth + 0.05 * math.sin(i * 0.05)
        acc = 9.80665 * thrust / truth - 9.80665 + rng.normal(0, 0.5)
        s = hte_step(s, acc, thrust, 0.01, p.hte_ht_noise, p.hte_acc_gate)
    assert s.hover == pytest.approx(truth, rel=0.01) and s.valid
    s2 = hte_step(s, 40.0, truth, 0.01, p.hte_ht_noise, p.hte_acc_gate)  # a spike is gated out
    assert s2.hover == s.hover


def test_hover_thrust_estimate_reset_on_disarm():
    p = replace(FAST, hover_thrust=0.5, use_hte=1.0)
    c = airborne(p)
    for _ in range(600):  # the estimate says it accelerates upward at hover thrust: it is lighter
        c.update(state(acc=(0.0, 0.0, -2.0)), ofb(pos=(0.0, 0.0, -10.0)), DT)
    assert c._hte.hover < 0.48
    c.update(state(armed=False), ofb(pos=(0.0, 0.0, -10.0)), DT)
    assert c._hte.hover == pytest.approx(0.5)


# --- 11. validity and failsafe --------------------------------------------------------------
def test_invalid_offboard_input_gets_failsafe_setpoint():
    c = airborne()
    out = c.update(state(vel=(1.0, 0.0, 0.0)), ofb(pos=(1.0, NAN, -10.0)), DT)  # x without y
    assert not out.input_valid and out.failsafe_setpoint
    assert np.all(np.isfinite(out.q_ned_frd)) and math.isfinite(out.thrust)
    assert out.vel_sp_ned[0] < 1.0  # stopping: zero velocity, slew-limited
    out = run(c, state(vel=(1.0, 0.0, 0.0)), ofb(pos=(1.0, NAN, -10.0)), 200)
    assert out.vel_sp_ned == pytest.approx([0.0, 0.0, 0.0])


def test_failsafe_without_velocity_descends():
    c = airborne()
    out = run(c, state(vel=(NAN, NAN, 0.0)), ofb(vel=(1.0, 1.0, 0.0)), 200)
    assert out.failsafe_setpoint
    assert out.vel_sp_ned[2] == pytest.approx(FAST.land_speed)
    assert out.acc_sp_ned[:2] == pytest.approx([0.0, 0.0])
    out = run(c, state(vel=(NAN, NAN, NAN)), ofb(vel=(1.0, 1.0, 0.0)), 2)
    assert out.acc_sp_ned[2] == pytest.approx(0.3) and np.all(np.isfinite(out.q_ned_frd))


def test_missing_sticks_or_offboard_is_invalid_not_a_crash():
    c = airborne()
    for inp in (ControlInput(Mode.POSCTL), ControlInput(Mode.OFFBOARD), ControlInput(Mode.MANUAL)):
        out = c.update(state(), inp, DT)
        assert out.failsafe_setpoint and math.isfinite(out.thrust)


# --- 12. feed-forward -----------------------------------------------------------------------
def test_velocity_and_acceleration_feed_forward_plus_drag():
    c = airborne(replace(FAST, drag_lin_xy=0.5, drag_lin_z=0.2))
    st = state(vel=(2.0, 0.0, 0.0))
    out = run(c, st, ofb(vel=(2.0, 0.0, 0.0), acc=(0.3, 0.0, NAN)), 100)
    # no error left: the acceleration flown is the integral + feed-forward + drag * vel_sp
    assert out.term_p[0] == pytest.approx(0.0, abs=1e-9)
    assert out.acc_sp_ned[0] - out.term_i[0] - out.term_d[0] == pytest.approx(0.3 + 0.5 * 2.0, abs=1e-9)
    assert out.acc_sp_ned[2] - out.term_i[2] == pytest.approx(0.0, abs=1e-9)  # vz_sp = 0: no drag term
    c0 = airborne()
    out0 = run(c0, st, ofb(vel=(2.0, 0.0, 0.0), acc=(0.3, 0.0, NAN)), 100)
    assert out0.acc_sp_ned[0] - out0.term_i[0] - out0.term_d[0] == pytest.approx(0.3, abs=1e-9)


def test_offboard_idle():
    c = airborne()
    out = c.update(state(yaw=0.7), ofb(idle=True), DT)
    assert out.roll_rad == 0.0 and out.pitch_rad == 0.0 and out.thrust == 0.0
    assert out.yaw_rad == pytest.approx(0.7)


# --- the seed's "key logic": thrust per axis by mode -----------------------------------------
def test_horizontal_pid_off_outside_posctl():
    c = airborne()
    moving = state(vel=(5.0, 0.0, 0.0))
    out = run(c, moving, sticks(Mode.ALTCTL), 20)
    assert tilt_of(out.q_ned_frd) < 1e-6  # sticks centred = level, no braking
    out = run(c, moving, sticks(Mode.POSCTL), 20)
    assert out.pitch_rad > 0.05  # POSCTL brakes: nose up


# --- 9. thrust -> attitude ------------------------------------------------------------------
def test_attitude_from_thrust_vector_and_yaw():
    c = airborne()
    out = run(c, state(yaw=0.5), ofb(pos=(2.0, -1.0, -10.0), yaw=1.2), 100)
    bz = body_z(out.q_ned_frd)
    assert np.allclose(bz, -out.thrust_ned / np.linalg.norm(out.thrust_ned))
    assert out.thrust == pytest.approx(np.linalg.norm(out.thrust_ned))
    assert yaw_of(out.q_ned_frd) == pytest.approx(1.2, abs=0.02)
    assert np.linalg.norm(out.q_ned_frd) == pytest.approx(1.0)


# --- module loop: dt, determinism -----------------------------------------------------------
def test_dt_is_clamped():
    c = airborne()
    out = c.update(state(), ofb(vel=(5.0, 0.0, 0.0)), 1.0)
    assert out.vel_sp_ned[0] == pytest.approx(FAST.acc_hor_max * 0.040)
    c = airborne()
    out = c.update(state(), ofb(vel=(5.0, 0.0, 0.0)), math.nan)
    assert math.isfinite(out.thrust)


def test_deterministic():
    def seq():
        c = PositionController(ControlParams())
        outs = []
        rng = np.random.default_rng(7)
        for i in range(400):
            st = state(pos=tuple(rng.normal(0, 1, 3) + [0, 0, -5]), vel=tuple(rng.normal(0, 1, 3)), yaw=rng.normal())
            inp = ofb(pos=(1.0, 2.0, -5.0)) if i < 200 else sticks(Mode.POSCTL, pitch=0.4)
            outs.append(c.update(st, inp, 0.01))
        return outs
    a, b = seq(), seq()
    for x, y in zip(a, b):
        assert np.array_equal(x.q_ned_frd, y.q_ned_frd) and x.thrust == y.thrust


# --- 2. AUTO and OFFBOARD setpoint sources --------------------------------------------------
def test_auto_waypoints_advance_within_acceptance_radius_at_cruise_speed():
    from daemon.control.types import Waypoints
    c = airborne(replace(FAST, acc_hor_max=50.0))
    wps = Waypoints(((10.0, 0.0, -10.0, NAN), (10.0, 10.0, -10.0, 1.0)), cruise_speed_m_s=2.0, acceptance_radius_m=0.5)
    inp = ControlInput(Mode.AUTO, auto=wps)
    out = run(c, state(), inp, 20)
    assert out.pos_sp_ned == pytest.approx([10.0, 0.0, -10.0]) and not out.auto_done
    assert np.hypot(*out.vel_sp_ned[:2]) == pytest.approx(2.0)  # cruise speed, not MPC_XY_VEL_MAX
    out = c.update(state(pos=(9.7, 0.0, -10.0)), inp, DT)  # inside the radius: next point
    assert out.pos_sp_ned == pytest.approx([10.0, 10.0, -10.0]) and not out.auto_done
    assert out.yaw_rad == pytest.approx(1.0)
    out = c.update(state(pos=(10.0, 9.8, -10.0)), inp, DT)
    assert out.auto_done


def test_auto_takeoff_relative_to_start_and_land_done_when_landed():
    from daemon.control.types import Land, Takeoff
    c = airborne(st=state(pos=(1.0, 2.0, -3.0)))
    out = c.update(state(pos=(1.0, 2.0, -3.0)), ControlInput(Mode.AUTO, auto=Takeoff(4.0)), DT)
    assert out.pos_sp_ned == pytest.approx([1.0, 2.0, -7.0]) and not out.auto_done
    out = c.update(state(pos=(1.0, 2.0, -6.8)), ControlInput(Mode.AUTO, auto=Takeoff(4.0)), DT)
    assert out.auto_done
    out = run(c, state(pos=(1.0, 2.0, -6.8), vel=(0, 0, 0.7)), ControlInput(Mode.AUTO, auto=Land()), 300)
    assert out.vel_sp_ned[2] == pytest.approx(FAST.land_speed) and not out.auto_done
    assert out.pos_sp_ned[:2] == pytest.approx([1.0, 2.0])


def test_auto_follow_position_and_velocity_feed_forward():
    from daemon.control.types import Follow
    c = airborne(replace(FAST, acc_hor_max=50.0))
    f = Follow(np.array([5.0, 0.0, -10.0]), np.array([1.0, 0.5, 0.0]), np.array([-2.0, 0.0, -1.0]))
    out = run(c, state(pos=(3.0, 0.0, -11.0), vel=(1.0, 0.5, 0.0)), ControlInput(Mode.AUTO, auto=f), 30)
    assert out.pos_sp_ned == pytest.approx([3.0, 0.0, -11.0])
    assert out.vel_sp_ned == pytest.approx([1.0, 0.5, 0.0])  # on target: only the target's velocity
    assert not out.auto_done


def test_auto_follow_acceleration_fed_forward():
    """The target's acceleration goes into the acceleration setpoint (no acceleration: as before)."""
    from daemon.control.types import Follow
    c = airborne(replace(FAST, acc_hor_max=50.0, drag_lin_xy=0.0))
    on_target = state(pos=(5.0, 0.0, -10.0), vel=(1.0, 0.0, 0.0))
    f0 = Follow(np.array([5.0, 0.0, -10.0]), np.array([1.0, 0.0, 0.0]))
    f1 = replace(f0, target_acc_ned=np.array([0.0, 1.5, 0.0]))
    a0 = run(c, on_target, ControlInput(Mode.AUTO, auto=f0), 30).acc_sp_ned
    a1 = run(c, on_target, ControlInput(Mode.AUTO, auto=f1), 30).acc_sp_ned
    assert a1[1] - a0[1] == pytest.approx(1.5, abs=0.05)
    assert a1[0] == pytest.approx(a0[0], abs=0.05)


def test_offboard_yaw_and_yaw_rate():
    c = airborne()
    out = c.update(state(), ofb(pos=(0.0, 0.0, -10.0), yaw=2.0), DT)
    assert out.yaw_rad == pytest.approx(2.0)
    out = c.update(state(yaw=2.0), ofb(pos=(0.0, 0.0, -10.0)), DT)  # NaN: hold the last heading
    assert out.yaw_rad == pytest.approx(2.0)
    out = c.update(state(yaw=2.0), ofb(pos=(0.0, 0.0, -10.0), yaw_rate=0.5), DT)
    assert out.yaw_rad == pytest.approx(2.0 + 0.5 * DT) and out.yaw_rate_sp_rad_s == 0.5


def test_posctl_landed_idles_until_throttle_up():
    """Seed: "manual and landed: stop" -> today's takeoff state: idle until a climb request."""
    c = PositionController(FAST)
    ground = state(pos=(0.0, 0.0, 0.0))
    out = run(c, ground, sticks(Mode.POSCTL, pitch=0.5), 200)
    assert out.landed and out.takeoff_state == "ready_for_takeoff"
    assert out.thrust < 0.01 and tilt_of(out.q_ned_frd) < 1e-9
    out = c.update(ground, sticks(Mode.POSCTL, throttle=1.0), DT)
    assert out.takeoff_state == "flight" and out.thrust > 0.01


def test_yaw_follows_the_vehicle_while_on_the_ground():
    """Seed: "do not move yaw while sitting on the ground" -- the setpoint is the heading."""
    c = PositionController(FAST)
    out = run(c, state(pos=(0.0, 0.0, 0.0), yaw=0.2), sticks(Mode.POSCTL, yaw=1.0), 50)
    assert out.landed and out.yaw_rad == pytest.approx(0.2)
    out = c.update(state(pos=(0.0, 0.0, 0.0), yaw=0.9), sticks(Mode.POSCTL), DT)
    assert out.yaw_rad == pytest.approx(0.9)  # turned by hand: no yaw command on takeoff


def test_restart_in_air_keeps_flying():
    """Engaging (or restarting) the law on a flying vehicle: no spool-up, no drop, no jerk."""
    moving = state(pos=(0.0, 0.0, -10.0), vel=(3.0, 0.0, 0.0))
    c = PositionController(replace(FAST, spoolup_time_s=1.0, tko_ramp_t_s=3.0))
    c.restart_in_air()
    out = c.update(moving, ofb(pos=(0.0, 0.0, -10.0)), DT)
    assert out.takeoff_state == "flight" and not out.landed
    assert out.thrust > 0.8 * FAST.hover_thrust  # flying thrust, not idle
    assert out.vel_sp_ned[0] == pytest.approx(3.0 - FAST.acc_hor_max * DT)  # continues from 3 m/s
    c2 = PositionController(replace(FAST, spoolup_time_s=1.0, tko_ramp_t_s=3.0))
    assert c2.update(moving, ofb(pos=(0.0, 0.0, -10.0)), DT).thrust < 0.01  # without: an arming edge
