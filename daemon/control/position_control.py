"""Today's PX4 PositionControl: P position loop -> velocity PID -> acceleration -> thrust.

The pure core of the seed's "normal flight modes" branch. NaN carries intent: a NaN setpoint
axis is not controlled at that level. Validity is checked once at the door (``input_valid``).
The only state is the velocity integrator (in m/s^2) and the hover thrust it is scaled with.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from .control_math import (
    G,
    Vec3,
    acc_to_thrust,
    add_if_not_nan,
    clamp,
    constrain_xy,
    nan_to_zero,
    thrust_priority,
)

_isf = math.isfinite
NAN = math.nan


class VelocityResult(NamedTuple):
    acc_sp: Vec3  # acceleration setpoint flown (feed-forward + PID), m/s^2
    thr_sp: Vec3  # normalised thrust vector after tilt, min/max and vertical priority
    term_p: Vec3
    term_i: Vec3
    term_d: Vec3
    saturated_xy: bool
    saturated_z: bool


def input_valid(pos_sp: Vec3, vel_sp: Vec3, acc_sp: Vec3, pos: Vec3, vel: Vec3, vel_dot: Vec3) -> bool:
    """PX4 _inputValid: every axis has some setpoint, x/y come in pairs, controlled states finite."""
    px, py, pz = _isf(pos_sp[0]), _isf(pos_sp[1]), _isf(pos_sp[2])
    vx, vy, vz = _isf(vel_sp[0]), _isf(vel_sp[1]), _isf(vel_sp[2])
    ax, ay, az = _isf(acc_sp[0]), _isf(acc_sp[1]), _isf(acc_sp[2])
    if px != py or vx != vy or ax != ay:
        return False  # x and y come in pairs
    if not ((px or vx or ax) and (pz or vz or az)):
        return False  # every axis needs some setpoint
    # for each controlled state the estimate has to be valid
    if px and not (_isf(pos[0]) and _isf(pos[1])) or pz and not _isf(pos[2]):
        return False
    if vx and not (_isf(vel[0]) and _isf(vel[1]) and _isf(vel_dot[0]) and _isf(vel_dot[1])):
        return False
    return not (vz and not (_isf(vel[2]) and _isf(vel_dot[2])))


def position_control(
    pos_sp: Vec3, pos: Vec3, vel_ff: Vec3, kp_xy: float, kp_z: float, lim_xy: float, lim_up: float, lim_dn: float
) -> Vec3:
    """P loop: vel_sp = vel_ff + Kp (pos_sp - pos), then the velocity limits.

    The seed: ``_vel_sp(0) = (_pos_sp(0) - _pos(0)) * _params.pos_p(0)`` (and (1), (2)), then
    "limit the horizontal and vertical velocity". Today's refinement kept here: the horizontal
    limit keeps the P part before the feed-forward (``constrain_xy``), so a fast feed-forward
    cannot drown the correction back to the path. Vertical: [-lim_up, lim_dn] (NED, down +).
    """
    p = (
        (pos_sp[0] - pos[0]) * kp_xy,
        (pos_sp[1] - pos[1]) * kp_xy,
        (pos_sp[2] - pos[2]) * kp_z,
    )
    vel_sp = add_if_not_nan(vel_ff, p)
    p0 = (p[0] if _isf(p[0]) else 0.0, p[1] if _isf(p[1]) else 0.0)
    vx, vy = vel_sp[0], vel_sp[1]
    if _isf(vx) and _isf(vy):
        vx, vy = constrain_xy(p0, (vx - p0[0], vy - p0[1]), lim_xy)
    vz = vel_sp[2]
    if _isf(vz):
        vz = clamp(vz, -lim_up, lim_dn)
    return (vx, vy, vz)


class PositionControl:
    """Velocity PID with acceleration output; holds the integrator ``vel_int`` (m/s^2)."""

    def __init__(self, hover_thrust: float) -> None:
        self.vel_int = [0.0, 0.0, 0.0]
        self.hover_thrust = hover_thrust
        self._hover_pending: float | None = None

    def reset_integral(self) -> None:
        self.vel_int = [0.0, 0.0, 0.0]

    def set_hover_thrust(self, hover: float) -> None:
        """Take a hover thrust as is (on the ground, where the integral is zero anyway)."""
        self.hover_thrust = hover
        self._hover_pending = None

    def update_hover_thrust(self, hover_new: float) -> None:
        """Change the hover thrust without a thrust bump, absorbed by ``vel_int_z``.

        PX4 (updateHoverThrust) keeps T = a h/g - h equal using the previous acceleration
        setpoint: a' = (a - g) h/h' + g, the integrator takes a' - a. We apply it inside the
        next ``velocity_control`` with that tick's own acceleration, which makes it exact even
        when the setpoint or the state moved in between.
        """
        if hover_new > 1e-6 and hover_new != self.hover_thrust:
            self._hover_pending = hover_new
        else:
            self._hover_pending = None

    def _apply_pending_hover(self, acc_z: float) -> float:
        h_new = self._hover_pending
        self._hover_pending = None
        if h_new is None:
            return 0.0
        h = self.hover_thrust
        self.hover_thrust = h_new
        if not _isf(acc_z):
            return 0.0
        d = (acc_z - G) * h / h_new + G - acc_z
        self.vel_int[2] += d
        return d

    def velocity_control(
        self,
        vel_sp: Vec3,
        vel: Vec3,
        vel_dot: Vec3,
        acc_ff: Vec3,
        dt: float,
        gains_p: Vec3,
        gains_i: Vec3,
        gains_d: Vec3,
        tilt_max: float,
        thr_min: float,
        thr_max: float,
        thr_xy_marg: float,
        integrate: bool = True,
    ) -> VelocityResult:
        """acc = Kp e + vel_int - Kd vel_dot (+ feed-forward), mapped to thrust, then anti-windup.

        The derivative acts on the measured velocity (``vel_dot``, filtered by the caller), so a
        setpoint step gives no derivative kick -- the seed's ``vel_err_d``.
        """
        vi = self.vel_int
        ex, ey, ez = vel_sp[0] - vel[0], vel_sp[1] - vel[1], vel_sp[2] - vel[2]  # NaN: not controlled
        tp = (ex * gains_p[0], ey * gains_p[1], ez * gains_p[2])
        td = (-vel_dot[0] * gains_d[0], -vel_dot[1] * gains_d[1], -vel_dot[2] * gains_d[2])
        ti = (vi[0], vi[1], vi[2])  # the integral this output used (logged as term_i)
        pid = (tp[0] + ti[0] + td[0], tp[1] + ti[1] + td[1], tp[2] + ti[2] + td[2])
        acc = add_if_not_nan(acc_ff, pid)
        if self._hover_pending is not None:
            # only a velocity-controlled z has an integrator to absorb it; a pure acceleration
            # setpoint is flown with the new hover thrust as it should be
            d = self._apply_pending_hover(acc[2] if _isf(pid[2]) else NAN)
            acc = (acc[0], acc[1], acc[2] + d)
            ti = (ti[0], ti[1], ti[2] + d)
        h = self.hover_thrust
        thr_min_eff = max(thr_min, 1e-3)  # always enough thrust length to infer an attitude
        thr = acc_to_thrust(acc, h, tilt_max, thr_min_eff)

        # Vertical anti-windup: conditional integration, never into a saturated side.
        sat_z = False
        if (thr[2] >= -thr_min_eff and ez >= 0.0) or (thr[2] <= -thr_max and ez <= 0.0):
            ez = 0.0
            sat_z = True

        thr = thrust_priority(thr, thr_max, thr_xy_marg, tilt_max, thr_min_eff)
        if thr[2] <= -thr_max + 1e-9 or thr[2] >= -thr_min_eff - 1e-9:
            sat_z = True

        # Horizontal tracking anti-windup (Rundqwist): only while the output is saturated, feed
        # the difference between wanted and produced acceleration back into the integrator.
        k = G / h
        prod_x, prod_y = thr[0] * k, thr[1] * k
        ax, ay = acc[0], acc[1]
        n_sp = ax * ax + ay * ay
        n_prod = prod_x * prod_x + prod_y * prod_y
        sat_xy = n_sp > n_prod * (1.0 + 1e-6) + 1e-9
        lim_x, lim_y = (prod_x, prod_y) if n_sp > n_prod else (ax, ay)
        arw = 2.0 / max(gains_p[0], 1e-2)
        ex -= arw * (ax - lim_x)
        ey -= arw * (ay - lim_y)

        if integrate:
            if _isf(ex):
                vi[0] += ex * gains_i[0] * dt
            if _isf(ey):
                vi[1] += ey * gains_i[1] * dt
            if _isf(ez):
                vi[2] += ez * gains_i[2] * dt
            vi[2] = clamp(vi[2], -G, G)

        return VelocityResult(acc, thr, nan_to_zero(tp), ti, nan_to_zero(td), sat_xy, sat_z)
