"""The pure vehicle's physics, faults and PX4-flown modes (ground truth judges)."""

from __future__ import annotations

import math

import pytest

import simphys_flight as F
from daemon.sim.estimator import EstimatorConfig
from daemon.sim.models import MODELS
from daemon.sim.onboard import quat_from_euler
from daemon.sim.physics import Wind
from daemon.sim.quad import SimQuad

NAN = float("nan")


def _tilt_deg(q) -> float:
    w, x, y, z = q
    return math.degrees(math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y)))))


# ------------------------------------------------------------------------------ ground

@pytest.mark.parametrize("armed", [False, True])
def test_sitting_on_the_ground_is_stable_for_10s(armed):
    q = SimQuad("sihsim_quadx", seed=1)
    if armed:
        q.set_armed(True)
        q.fly_hold()  # PX4 in Hold on the ground: not taken off, idle
    for _ in range(int(10.0 / q.dt_s)):
        q.step()
        tr = q.truth
        assert tr.pos_ned == (0.0, 0.0, 0.0) and tr.vel_ned == (0.0, 0.0, 0.0)
        assert tr.on_ground and not tr.crashed
    assert _tilt_deg(q.truth.q_ned_frd) < 1e-6
    assert q.landed
    assert max(q.truth.motors) < 0.05


def test_a_landing_in_wind_ends_level_on_its_feet():
    """SIH's ground handles forces only, so a vehicle that touched down tilted stayed tilted
    (PX4 SITL rested at up to 6 deg); ours stands level and still."""
    q = F.airborne(seed=2)
    q.set_wind(3.0, 0.0)
    q.fly_land()
    F.run_until(q, lambda v: v.landed, 30.0)
    q.set_armed(False)
    q.run(1.0)
    tr = q.truth
    assert not tr.crashed and tr.on_ground
    assert _tilt_deg(tr.q_ned_frd) < 1e-6 and tr.omega_frd == (0.0, 0.0, 0.0)
    q.run(5.0)  # the wind keeps blowing; it does not slide
    assert q.truth.pos_ned == tr.pos_ned


def test_dropped_from_5m_is_a_crash_and_does_not_fall_through_the_floor():
    q = F.airborne(seed=2)
    q.set_armed(False)  # motors off in the air
    F.run_until(q, lambda v: v.truth.on_ground, 5.0)
    q.run(1.0)
    tr = q.truth
    assert tr.crashed and "impact" in tr.crash_reason
    assert tr.pos_ned[2] == 0.0 and tr.vel_ned == (0.0, 0.0, 0.0)


def test_tilting_past_90_deg_is_a_crash():
    q = F.airborne(seed=3)
    q.fly_attitude(quat_from_euler(math.radians(135.0), 0.0, q.estimate.yaw_rad), 0.5)
    F.run_until(q, lambda v: v.truth.crashed, 2.0)
    assert "tilt" in q.truth.crash_reason


def test_emergency_descend_lands_level_without_crashing():
    """PX4's offboard-loss descend: level, MPC_LAND_SPEED (0.7) down in its estimate (PX4
    SITL: mean 0.62 m/s true), no horizontal hold; then land detection."""
    q = F.airborne(seed=4)
    q.set_wind(1.0, 0.0)  # no horizontal hold: the wind carries it
    n0 = q.truth.pos_ned[0]
    q.fly_descend()
    q.run(2.0)
    d0 = q.truth.pos_ned[2]
    q.run(3.0)
    rate = (q.truth.pos_ned[2] - d0) / 3.0
    assert 0.55 <= rate <= 0.8, rate
    assert _tilt_deg(q.truth.q_ned_frd) < 3.0
    F.run_until(q, lambda v: v.landed, 15.0)
    assert not q.truth.crashed and q.truth.on_ground
    assert q.truth.pos_ned[0] - n0 > 1.0  # drifted with the wind


# ------------------------------------------------------------------------------ determinism

def _flight(seed: int) -> tuple:
    q = SimQuad("sihsim_quadx", seed=seed, wind=Wind((1.0, -0.5, 0.0), gust_m_s=1.0), estimator=EstimatorConfig(instant=True))
    q.set_armed(True)
    q.fly_takeoff(3.0)
    q.run(8.0)
    q.fly_attitude(quat_from_euler(0.1, -0.05, 0.3), 0.52)
    q.run(1.0)
    q.fly_hold()
    q.run(2.0)
    return q.truth, q.estimate


def test_same_seed_same_flight_bit_for_bit():
    assert _flight(7) == _flight(7)


def test_different_seed_different_noise_and_gusts():
    a, b = _flight(7), _flight(8)
    assert a[0].pos_ned != b[0].pos_ned
    assert a[1].pos_ned != b[1].pos_ned


# ------------------------------------------------------------------------------ faults

def test_dead_motor_brings_the_vehicle_down():
    q = F.airborne(seed=5)
    d0 = q.truth.pos_ned[2]
    q.fail_motor(0)
    q.run(3.0)
    tr = q.truth
    # A quad X cannot balance yaw on three rotors: it spins up and sinks (or tumbles).
    assert tr.crashed or tr.pos_ned[2] - d0 > 1.0
    assert tr.crashed or abs(tr.omega_frd[2]) > 2.0


def test_weak_motor_is_compensated_by_the_controller():
    q = F.airborne(seed=5)
    p0 = q.truth.pos_ned
    q.fail_motor(2, efficiency=0.8)
    q.run(6.0)
    tr = q.truth
    assert math.dist(tr.pos_ned, p0) < 1.0 and not tr.crashed
    others = [m for i, m in enumerate(tr.motors) if i != 2]
    assert tr.motors[2] > max(others)  # it works harder to give the same thrust


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_wind_pushes_an_attitude_hover_downwind(axis):
    q = F.airborne(seed=6)
    p0 = q.truth.pos_ned
    w = [0.0, 0.0, 0.0]
    w[axis] = 4.0 if axis < 2 else 1.0  # air moving north / east / down
    q.set_wind(*w)
    q.fly_attitude(F.level(q), q.model.hover_command)
    q.run(3.0)
    moved = [q.truth.pos_ned[i] - p0[i] for i in range(3)]
    # Drag 1 N/(m/s) on 1 kg: the vehicle reaches the wind speed within ~1 s.
    assert moved[axis] > 0.6 * w[axis] * 3.0, moved
    assert all(abs(moved[i]) < 1.0 for i in range(3) if i != axis), moved


def test_hold_leans_into_the_wind():

    q2 = F.airborne(seed=6)
    p0 = q2.truth.pos_ned
    q2.set_wind(0.0, 4.0)
    q2.run(10.0)  # Hold: the integrator takes the wind
    assert math.dist(q2.truth.pos_ned, p0) < 1.0
    roll = math.degrees(math.atan2(2 * (q2.truth.q_ned_frd[0] * q2.truth.q_ned_frd[1] + q2.truth.q_ned_frd[2] * q2.truth.q_ned_frd[3]),
                                   1 - 2 * (q2.truth.q_ned_frd[1] ** 2 + q2.truth.q_ned_frd[2] ** 2)))
    assert roll < -15.0  # leaning west (left) into the east-going air: atan(4 / 9.8) = 22 deg


def test_gusts_move_a_holding_vehicle_more_than_calm_air():
    calm = F.airborne(seed=8)
    gusty = F.airborne(seed=8, wind=Wind((0.0, 0.0, 0.0), gust_m_s=2.0, gust_tau_s=1.0))
    worst = {}
    for name, q in (("calm", calm), ("gusty", gusty)):
        p0 = q.truth.pos_ned
        w = 0.0
        for _ in range(int(10.0 / q.dt_s)):
            q.step()
            w = max(w, math.dist(q.truth.pos_ned, p0))
        worst[name] = w
    assert worst["gusty"] > 2.0 * worst["calm"] and worst["gusty"] > 0.2, worst


def test_battery_sag_lowers_thrust_and_hover_needs_more_command():
    q = F.airborne(seed=9)
    q.run(3.0)
    thr_full = q.thrust_sp
    n_full = q.truth.thrust_n
    assert q.truth.battery_remaining < 1.0  # it drains while flying
    v_full = q.truth.battery_voltage_v
    q.kill_battery(0.0)
    q.run(0.2)
    # Same command, less force (motor lag 0.05 s: settled), before the controller reacts much.
    q.run(8.0)
    tr = q.truth
    sag = MODELS["sihsim_quadx"].battery_sag_at_empty
    assert q.thrust_sp == pytest.approx(thr_full / (1.0 - sag), rel=0.05)
    assert tr.thrust_n == pytest.approx(n_full, rel=0.03)  # it still hovers: the controller pays
    assert tr.battery_voltage_v < v_full - 2.0


def test_battery_drains_with_time_in_the_air():
    q = F.airborne(seed=9)
    b0 = q.truth.battery_remaining
    q.run(30.0)
    drained = b0 - q.truth.battery_remaining
    endurance = MODELS["sihsim_quadx"].battery_hover_endurance_s
    assert drained == pytest.approx(30.0 / endurance, rel=0.15)


# ------------------------------------------------------------------------------ modes PX4 flies

def test_hold_really_holds_with_the_default_estimate():
    q = F.airborne(seed=10, estimator=EstimatorConfig())
    p0 = q.truth.pos_ned
    worst = 0.0
    for _ in range(int(10.0 / q.dt_s)):
        q.step()
        worst = max(worst, math.dist(q.truth.pos_ned, p0))
    assert worst < 0.3, worst


def test_offboard_position_goto_arrives():
    q = F.airborne(seed=11)
    q.fly_position((10.0, -4.0, -6.0), None, None, math.radians(90.0))
    q.run(15.0)
    tr = q.truth
    assert math.dist(tr.pos_ned, (10.0, -4.0, -6.0)) < 0.15
    assert abs(math.degrees(tr.yaw_rad) - 90.0) < 2.0


def test_offboard_velocity_with_nan_position_tracks_velocity():
    q = F.airborne(seed=11)
    for _ in range(int(12.0 / q.dt_s)):
        q.fly_position((NAN, NAN, NAN), (0.0, 1.5, -0.5), None, NAN)
        q.step()
    v = q.truth.vel_ned
    assert abs(v[1] - 1.5) < 0.15 and abs(v[2] + 0.5) < 0.1 and abs(v[0]) < 0.15


def test_rtl_climbs_returns_and_lands_at_home():
    q = F.airborne(seed=12)
    home = q.home_ned
    q.fly_position((15.0, 5.0, -4.0), None, None, NAN)
    q.run(10.0)
    q.fly_rtl(home, 8.0)
    max_alt = 0.0
    for _ in range(int(45.0 / q.dt_s)):
        q.step()
        max_alt = max(max_alt, -q.truth.pos_ned[2])
        if q.landed:
            break
    assert q.landed and q.auto_done and not q.truth.crashed
    assert max_alt > 7.5
    assert math.hypot(q.truth.pos_ned[0] - home[0], q.truth.pos_ned[1] - home[1]) < 0.5


def test_posctl_sticks_fly_and_centred_sticks_hold():
    q = F.airborne(seed=13)
    q.fly_sticks((0.0, 0.0, 0.0, 0.5))
    p0 = q.truth.pos_ned
    q.run(3.0)
    assert math.dist(q.truth.pos_ned, p0) < 0.3
    q.fly_sticks((0.0, 0.5, 0.0, 0.5))  # half forward, heading north
    q.run(4.0)
    v = q.truth.vel_ned
    assert v[0] > 3.0 and abs(v[1]) < 0.5
    q.fly_sticks((0.0, 0.0, 0.0, 0.8))  # release pitch, climb
    q.run(4.0)
    assert q.truth.vel_ned[2] < -1.0 and math.hypot(*q.truth.vel_ned[:2]) < 0.3
    q.fly_sticks((0.0, 0.0, 0.0, 0.5))
    q.run(4.0)
    assert max(abs(x) for x in q.truth.vel_ned) < 0.2


@pytest.mark.parametrize("mode", ["hold", "land"])
def test_estimator_reset_is_absorbed_but_an_uncounted_jump_is_flown(mode):
    q = F.airborne(seed=14)
    if mode == "land":
        q.fly_land()
        q.run(1.0)
    p0 = q.truth.pos_ned
    q.jump_estimate(2.0, -1.0, 1.5, count_reset=True)
    worst = 0.0
    for _ in range(int(3.0 / q.dt_s)):
        q.step()
        tp = q.truth.pos_ned
        worst = max(worst, math.hypot(tp[0] - p0[0], tp[1] - p0[1]) if mode == "land" else math.dist(tp, p0))
    assert worst < 0.3, worst  # setpoints shifted with the reset: no visible move
    if mode == "land":
        return

    q.jump_estimate(2.0, 0.0, 0.0, count_reset=False)
    q.run(8.0)
    assert q.truth.pos_ned[0] - p0[0] < -1.7  # believes it is 2 m north: flies 2 m south


def test_x500_hovers_near_0p65_and_holds():
    assert 0.6 <= MODELS["x500"].hover_command <= 0.7
    q = F.airborne("x500", seed=15, estimator=EstimatorConfig())
    p0 = q.truth.pos_ned
    worst = 0.0
    for _ in range(int(8.0 / q.dt_s)):
        q.step()
        worst = max(worst, math.dist(q.truth.pos_ned, p0))
    assert worst < 0.3, worst
    assert 0.6 <= q.thrust_sp <= 0.7
    assert 0.6 <= q.hover_thrust <= 0.7  # PX4's hover-thrust estimator found it from 0.6


# ------------------------------------------------------------------------------ bad input

@pytest.mark.parametrize(
    "call, match",
    [
        (lambda q: q.fly_attitude((1.0, 0.0, 0.0, 0.0), 1.5), "thrust"),
        (lambda q: q.fly_attitude((NAN, 0.0, 0.0, 0.0), 0.5), "q_ned_frd"),
        (lambda q: q.fly_attitude((2.0, 0.0, 0.0, 0.0), 0.5), "unit"),
        (lambda q: q.fly_attitude(None, 0.5), "body_rates"),
        (lambda q: q.fly_position((math.inf, 0.0, 0.0)), "pos_ned"),
        (lambda q: q.fly_position((0.0, 0.0)), "pos_ned"),
        (lambda q: q.fly_takeoff(-1.0), "takeoff"),
        (lambda q: q.fly_sticks((0.0, 2.0, 0.0, 0.5)), "pitch"),
        (lambda q: q.fail_motor(4), "motor"),
        (lambda q: q.set_param("NOT_A_PARAM", 1.0), "NOT_A_PARAM"),
        (lambda q: q.set_param("MPC_XY_P", NAN), "MPC_XY_P"),
        (lambda q: q.kill_battery(2.0), "battery"),
        (lambda q: q.jump_estimate(NAN, 0.0, 0.0), "dn"),
        (lambda q: q.set_wind(0.0, 0.0, 0.0, -1.0), "gust"),
    ],
)
def test_bad_input_is_refused_by_name_and_changes_nothing(call, match):
    q = F.airborne(seed=16, settle_s=0.5)
    before = (q.mode, q.q_sp, q.thrust_sp, dict(q.params), tuple(q.phys.motor_eff), q.phys.body.battery, q.phys.wind)
    with pytest.raises(ValueError, match=match):
        call(q)
    assert before == (q.mode, q.q_sp, q.thrust_sp, dict(q.params), tuple(q.phys.motor_eff), q.phys.body.battery, q.phys.wind)


def test_unknown_model_is_refused_with_the_known_names():
    with pytest.raises(ValueError, match="sihsim_quadx"):
        SimQuad("nope")


def test_rate_offboard_tracks_body_rates():
    q = F.airborne(seed=18)
    q.fly_attitude(None, q.hover_thrust, (0.0, 0.0, 1.0))  # yaw at 1 rad/s
    q.run(2.0)
    assert q.truth.omega_frd[2] == pytest.approx(1.0, abs=0.1)
    assert abs(q.truth.omega_frd[0]) < 0.1 and abs(q.truth.omega_frd[1]) < 0.1


def test_posctl_yaw_stick_turns_at_a_rate():
    q = F.airborne(seed=19)
    q.fly_sticks((0.0, 0.0, 0.5, 0.5))
    q.run(1.5)
    # MPC_MAN_Y_MAX 150 deg/s on the stick beyond the MPC_HOLD_DZ deadzone: ~67 deg/s.
    assert 40.0 < math.degrees(q.truth.omega_frd[2]) < 100.0


def test_accelerometer_reads_gravity_at_rest_and_in_hover():
    q = SimQuad("sihsim_quadx", seed=1)
    q.run(0.1)
    assert q.truth.accel_frd == pytest.approx((0.0, 0.0, -9.808))
    h = F.airborne(seed=1)
    assert h.truth.accel_frd[2] == pytest.approx(-9.808, abs=0.3)
