"""PX4-shaped onboard pieces on their own: mixer, attitude law, thrust-vector to attitude."""

from __future__ import annotations

import math

import pytest

from daemon.sim.models import MODELS
from daemon.sim.onboard import (
    Mixer,
    PositionControl,
    attitude_rate_sp,
    bodyz_to_attitude,
    dcm_z,
    euler_from_quat,
    quat_from_euler,
    yaw_from_quat,
)

NAN = float("nan")
GAINS = (6.5, 6.5, 2.8)
RMAX = (math.radians(220), math.radians(220), math.radians(200))


def test_mixer_matches_px4s_quad_x_allocation():
    """PX4's normalised quad-X mix: roll/pitch +-0.707, yaw +-1, thrust 1 (rotor order SIH's)."""
    m = Mixer(MODELS["sihsim_quadx"])
    assert m.roll == pytest.approx((-0.7071, 0.7071, 0.7071, -0.7071), abs=1e-4)
    assert m.pitch == pytest.approx((0.7071, -0.7071, 0.7071, -0.7071), abs=1e-4)
    assert m.yaw == pytest.approx((1.0, 1.0, -1.0, -1.0), abs=1e-6)
    assert m.thrust == pytest.approx((1.0, 1.0, 1.0, 1.0), abs=1e-6)
    out, _, _ = m.mix(0.0, 0.0, 0.0, 0.49)
    assert out == pytest.approx([0.49] * 4)


def test_mixer_keeps_roll_and_lowers_thrust_at_the_top():
    m = Mixer(MODELS["sihsim_quadx"])
    out, _, _ = m.mix(0.2, 0.0, 0.0, 0.95)
    assert max(out) <= 1.0 + 1e-9
    # The roll differential survives in full; the thrust gave way (airmode off).
    assert out[1] - out[0] == pytest.approx(2 * 0.7071 * 0.2, abs=1e-3)
    assert sum(out) / 4 < 0.95


def test_mixer_gives_yaw_what_is_left():
    m = Mixer(MODELS["sihsim_quadx"])
    out, sat_pos, _ = m.mix(0.3, 0.0, 0.8, 0.5)
    assert all(0.0 <= v <= 1.0 for v in out)
    # Roll kept: motors 1 and 2 (+roll) above 0 and 3 (-roll) by the full roll share...
    roll_part = ((out[1] + out[2]) - (out[0] + out[3])) / 4
    assert roll_part == pytest.approx(0.7071 * 0.3, abs=2e-3)
    # ...while yaw was cut below the 0.8 asked and flagged saturated.
    yaw_part = ((out[0] + out[1]) - (out[2] + out[3])) / 4
    assert 0.0 < yaw_part < 0.8
    assert sat_pos[2]


def test_attitude_law_roll_error_gives_p_times_error():
    q = (1.0, 0.0, 0.0, 0.0)
    qd = quat_from_euler(math.radians(10), 0.0, 0.0)
    r = attitude_rate_sp(q, qd, NAN, GAINS, 0.4, RMAX)
    assert r[0] == pytest.approx(6.5 * 2 * math.sin(math.radians(5)), rel=1e-6)
    assert abs(r[1]) < 1e-9 and abs(r[2]) < 1e-9
    assert attitude_rate_sp(q, q, NAN, GAINS, 0.4, RMAX) == pytest.approx((0.0, 0.0, 0.0))


def test_attitude_law_yaw_weight_and_rate_limit():
    q = (1.0, 0.0, 0.0, 0.0)
    qd = quat_from_euler(0.0, 0.0, math.radians(45))
    r = attitude_rate_sp(q, qd, NAN, GAINS, 0.4, RMAX)
    # Yaw error is weighted by MC_YAW_WEIGHT first, the gain divided by it: 2 sin(0.4*22.5 deg) * 7.
    assert r[2] == pytest.approx(2 * math.sin(math.radians(0.4 * 22.5)) * 2.8 / 0.4, rel=1e-6)
    big = attitude_rate_sp(q, quat_from_euler(math.radians(170), 0.0, 0.0), NAN, GAINS, 0.4, RMAX)
    assert big[0] == pytest.approx(RMAX[0])


def test_attitude_law_prioritises_roll_pitch_over_yaw():
    """With a large yaw error too, the tilt error is corrected at full gain (reduced attitude)."""
    q = (1.0, 0.0, 0.0, 0.0)
    tilt_only = attitude_rate_sp(q, quat_from_euler(math.radians(10), 0.0, 0.0), NAN, GAINS, 0.4, RMAX)
    both = attitude_rate_sp(q, quat_from_euler(math.radians(10), 0.0, math.radians(90)), NAN, GAINS, 0.4, RMAX)
    assert math.hypot(both[0], both[1]) == pytest.approx(abs(tilt_only[0]), rel=0.05)


@pytest.mark.parametrize("bz, yaw", [((0.0, 0.0, 1.0), 0.3), ((0.3, -0.2, 0.93), -2.0), ((-0.5, 0.5, 0.707), 1.0)])
def test_bodyz_to_attitude_points_body_z_and_keeps_heading(bz, yaw):
    n = math.sqrt(sum(x * x for x in bz))
    u = tuple(x / n for x in bz)
    q = bodyz_to_attitude(u, yaw)
    assert dcm_z(q) == pytest.approx(u, abs=1e-9)
    if u[2] > 0.99:
        assert yaw_from_quat(q) == pytest.approx(yaw, abs=1e-9)


def test_position_control_limits_tilt_and_ignores_nan_axes():
    params = dict(MODELS["sihsim_quadx"].px4_params)
    pc = PositionControl(params)
    thr, vsp, acc = pc.update((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (100.0, 0.0, 0.0), (NAN, NAN, NAN),
                              (NAN, NAN, NAN), 0.5, 0.12, 3.0, 1.5, 0.02)
    tilt = math.degrees(math.atan2(math.hypot(thr[0], thr[1]), -thr[2]))
    assert tilt == pytest.approx(45.0, abs=0.01)  # MPC_TILTMAX_AIR
    assert vsp[0] == pytest.approx(12.0)  # MPC_XY_VEL_MAX
    pc.reset()
    thr, vsp, acc = pc.update((0.0, 0.0, 0.0), (1.0, 2.0, 0.0), (0.0, 0.0, 0.0), (NAN, NAN, 0.0), (NAN, NAN, NAN),
                              (0.0, 0.0, NAN), 0.5, 0.12, 3.0, 1.5, 0.02)
    # Horizontal: acceleration 0 only, no position/velocity control: level, at hover thrust.
    assert thr[0] == pytest.approx(0.0) and thr[1] == pytest.approx(0.0) and thr[2] == pytest.approx(-0.5)
    assert all(math.isfinite(x) for x in thr)


def test_onboard_defaults_are_px4s_own():
    """Every PX4 parameter the onboard controllers read has the value PX4 SITL reported
    (params.csv, read with MAVSDK after a clean boot), so the sim flies PX4's tuning."""
    import csv

    from daemon.sim.models import PX4_DEFAULTS
    from simphys_px4 import DATA_DIR

    with open(DATA_DIR / "params.csv", newline="") as f:
        px4 = {r["name"]: float(r["value"]) for r in csv.DictReader(f)}
    missing = [k for k in PX4_DEFAULTS if k not in px4]
    assert not missing
    wrong = {k: (v, px4[k]) for k, v in PX4_DEFAULTS.items() if abs(px4[k] - v) > 1e-6 * max(1.0, abs(v))}
    assert not wrong
    sih = MODELS["sihsim_quadx"]
    for name, value in (("SIH_MASS", sih.mass_kg), ("SIH_IXX", sih.ixx), ("SIH_IYY", sih.iyy), ("SIH_IZZ", sih.izz),
                        ("SIH_T_MAX", sih.thrust_max_n), ("SIH_Q_MAX", sih.torque_max_nm), ("SIH_T_TAU", sih.motor_tau_s),
                        ("SIH_KDV", sih.drag_linear_n_per_m_s), ("SIH_KDW", sih.ang_damping_nm_per_rad_s),
                        ("SIH_L_ROLL", abs(sih.rotors[0].y_m)), ("SIH_L_PITCH", abs(sih.rotors[0].x_m))):
        assert px4[name] == pytest.approx(value), name
    for i, r in enumerate(sih.rotors):
        assert (px4[f"CA_ROTOR{i}_PX"], px4[f"CA_ROTOR{i}_PY"], px4[f"CA_ROTOR{i}_KM"]) == pytest.approx((r.ca_px, r.ca_py, r.ca_km))
