"""Stick handling of the manual modes (the seed's ``control_manual`` and the attitude part).

Conventions (PX4's manual_control_setpoint): roll +1 = right, pitch +1 = forward (nose down),
yaw +1 = clockwise seen from above, throttle 0..1 with 0.5 = centre (hold altitude).
"""

from __future__ import annotations

import math

from .control_math import clamp, deadzone, expo_deadzone, wrap_pi
from .params import ControlParams
from .types import Sticks

# MC_YAW_P (PX4 attitude controller default): the seed lets the yaw setpoint lead the vehicle
# by at most yaw_rate_max / MC_YAW_P so the heading hold never asks for more than the max rate.
MC_YAW_P = 2.8
# Climb-stick position that counts as a takeoff request is PX4's FlightTask::_checkTakeoff rule
# (velocity setpoint < -0.3 m/s), applied in the controller.


def sticks_valid(s: Sticks | None) -> bool:
    if not isinstance(s, Sticks):
        return False
    r, p, y, t = s.roll, s.pitch, s.yaw, s.throttle
    if not (isinstance(r, (int, float)) and isinstance(p, (int, float)) and isinstance(y, (int, float)) and isinstance(t, (int, float))):
        return False
    return math.isfinite(r + p + y + t)


def stick_roll_pitch(s: Sticks, tilt_max: float) -> tuple[float, float]:
    """MANUAL/ALTCTL: roll/pitch angles from the sticks, the tilt vector limited to MPC_MAN_TILT_MAX.

    The seed: "roll / pitch: in altctl and manual, from the RC sticks". The (roll, pitch) pair
    is constrained to a circle so that full diagonal deflection does not exceed the limit
    (cos(tilt) = cos(roll) cos(pitch) >= cos(|(roll, pitch)|)).
    """
    r = clamp(s.roll, -1.0, 1.0) * tilt_max
    p = -clamp(s.pitch, -1.0, 1.0) * tilt_max  # stick forward = nose down = negative pitch
    n = math.hypot(r, p)
    if n > tilt_max:
        r, p = r * tilt_max / n, p * tilt_max / n
    return r, p


def stick_velocity_xy(s: Sticks, yaw: float, p: ControlParams) -> tuple[float, float]:
    """POSCTL: horizontal velocity (NED) from the sticks: dead zone, expo, MPC_VEL_MANUAL, yaw."""
    fwd = expo_deadzone(s.pitch, p.xy_man_expo, p.man_deadzone)
    right = expo_deadzone(s.roll, p.xy_man_expo, p.man_deadzone)
    n = math.hypot(fwd, right)
    if n > 1.0:  # full diagonal deflection is not faster than full straight deflection
        fwd, right = fwd / n, right / n
    vx, vy = fwd * p.vel_manual, right * p.vel_manual
    c, sn = math.cos(yaw), math.sin(yaw)
    return (c * vx - sn * vy, sn * vx + c * vy)


def stick_climb_rate(s: Sticks, p: ControlParams) -> float:
    """ALTCTL/POSCTL: vertical velocity (NED, down +) from the throttle stick around its centre."""
    z = expo_deadzone((clamp(s.throttle, 0.0, 1.0) - 0.5) * 2.0, p.z_man_expo, p.man_deadzone)
    return -z * p.z_vel_max_up if z > 0.0 else -z * p.z_vel_max_dn


def stick_yaw_rate(s: Sticks, p: ControlParams) -> float:
    """Yaw rate from the yaw stick (dead zone), limited by MPC_MAN_Y_MAX."""
    return deadzone(s.yaw, p.man_deadzone) * p.man_yaw_max_rad_s


def throttle_to_thrust(throttle: float, hover: float, thr_min: float, thr_max: float) -> float:
    """MANUAL: throttle 0..1 -> collective thrust, centre stick = hover thrust (PX4 MPC_THR_CURVE 0)."""
    t = clamp(throttle, 0.0, 1.0)
    if t < 0.5:
        return thr_min + (hover - thr_min) * (t / 0.5)
    return hover + (thr_max - hover) * ((t - 0.5) / 0.5)


def hold_engaged(engaged: bool, stick_centred: bool, speed: float, hold_max: float) -> bool:
    """The seed's hold logic: engage when the sticks are centred and the speed is low; stay
    engaged while they stay centred; release on any deflection. hold_max 0 = engage at once."""
    if not stick_centred:
        return False
    if engaged:
        return True
    return hold_max < 1e-6 or speed < hold_max


def update_yaw_sp(yaw_sp: float, yaw: float, rate: float, dt: float, rate_max: float) -> float:
    """Heading hold vs yaw from the stick: integrate the stick rate into the setpoint, but stop
    shifting it when it leads the vehicle by more than rate_max / MC_YAW_P (the seed's
    ``yaw_offset_max``). rate 0 = heading hold (setpoint unchanged)."""
    if rate == 0.0 or not math.isfinite(yaw):
        return yaw_sp
    target = wrap_pi(yaw_sp + rate * dt)
    offs_max = max(rate_max, abs(rate)) / MC_YAW_P
    if abs(wrap_pi(target - yaw)) < offs_max:
        return target
    return yaw_sp
