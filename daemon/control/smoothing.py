"""Jerk-limited setpoint shaping for AUTO targets (goto / waypoints / follow).

PX4's auto modes never hand mc_pos_control a raw position step: their trajectory generator
(PositionSmoothing / VelocitySmoothing) moves the setpoint to the target with limited velocity,
acceleration (MPC_ACC_HOR, MPC_ACC_UP_MAX / MPC_ACC_DOWN_MAX) and jerk (MPC_JERK_AUTO), and feeds
the generated velocity and acceleration forward. A raw 5 m step through the cascade overshoots (on
real PX4 SITL: PX4's own controller ~2.5-6 %, ours 9 %) because the attitude loop and the
estimator lag the acceleration the position loop asks for.

Here the reference is kept as the *target plus a deviation* ``ref = target + dev`` (position,
velocity, acceleration). A target that moves consistently (its position advances by its own
velocity, as a follow target or a trajectory does) leaves ``dev`` at zero: the reference *is* the
target, with its velocity and acceleration fed forward unchanged. When the target jumps, the
reference does not: the jump lands in ``dev``, which a jerk-limited regulator then brings back to
zero (a square-root position shaping, so it can always stop at the acceleration limit, followed by
a rate-limited acceleration). Pure functions; the state is one small NamedTuple.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from .control_math import Vec3

_isf = math.isfinite
NAN = math.nan
NAN3: Vec3 = (NAN, NAN, NAN)
ZERO3: Vec3 = (0.0, 0.0, 0.0)


class ShapeLimits(NamedTuple):
    """Limits of the deviation regulator (SI). xy as a vector, z per direction (NED: up = -)."""

    vel_xy: float        # m/s, closing speed horizontally (goto: the cruise speed)
    vel_up: float
    vel_dn: float
    acc_xy: float        # m/s^2 (MPC_ACC_HOR)
    acc_up: float        # MPC_ACC_UP_MAX
    acc_dn: float        # MPC_ACC_DOWN_MAX
    jerk: float          # m/s^3 (MPC_JERK_AUTO)


class ShapeState(NamedTuple):
    """The reference flown last tick (NaN before the first), its jerk, and the target it was
    shaped towards (NaN: none yet), whose own motion tells a jump from a move."""

    pos: Vec3 = NAN3
    vel: Vec3 = ZERO3
    acc: Vec3 = ZERO3
    jerk: Vec3 = ZERO3
    tgt_pos: Vec3 = NAN3
    tgt_vel: Vec3 = ZERO3
    tgt_acc: Vec3 = ZERO3


class Shaped(NamedTuple):
    pos: Vec3
    vel: Vec3
    acc: Vec3
    jerk: Vec3   # of the reference (m/s^3): what an attitude-lag lead uses


def sqrt_speed(dist: float, acc: float, jerk: float, kp: float) -> float:
    """Closing speed for a distance ``dist >= 0`` from which the reference can still stop.

    Linear (``kp * dist``) near the target; beyond, the speed whose jerk-limited stopping distance
    ``v^2 / (2a) + v a / (2j)`` (ramp the deceleration up at ``j``, hold ``a``, ramp it down) is
    ``dist``, with ``a`` derated by BRAKE_MARGIN for the lag of the speed stage behind it.
    ``jerk <= 0``: no jerk limit (``sqrt(2 a d)``)."""
    if dist <= 0.0:
        return 0.0
    a = BRAKE_MARGIN * acc
    if a <= 0.0:
        return 0.0
    if jerk > 0.0:
        c = a / (2.0 * jerk)
        v = a * (-c + math.sqrt(c * c + 2.0 * dist / a))
    else:
        v = math.sqrt(2.0 * a * dist)
    return min(kp * dist, v) if kp > 0.0 else v


def _speed_slope(dist: float, acc: float, jerk: float, kp: float) -> float:
    """dV/dd of ``sqrt_speed`` (numerically: it is piecewise and only needed roughly)."""
    h = max(1e-4, 1e-3 * dist)
    lo = max(0.0, dist - h)
    return (sqrt_speed(dist + h, acc, jerk, kp) - sqrt_speed(lo, acc, jerk, kp)) / (dist + h - lo)


def closing_acc(d: float, vc: float, ac: float, vmax: float, a_brake: float, a_go: float, jerk: float,
                kp: float, kv: float) -> float:
    """Acceleration along the closing direction (positive: closing faster) for a distance ``d``,
    a closing speed ``vc`` and acceleration ``ac``.

    The braking curve is evaluated where the reference will be once its acceleration is ramped to
    zero (at ``jerk``): without that look-ahead a reference accelerating at the limit starts braking
    a/j too late and overshoots. The curve's own slope is fed forward so the speed stage does not
    trail it."""
    t = max(ac, 0.0) / jerk if jerk > 0.0 else 0.0
    d_pred = d - vc * t - 0.5 * ac * t * t + jerk * t * t * t / 6.0
    v_pred = vc + ac * t - 0.5 * jerk * t * t
    v_des = min(sqrt_speed(max(d_pred, 0.0), a_brake, jerk, kp), vmax)
    e = v_des - v_pred
    a = math.copysign(_speed_stage(abs(e), jerk, kv), e)
    if v_des < vmax and vc > 0.0:
        a -= _speed_slope(max(d_pred, 0.0), a_brake, jerk, kp) * vc
    return max(-a_brake, min(a_go, a))


def _speed_stage(err: float, jerk: float, kv: float) -> float:
    """Acceleration for a speed error: linear near zero, square-root with the jerk as the "braking"
    beyond, so the acceleration can be ramped back to zero by the time the speed is reached."""
    if err <= 0.0:
        return 0.0
    if jerk <= 0.0:
        return kv * err
    return min(kv * err, math.sqrt(2.0 * jerk * err))


def _norm2(x: float, y: float) -> float:
    return math.hypot(x, y)


def _limit2(x: float, y: float, lim: float) -> tuple[float, float]:
    n = math.hypot(x, y)
    if n > lim > 0.0:
        return x / n * lim, y / n * lim
    if lim <= 0.0:
        return 0.0, 0.0
    return x, y


# The regulator's gains: position -> closing speed (linear zone), speed error -> acceleration.
# Chosen by sweeping the generator alone (tests/control/test_smoothing.py holds the result): no
# reference overshoot for steps of 0.2-20 m over the limits' useful range; 5 m 10-90 % in ~1.5 s
# with MPC_ACC_HOR 4 / MPC_JERK_AUTO 8, ~1.8 s with PX4's defaults 3 / 4.
KP_POS = 3.0
KP_VEL = 4.0
BRAKE_MARGIN = 1.0


def shape_step(s: ShapeState, target_pos: Vec3, target_vel: Vec3, target_acc: Vec3, lim: ShapeLimits,
               dt: float) -> tuple[Shaped, ShapeState]:
    """One tick of the reference generator towards the target (NED; NaN target axes pass through).

    ``target_vel`` / ``target_acc`` NaN mean zero (a still target). Axes whose target position is
    NaN are not shaped (the setpoint keeps its own velocity/acceleration there)."""
    tp = target_pos
    tv = tuple(v if _isf(v) else 0.0 for v in target_vel)
    ta = tuple(a if _isf(a) else 0.0 for a in target_acc)
    tv3, ta3 = (tv[0], tv[1], tv[2]), (ta[0], ta[1], ta[2])
    if not (_isf(tp[0]) and _isf(tp[1]) and _isf(tp[2])) or not (dt > 0.0):
        # nothing to shape (velocity/acceleration-only setpoints) or no time: pass through
        out = Shaped(tp, target_vel, target_acc, ZERO3)
        return out, ShapeState(tp, tv3, ta3, ZERO3, tp, tv3, ta3)
    if not (_isf(s.pos[0]) and _isf(s.pos[1]) and _isf(s.pos[2])):
        # no reference yet: start on the target (auto.shaped starts it where the vehicle is)
        return Shaped(tp, tv3, ta3, ZERO3), ShapeState(tp, tv3, ta3, ZERO3, tp, tv3, ta3)
    if _isf(s.tgt_pos[0]) and _isf(s.tgt_pos[1]) and _isf(s.tgt_pos[2]):
        # the deviation (reference - target) carried forward by its own motion; what the target
        # did beyond its own velocity and acceleration (a jump) lands in the deviation
        dp = [s.pos[i] - s.tgt_pos[i] for i in range(3)]
        dv = [s.vel[i] - s.tgt_vel[i] for i in range(3)]
        da = [s.acc[i] - s.tgt_acc[i] for i in range(3)]
        for i in range(3):
            pred_p = s.tgt_pos[i] + s.tgt_vel[i] * dt + 0.5 * s.tgt_acc[i] * dt * dt
            pred_v = s.tgt_vel[i] + s.tgt_acc[i] * dt
            dp[i] += dv[i] * dt + 0.5 * da[i] * dt * dt + pred_p - tp[i]
            dv[i] += da[i] * dt + pred_v - tv[i]
    else:
        # no target before: the reference flown last tick, carried forward, against this one
        dp = [s.pos[i] + s.vel[i] * dt + 0.5 * s.acc[i] * dt * dt - tp[i] for i in range(3)]
        dv = [s.vel[i] + s.acc[i] * dt - tv[i] for i in range(3)]
        da = [s.acc[i] - ta[i] for i in range(3)]

    kp, kv, j = KP_POS, KP_VEL, lim.jerk
    # horizontal: along the deviation (closing it), and damping what moves across it
    dxy = _norm2(dp[0], dp[1])
    ux, uy = (dp[0] / dxy, dp[1] / dxy) if dxy > 1e-9 else (0.0, 0.0)
    vc, ac = -(ux * dv[0] + uy * dv[1]), -(ux * da[0] + uy * da[1])
    a_c = closing_acc(dxy, vc, ac, lim.vel_xy, lim.acc_xy, lim.acc_xy, j, kp, kv)
    vpx, vpy = dv[0] + ux * vc, dv[1] + uy * vc  # the deviation's speed across the closing line
    ax, ay = _limit2(-ux * a_c - kv * vpx, -uy * a_c - kv * vpy, lim.acc_xy)
    # vertical (NED, up is negative): closing upwards speeds up with acc_up and brakes with acc_dn
    dz = dp[2]
    sz = 1.0 if dz > 0.0 else -1.0
    vmax_z, a_go, a_brake = (lim.vel_up, lim.acc_up, lim.acc_dn) if dz > 0.0 else (lim.vel_dn, lim.acc_dn, lim.acc_up)
    a_cz = closing_acc(abs(dz), -sz * dv[2], -sz * da[2], vmax_z, a_brake, a_go, j, kp, kv)
    az = -sz * a_cz
    # jerk limit on the deviation's acceleration
    want = (ax, ay, az)
    new_da = []
    step = j * dt if j > 0.0 else math.inf
    jx, jy = _limit2(want[0] - da[0], want[1] - da[1], step)
    jz = max(-step, min(step, want[2] - da[2]))
    for i, d in enumerate((jx, jy, jz)):
        new_da.append(da[i] + d)
    ref_pos = (tp[0] + dp[0], tp[1] + dp[1], tp[2] + dp[2])
    ref_vel = (tv[0] + dv[0], tv[1] + dv[1], tv[2] + dv[2])
    ref_acc = (ta[0] + new_da[0], ta[1] + new_da[1], ta[2] + new_da[2])
    # the reference's jerk: its acceleration change over the tick (the regulator's and the target's)
    jerk = ((ref_acc[0] - s.acc[0]) / dt, (ref_acc[1] - s.acc[1]) / dt, (ref_acc[2] - s.acc[2]) / dt)
    out = Shaped(ref_pos, ref_vel, ref_acc, jerk)
    return out, ShapeState(ref_pos, ref_vel, ref_acc, out.jerk, tp, tv3, ta3)


def shift_shape_state(s: ShapeState, delta: Vec3) -> ShapeState:
    """Estimator reset: the reference moves with the frame."""
    p, t = s.pos, s.tgt_pos
    return s._replace(pos=(p[0] + delta[0], p[1] + delta[1], p[2] + delta[2]),
                      tgt_pos=(t[0] + delta[0], t[1] + delta[1], t[2] + delta[2]))


def attitude_lag_lead(acc: Vec3, jerk: Vec3, vel: Vec3, lag_s: float) -> tuple[Vec3, Vec3]:
    """(acceleration, velocity) to feed forward ``lag_s`` ahead: the thrust direction asked now is
    flown only after the attitude loop's lag (PX4's mc_att_control + rate loop + motors), so the
    reference's acceleration ``lag_s`` later (acc + jerk * lag) and the velocity the drag will act
    on then (vel + acc * lag) are what to ask for. Axes without a jerk (NaN) are left as they are."""
    if not (lag_s > 0.0):
        return acc, vel
    a_out, v_out = list(acc), list(vel)
    for i in range(3):
        if _isf(jerk[i]) and _isf(acc[i]):
            a_out[i] = acc[i] + jerk[i] * lag_s
            if _isf(vel[i]):
                v_out[i] = vel[i] + acc[i] * lag_s
    return (a_out[0], a_out[1], a_out[2]), (v_out[0], v_out[1], v_out[2])


def shaped_drag_velocity(vel_sp: Vec3, ref_vel: Vec3, jerk: Vec3) -> Vec3:
    """The velocity the drag feed-forward acts on: a shaped reference's own velocity on the axes it
    shapes (finite jerk), the velocity setpoint elsewhere. Feeding the drag forward on the position
    loop's correction as well would cancel the drag's damping of that correction."""
    return tuple(ref_vel[i] if _isf(jerk[i]) and _isf(ref_vel[i]) else vel_sp[i] for i in range(3))  # type: ignore[return-value]
