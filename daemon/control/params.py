"""Gains and limits of the control law, keyed by PX4 parameter name.

``ControlParams`` is what the law consumes: SI units (m, s, rad), frozen. Every field carries
its PX4 name, the unit a PX4 user writes it in, the factor to SI and its valid range, so that
``daemon.config`` can parse YAML profiles written with PX4 names (``MPC_XY_P: 0.95``) and
reject bad values with a message naming the key. Defaults are PX4's (v1.16).

Parameters that PX4 does not have are prefixed ``OFB_`` (offboardd's own).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any

_DEG = math.pi / 180.0


def _p(px4: str, default: float, unit: str, lo: float, hi: float, to_si: float = 1.0, doc: str = "") -> Any:
    """A parameter: default and range are in the PX4 unit; the field holds SI (value * to_si)."""
    return field(
        default=default * to_si,
        metadata={"px4": px4, "unit": unit, "min": lo, "max": hi, "to_si": to_si, "doc": doc},
    )


@dataclass(frozen=True)
class ControlParams:
    # Position P loop
    xy_p: float = _p("MPC_XY_P", 0.95, "1/s", 0.0, 10.0, doc="horizontal position gain")
    z_p: float = _p("MPC_Z_P", 1.0, "1/s", 0.0, 10.0, doc="vertical position gain")
    # Velocity PID, output acceleration (today's PX4)
    xy_vel_p_acc: float = _p("MPC_XY_VEL_P_ACC", 1.8, "1/s", 0.0, 20.0)
    xy_vel_i_acc: float = _p("MPC_XY_VEL_I_ACC", 0.4, "1/s^2", 0.0, 20.0)
    xy_vel_d_acc: float = _p("MPC_XY_VEL_D_ACC", 0.2, "1", 0.0, 5.0)
    z_vel_p_acc: float = _p("MPC_Z_VEL_P_ACC", 4.0, "1/s", 0.0, 30.0)
    z_vel_i_acc: float = _p("MPC_Z_VEL_I_ACC", 2.0, "1/s^2", 0.0, 30.0)
    z_vel_d_acc: float = _p("MPC_Z_VEL_D_ACC", 0.0, "1", 0.0, 5.0)
    vel_deriv_lp_hz: float = _p("MPC_VELD_LP", 5.0, "Hz", 0.0, 100.0, doc="velocity derivative low-pass cutoff; 0 = off")
    # Thrust
    hover_thrust: float = _p("MPC_THR_HOVER", 0.5, "1", 0.05, 0.95)
    thr_min: float = _p("MPC_THR_MIN", 0.12, "1", 0.0, 0.9)
    thr_max: float = _p("MPC_THR_MAX", 1.0, "1", 0.1, 1.0)
    thr_xy_marg: float = _p("MPC_THR_XY_MARG", 0.3, "1", 0.0, 0.5)
    tilt_max_air_rad: float = _p("MPC_TILTMAX_AIR", 45.0, "deg", 1.0, 89.0, _DEG)
    tilt_max_lnd_rad: float = _p("MPC_TILTMAX_LND", 12.0, "deg", 1.0, 89.0, _DEG)
    # Velocity and acceleration limits
    xy_vel_max: float = _p("MPC_XY_VEL_MAX", 12.0, "m/s", 0.0, 30.0)
    z_vel_max_up: float = _p("MPC_Z_VEL_MAX_UP", 3.0, "m/s", 0.0, 10.0)
    z_vel_max_dn: float = _p("MPC_Z_VEL_MAX_DN", 1.5, "m/s", 0.0, 10.0)
    acc_hor_max: float = _p("MPC_ACC_HOR_MAX", 5.0, "m/s^2", 0.1, 20.0)
    acc_up_max: float = _p("MPC_ACC_UP_MAX", 4.0, "m/s^2", 0.1, 20.0)
    acc_down_max: float = _p("MPC_ACC_DOWN_MAX", 3.0, "m/s^2", 0.1, 20.0)
    jerk_max: float = _p("MPC_JERK_MAX", 8.0, "m/s^3", 0.5, 500.0)
    acc_hor: float = _p("MPC_ACC_HOR", 3.0, "m/s^2", 0.1, 20.0, doc="auto-mode horizontal acceleration (OFB_SHAPE_AUTO's generator)")
    jerk_auto: float = _p("MPC_JERK_AUTO", 4.0, "m/s^3", 0.5, 500.0, doc="auto-mode jerk limit (OFB_SHAPE_AUTO's generator)")
    xy_cruise: float = _p("MPC_XY_CRUISE", 5.0, "m/s", 0.1, 30.0, doc="auto-mode cruise speed")
    # Manual (stick) modes
    man_deadzone: float = _p("MAN_DEADZONE", 0.1, "1", 0.0, 0.9)
    xy_man_expo: float = _p("MPC_XY_MAN_EXPO", 0.6, "1", 0.0, 1.0)
    z_man_expo: float = _p("MPC_Z_MAN_EXPO", 0.6, "1", 0.0, 1.0)
    vel_manual: float = _p("MPC_VEL_MANUAL", 10.0, "m/s", 0.1, 30.0, doc="max horizontal speed from the sticks")
    man_tilt_max_rad: float = _p("MPC_MAN_TILT_MAX", 35.0, "deg", 1.0, 89.0, _DEG)
    man_yaw_max_rad_s: float = _p("MPC_MAN_Y_MAX", 150.0, "deg/s", 0.0, 400.0, _DEG)
    hold_max_xy: float = _p("MPC_HOLD_MAX_XY", 0.8, "m/s", 0.0, 3.0)
    hold_max_z: float = _p("MPC_HOLD_MAX_Z", 0.6, "m/s", 0.0, 3.0)
    # Takeoff and landing
    spoolup_time_s: float = _p("COM_SPOOLUP_TIME", 1.0, "s", 0.0, 30.0)
    tko_ramp_t_s: float = _p("MPC_TKO_RAMP_T", 3.0, "s", 0.0, 10.0)
    tko_speed: float = _p("MPC_TKO_SPEED", 1.5, "m/s", 0.1, 5.0)
    land_speed: float = _p("MPC_LAND_SPEED", 0.7, "m/s", 0.1, 3.0)
    takeoff_alt_m: float = _p("MIS_TAKEOFF_ALT", 2.5, "m", 0.5, 100.0)
    acceptance_radius_m: float = _p("NAV_ACC_RAD", 0.5, "m", 0.05, 20.0, doc="waypoint reached radius (PX4's default is 2 m; we fly tighter)")
    lnd_z_vel_max: float = _p("LNDMC_Z_VEL_MAX", 0.25, "m/s", 0.05, 2.0)
    lnd_xy_vel_max: float = _p("LNDMC_XY_VEL_MAX", 1.5, "m/s", 0.1, 5.0)
    lnd_trig_time_s: float = _p("LNDMC_TRIG_TIME", 1.0, "s", 0.1, 10.0)
    # Hover-thrust estimator (PX4's mc_hover_thrust_estimator)
    hte_ht_noise: float = _p("HTE_HT_NOISE", 0.0036, "1/s", 0.0001, 1.0, doc="process noise of the hover thrust")
    hte_acc_gate: float = _p("HTE_ACC_GATE", 3.0, "SD", 1.0, 10.0)
    hte_ht_err_init: float = _p("HTE_HT_ERR_INIT", 0.1, "1", 0.0, 0.5)
    hte_vxy_thr: float = _p("HTE_VXY_THR", 10.0, "m/s", 0.0, 20.0)
    hte_vz_thr: float = _p("HTE_VZ_THR", 2.0, "m/s", 0.0, 10.0)
    # offboardd's own
    drag_lin_xy: float = _p("OFB_DRAG_XY", 0.0, "1/s", 0.0, 5.0, doc="linear drag per unit mass fed forward horizontally (SIH quadx: 1.0)")
    drag_lin_z: float = _p("OFB_DRAG_Z", 0.0, "1/s", 0.0, 5.0, doc="linear drag per unit mass fed forward vertically")
    use_hte: float = _p("OFB_USE_HTE", 1.0, "bool", 0.0, 1.0, doc="1: fly the hover-thrust estimate; 0: fly MPC_THR_HOVER")
    shape_auto: float = _p("OFB_SHAPE_AUTO", 0.0, "bool", 0.0, 1.0,
                           doc="1: goto/waypoint/follow targets through a jerk-limited reference generator (MPC_ACC_HOR, MPC_JERK_AUTO), as PX4's auto modes")
    att_lag_s: float = _p("OFB_ATT_LAG", 0.0, "s", 0.0, 0.5,
                          doc="lead for the attitude loop's lag: a shaped reference's acceleration fed forward this far ahead (from its jerk)")


PARAM_FIELDS = {f.metadata["px4"]: f for f in fields(ControlParams)}


def from_px4(values: dict[str, float], base: ControlParams | None = None) -> ControlParams:
    """Build params from PX4-unit values keyed by PX4 name (already validated by the caller)."""
    changes = {PARAM_FIELDS[name].name: float(v) * PARAM_FIELDS[name].metadata["to_si"] for name, v in values.items()}
    return replace(base or ControlParams(), **changes)


def to_px4(params: ControlParams) -> dict[str, float]:
    """Params as PX4-unit values keyed by PX4 name (for logs and for comparing with the vehicle)."""
    return {name: getattr(params, f.name) / f.metadata["to_si"] for name, f in PARAM_FIELDS.items()}
