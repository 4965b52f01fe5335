"""PX4-shaped onboard controllers of the simulated vehicle (pure: no I/O, no asyncio).

Our own compact versions of PX4's modules, written from PX4's documented behaviour and the
measured responses in shared/data/px4-sitl-sih/:

- ``attitude_rate_sp``: mc_att_control's quaternion P law (reduced attitude first, yaw mixed in
  with MC_YAW_WEIGHT, yaw-rate feed-forward, rate limits).
- ``RateControl``: mc_rate_control's PID on the filtered gyro (IMU_GYRO_CUTOFF) with the
  derivative on the measured angular acceleration (IMU_DGYRO_CUTOFF), K scaling, the I-term
  factor and the integrator limits; no integration while landed.
- ``Mixer``: control_allocator's pseudo-inverse of the rotor geometry (CA_ROTORn_*), normalised
  as PX4 does (roll/pitch by the RMS of their column, yaw by its max, thrust so that collective
  1 is every motor at 1), and its sequential desaturation with airmode off (thrust may only be
  lowered, roll/pitch kept, yaw gets what is left plus 15 % headroom).
- ``PositionControl``: mc_pos_control's PositionControl (P position -> PID velocity ->
  acceleration -> thrust vector with hover thrust, tilt limit, vertical priority, anti-windup).
- ``FlightTasks``: the setpoint generators PX4 runs itself (Hold, Takeoff, Land, RTL, the
  offboard-loss emergency descend, POSCTL sticks, offboard position/velocity), with a
  jerk-limited trajectory like PX4's PositionSmoothing, a hover-thrust estimator and a land
  detector.

Plain floats and small lists for speed (see bench/sim_step.py).
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np

from daemon.sim.models import GRAVITY_M_S2, QuadModel

NAN = float("nan")
_DEG = math.pi / 180.0
_isfinite = math.isfinite


# ---------------------------------------------------------------- quaternion helpers (w x y z)

def qmul(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float, float]:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def qconj(a: Sequence[float]) -> tuple[float, float, float, float]:
    return (a[0], -a[1], -a[2], -a[3])


def qnormalize(a: Sequence[float]) -> tuple[float, float, float, float]:
    n = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2] + a[3] * a[3])
    if not n > 0.0:
        return (1.0, 0.0, 0.0, 0.0)
    return (a[0] / n, a[1] / n, a[2] / n, a[3] / n)


def dcm_z(q: Sequence[float]) -> tuple[float, float, float]:
    """Body z axis expressed in NED (third column of the rotation matrix)."""
    w, x, y, z = q
    return (2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y))


def quat_from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def euler_from_quat(q: Sequence[float]) -> tuple[float, float, float]:
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = 2.0 * (w * y - z * x)
    pitch = math.asin(-1.0 if s < -1.0 else (1.0 if s > 1.0 else s))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def yaw_from_quat(q: Sequence[float]) -> float:
    w, x, y, z = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def quat_between(src: Sequence[float], dst: Sequence[float]) -> tuple[float, float, float, float]:
    """Shortest rotation taking vector ``src`` to ``dst`` (PX4's Quaternion(src, dst))."""
    cx = src[1] * dst[2] - src[2] * dst[1]
    cy = src[2] * dst[0] - src[0] * dst[2]
    cz = src[0] * dst[1] - src[1] * dst[0]
    d = src[0] * dst[0] + src[1] * dst[1] + src[2] * dst[2]
    if cx * cx + cy * cy + cz * cz < 1e-10 and d < 0.0:
        # Opposite vectors: rotate 180 deg about any axis perpendicular to src.
        if abs(src[0]) < abs(src[2]):
            ax = (0.0, -src[2], src[1])
        else:
            ax = (-src[1], src[0], 0.0)
        return qnormalize((0.0, ax[0], ax[1], ax[2]))
    n = math.sqrt((src[0] ** 2 + src[1] ** 2 + src[2] ** 2) * (dst[0] ** 2 + dst[1] ** 2 + dst[2] ** 2))
    return qnormalize((n + d, cx, cy, cz))


def wrap_pi(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


# ---------------------------------------------------------------------------- filters

class LowPass2p:
    """PX4's LowPassFilter2p (second-order Butterworth, direct form II), per axis."""

    __slots__ = ("b0", "b1", "b2", "a1", "a2", "d1", "d2", "off")

    def __init__(self, sample_hz: float, cutoff_hz: float, n: int = 3) -> None:
        self.off = not (cutoff_hz > 0.0 and cutoff_hz < 0.5 * sample_hz)
        self.b0 = self.b1 = self.b2 = self.a1 = self.a2 = 0.0
        if not self.off:
            ohm = math.tan(math.pi * cutoff_hz / sample_hz)
            c = 1.0 + 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm
            self.b0 = ohm * ohm / c
            self.b1 = 2.0 * self.b0
            self.b2 = self.b0
            self.a1 = 2.0 * (ohm * ohm - 1.0) / c
            self.a2 = (1.0 - 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm) / c
        self.d1 = [0.0] * n
        self.d2 = [0.0] * n

    def reset(self, values: Sequence[float]) -> None:
        if self.off:
            return
        for i, v in enumerate(values):
            d = v / (self.b0 + self.b1 + self.b2)
            self.d1[i] = d
            self.d2[i] = d

    def apply(self, values: Sequence[float]) -> list[float]:
        if self.off:
            return list(values)
        out = []
        b0, b1, b2, a1, a2 = self.b0, self.b1, self.b2, self.a1, self.a2
        d1, d2 = self.d1, self.d2
        for i, v in enumerate(values):
            d0 = v - d1[i] * a1 - d2[i] * a2
            out.append(d0 * b0 + d1[i] * b1 + d2[i] * b2)
            d2[i] = d1[i]
            d1[i] = d0
        return out


# ------------------------------------------------------------------------ attitude control

def attitude_rate_sp(
    q: Sequence[float],
    qd: Sequence[float],
    yawspeed_ff: float,
    gain: tuple[float, float, float],
    yaw_weight: float,
    rate_max: tuple[float, float, float],
) -> tuple[float, float, float]:
    """Body-rate setpoint (rad/s) from PX4's quaternion attitude law.

    ``gain`` is (MC_ROLL_P, MC_PITCH_P, MC_YAW_P); as in PX4 the yaw gain is divided by the yaw
    weight because the yaw part of the error is scaled by it first.
    """
    e_z = dcm_z(q)
    e_z_d = dcm_z(qd)
    qd_red = quat_between(e_z, e_z_d)
    if abs(qd_red[1]) > 1.0 - 1e-5 or abs(qd_red[2]) > 1.0 - 1e-5:
        qd_red = tuple(qd)  # type: ignore[assignment]
    else:
        qd_red = qmul(qd_red, q)
    q_mix = qmul(qconj(qd_red), qd)
    if q_mix[0] < 0.0:
        q_mix = (-q_mix[0], -q_mix[1], -q_mix[2], -q_mix[3])
    w0 = min(1.0, max(-1.0, q_mix[0]))
    w3 = min(1.0, max(-1.0, q_mix[3]))
    yw = min(1.0, max(0.0, yaw_weight))
    qd_mixed = qmul(qd_red, (math.cos(yw * math.acos(w0)), 0.0, 0.0, math.sin(yw * math.asin(w3))))
    qe = qmul(qconj(q), qd_mixed)
    if qe[0] < 0.0:
        qe = (-qe[0], -qe[1], -qe[2], -qe[3])
    kyaw = gain[2] / yw if yw > 1e-4 else gain[2]
    rx = 2.0 * qe[1] * gain[0]
    ry = 2.0 * qe[2] * gain[1]
    rz = 2.0 * qe[3] * kyaw
    if _isfinite(yawspeed_ff):
        # World z expressed in body frame times the yaw rate.
        w, x, y, z = q
        rx += 2.0 * (x * z - w * y) * yawspeed_ff
        ry += 2.0 * (y * z + w * x) * yawspeed_ff
        rz += (1.0 - 2.0 * (x * x + y * y)) * yawspeed_ff
    return (
        min(rate_max[0], max(-rate_max[0], rx)),
        min(rate_max[1], max(-rate_max[1], ry)),
        min(rate_max[2], max(-rate_max[2], rz)),
    )


class RateControl:
    """mc_rate_control's PID: torque = P e + I - D domega/dt + FF rate_sp (normalised units)."""

    def __init__(self, params: Mapping[str, float], sample_hz: float) -> None:
        self.sample_hz = sample_hz
        self.configure(params)
        self.integral = [0.0, 0.0, 0.0]
        self._prev_rate: list[float] | None = None

    def configure(self, params: Mapping[str, float]) -> None:
        k = (params["MC_ROLLRATE_K"], params["MC_PITCHRATE_K"], params["MC_YAWRATE_K"])
        self.kp = (k[0] * params["MC_ROLLRATE_P"], k[1] * params["MC_PITCHRATE_P"], k[2] * params["MC_YAWRATE_P"])
        self.ki = (k[0] * params["MC_ROLLRATE_I"], k[1] * params["MC_PITCHRATE_I"], k[2] * params["MC_YAWRATE_I"])
        self.kd = (k[0] * params["MC_ROLLRATE_D"], k[1] * params["MC_PITCHRATE_D"], k[2] * params["MC_YAWRATE_D"])
        self.kff = (params["MC_ROLLRATE_FF"], params["MC_PITCHRATE_FF"], params["MC_YAWRATE_FF"])
        self.int_lim = (params["MC_RR_INT_LIM"], params["MC_PR_INT_LIM"], params["MC_YR_INT_LIM"])
        self.gyro_lp = LowPass2p(self.sample_hz, params["IMU_GYRO_CUTOFF"])
        self.dgyro_lp = LowPass2p(self.sample_hz, params["IMU_DGYRO_CUTOFF"])
        fc = params["MC_YAW_TQ_CUTOFF"]
        # mc_rate_control low-passes the yaw torque (first order, MC_YAW_TQ_CUTOFF).
        self.yaw_alpha = 1.0 - math.exp(-2.0 * math.pi * fc / self.sample_hz) if fc > 0.0 else 1.0
        self.yaw_out = 0.0
        self._prev_rate = None

    def reset(self) -> None:
        self.integral = [0.0, 0.0, 0.0]
        self.yaw_out = 0.0

    def update(
        self, rate_sp: Sequence[float], gyro: Sequence[float], dt: float, landed: bool, sat_pos: Sequence[bool], sat_neg: Sequence[bool]
    ) -> tuple[float, float, float]:
        rate = self.gyro_lp.apply(gyro)
        # As PX4's VehicleAngularVelocity: the angular acceleration is the derivative of the
        # unfiltered gyro, low-passed at IMU_DGYRO_CUTOFF.
        prev = self._prev_rate
        if prev is None:
            prev = gyro
            self.dgyro_lp.reset((0.0, 0.0, 0.0))
        acc = self.dgyro_lp.apply(((gyro[0] - prev[0]) / dt, (gyro[1] - prev[1]) / dt, (gyro[2] - prev[2]) / dt))
        self._prev_rate = gyro
        out = []
        integ = self.integral
        for i in range(3):
            e = rate_sp[i] - rate[i]
            out.append(self.kp[i] * e + integ[i] - self.kd[i] * acc[i] + self.kff[i] * rate_sp[i])
            if not landed:
                # The mixer saturated this axis: do not integrate further into it.
                if (sat_pos[i] and e > 0.0) or (sat_neg[i] and e < 0.0):
                    continue
                f = e / (400.0 * _DEG)
                f = max(0.0, 1.0 - f * f)
                v = integ[i] + f * self.ki[i] * e * dt
                lim = self.int_lim[i]
                integ[i] = min(lim, max(-lim, v))
        self.yaw_out += self.yaw_alpha * (out[2] - self.yaw_out)
        return out[0], out[1], self.yaw_out


class Mixer:
    """control_allocator for a quad: normalised pseudo-inverse + sequential desaturation."""

    def __init__(self, model: QuadModel) -> None:
        n = len(model.rotors)
        b = np.zeros((4, n))  # rows: Mx, My, Mz, -Fz (thrust up)
        for i, r in enumerate(model.rotors):
            # moment = p x axis - km axis with axis = (0, 0, -1)
            b[0, i] = -r.ca_py
            b[1, i] = r.ca_px
            b[2, i] = r.ca_km
            b[3, i] = 1.0
        mix = np.linalg.pinv(b)  # n x 4
        nz_roll = int(np.sum(np.abs(mix[:, 0]) > 1e-3))
        nz_pitch = int(np.sum(np.abs(mix[:, 1]) > 1e-3))
        roll_s = math.sqrt(float(np.sum(mix[:, 0] ** 2)) / (nz_roll / 2.0)) if nz_roll else 1.0
        pitch_s = math.sqrt(float(np.sum(mix[:, 1] ** 2)) / (nz_pitch / 2.0)) if nz_pitch else 1.0
        rp = max(roll_s, pitch_s)
        mix[:, 0] /= rp
        mix[:, 1] /= rp
        ymax = float(np.max(mix[:, 2]))
        if ymax > 1e-6:
            mix[:, 2] /= ymax
        tsum = float(np.sum(mix[:, 3])) / n
        if tsum > 1e-6:
            mix[:, 3] /= tsum
        mix[np.abs(mix) < 1e-4] = 0.0
        self.roll = tuple(float(v) for v in mix[:, 0])
        self.pitch = tuple(float(v) for v in mix[:, 1])
        self.yaw = tuple(float(v) for v in mix[:, 2])
        self.thrust = tuple(float(v) for v in mix[:, 3])
        self.n = n
        self.failed = [False] * n

    @staticmethod
    def _gain(vec: Sequence[float], sp: Sequence[float], lo: float, hi: float) -> float:
        kmin = 0.0
        kmax = 0.0
        for i in range(len(sp)):
            d = vec[i]
            if abs(d) < 1e-7:
                continue
            s = sp[i]
            if s < lo:
                k = (lo - s) / d
                kmin = min(kmin, k)
                kmax = max(kmax, k)
            if s > hi:
                k = (hi - s) / d
                kmin = min(kmin, k)
                kmax = max(kmax, k)
        return kmin + kmax

    def _desat(self, sp: list[float], vec: Sequence[float], lo: float, hi: float, reduce_only: bool = False) -> None:
        g = self._gain(vec, sp, lo, hi)
        if reduce_only and g > 0.0:
            return
        for i in range(len(sp)):
            sp[i] += g * vec[i]
        g = 0.5 * self._gain(vec, sp, lo, hi)
        if reduce_only and g > 0.0:
            return
        for i in range(len(sp)):
            sp[i] += g * vec[i]

    def mix(self, roll: float, pitch: float, yaw: float, thrust: float) -> tuple[list[float], tuple[bool, bool, bool], tuple[bool, bool, bool]]:
        """Motor commands 0..1 and per-axis saturation flags (positive, negative)."""
        R, P, Y, T = self.roll, self.pitch, self.yaw, self.thrust
        sp = [T[i] * thrust + R[i] * roll + P[i] * pitch for i in range(self.n)]
        self._desat(sp, T, 0.0, 1.0, reduce_only=True)
        self._desat(sp, R, 0.0, 1.0)
        self._desat(sp, P, 0.0, 1.0)
        for i in range(self.n):
            sp[i] += Y[i] * yaw
        self._desat(sp, Y, 0.0, 1.15)
        self._desat(sp, T, 0.0, 1.0, reduce_only=True)
        sat_pos = [False, False, False]
        sat_neg = [False, False, False]
        out = []
        for i in range(self.n):
            v = sp[i]
            if v > 1.0 or v < 0.0:
                up = v > 1.0
                # Pushing this motor further towards its limit would need more of an axis
                # whose coefficient has that sign: flag that direction as saturated.
                for ax, col in enumerate((R, P, Y)):
                    c = col[i]
                    if c == 0.0:
                        continue
                    if (c > 0.0) == up:
                        sat_pos[ax] = True
                    else:
                        sat_neg[ax] = True
                v = 1.0 if up else 0.0
            out.append(v)
        return out, (sat_pos[0], sat_pos[1], sat_pos[2]), (sat_neg[0], sat_neg[1], sat_neg[2])


# ------------------------------------------------------------------------ position control

def _limit_tilt(bz: list[float], max_angle: float) -> list[float]:
    """ControlMath::limitTilt with world up (0, 0, 1): cap the angle of unit vector ``bz``."""
    dot = max(-1.0, min(1.0, bz[2]))
    angle = math.acos(dot)
    if angle <= max_angle:
        return bz
    rx, ry, rz = bz[0], bz[1], bz[2] - dot
    n = math.sqrt(rx * rx + ry * ry + rz * rz)
    if n < 1e-7:
        rx, ry, rz, n = 1.0, 0.0, 0.0, 1.0
    c, s = math.cos(max_angle), math.sin(max_angle)
    return [s * rx / n, s * ry / n, c + s * rz / n]


def _constrain_xy(v0: tuple[float, float], v1: tuple[float, float], vmax: float) -> tuple[float, float]:
    """ControlMath::constrainXY: v0 + v1 limited to vmax, keeping as much of v0 as possible."""
    sx, sy = v0[0] + v1[0], v0[1] + v1[1]
    if math.hypot(sx, sy) <= vmax:
        return sx, sy
    n0 = math.hypot(v0[0], v0[1])
    if n0 >= vmax:
        return v0[0] / n0 * vmax, v0[1] / n0 * vmax
    if math.hypot(v1[0] - v0[0], v1[1] - v0[1]) < 0.001:
        return v0[0] / n0 * vmax, v0[1] / n0 * vmax
    n1 = math.hypot(v1[0], v1[1])
    if n0 < 0.001:
        return v1[0] / n1 * vmax, v1[1] / n1 * vmax
    ux, uy = v1[0] / n1, v1[1] / n1
    m = ux * v0[0] + uy * v0[1]
    c = v0[0] * v0[0] + v0[1] * v0[1] - vmax * vmax
    s = -m + math.sqrt(max(0.0, m * m - c))
    return v0[0] + ux * s, v0[1] + uy * s


def bodyz_to_attitude(bz: Sequence[float], yaw: float) -> tuple[float, float, float, float]:
    """ControlMath::bodyzToAttitude: quaternion whose body z is ``bz`` (unit) at heading ``yaw``."""
    zx, zy, zz = bz
    n = math.sqrt(zx * zx + zy * zy + zz * zz)
    if n < 1e-7:
        zx, zy, zz, n = 0.0, 0.0, 1.0, 1.0
    zx, zy, zz = zx / n, zy / n, zz / n
    yc = (-math.sin(yaw), math.cos(yaw), 0.0)
    xx = yc[1] * zz - yc[2] * zy
    xy = yc[2] * zx - yc[0] * zz
    xz = yc[0] * zy - yc[1] * zx
    if zz < 0.0:
        xx, xy, xz = -xx, -xy, -xz
    if abs(zz) < 1e-6:
        xx, xy, xz = 0.0, 0.0, 1.0
    nx = math.sqrt(xx * xx + xy * xy + xz * xz)
    xx, xy, xz = xx / nx, xy / nx, xz / nx
    yx = zy * xz - zz * xy
    yy = zz * xx - zx * xz
    yz = zx * xy - zy * xx
    # Rotation matrix columns (x, y, z) -> quaternion (Shepperd).
    m00, m01, m02 = xx, yx, zx
    m10, m11, m12 = xy, yy, zy
    m20, m21, m22 = xz, yz, zz
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        q = (0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    elif m00 > m11 and m00 > m22:
        s = math.sqrt(1.0 + m00 - m11 - m22) * 2.0
        q = ((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    elif m11 > m22:
        s = math.sqrt(1.0 + m11 - m00 - m22) * 2.0
        q = ((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    else:
        s = math.sqrt(1.0 + m22 - m00 - m11) * 2.0
        q = ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)
    return qnormalize(q)


class PositionControl:
    """PX4's PositionControl: NaN in a setpoint or state component means "not controlled"."""

    def __init__(self, params: Mapping[str, float]) -> None:
        self.configure(params)
        self.vel_int = [0.0, 0.0, 0.0]
        self.saturated_z = False

    def configure(self, params: Mapping[str, float]) -> None:
        self.kp = (params["MPC_XY_P"], params["MPC_XY_P"], params["MPC_Z_P"])
        self.kv = (params["MPC_XY_VEL_P_ACC"], params["MPC_XY_VEL_P_ACC"], params["MPC_Z_VEL_P_ACC"])
        self.ki = (params["MPC_XY_VEL_I_ACC"], params["MPC_XY_VEL_I_ACC"], params["MPC_Z_VEL_I_ACC"])
        self.kd = (params["MPC_XY_VEL_D_ACC"], params["MPC_XY_VEL_D_ACC"], params["MPC_Z_VEL_D_ACC"])
        self.vel_max_xy = params["MPC_XY_VEL_MAX"]
        self.vel_max_up = params["MPC_Z_VEL_MAX_UP"]
        self.vel_max_dn = params["MPC_Z_VEL_MAX_DN"]
        self.tilt_max = params["MPC_TILTMAX_AIR"] * _DEG
        self.thr_max = params["MPC_THR_MAX"]
        self.thr_xy_margin = 0.3

    def reset(self) -> None:
        self.vel_int = [0.0, 0.0, 0.0]

    def update(
        self,
        pos: Sequence[float],
        vel: Sequence[float],
        vel_dot: Sequence[float],
        pos_sp: Sequence[float],
        vel_sp_in: Sequence[float],
        acc_sp_in: Sequence[float],
        hover_thrust: float,
        thr_min: float,
        vel_up_lim: float,
        vel_dn_lim: float,
        dt: float,
    ) -> tuple[list[float], list[float], list[float]]:
        """Thrust vector (NED, normalised), velocity and acceleration setpoints used."""
        # P position -> velocity (NaN setpoint or state: no contribution).
        vsp = list(vel_sp_in)
        vpos = [0.0, 0.0, 0.0]
        for i in range(3):
            e = (pos_sp[i] - pos[i]) * self.kp[i]
            if _isfinite(e):
                vpos[i] = e
                vsp[i] = e if not _isfinite(vsp[i]) else vsp[i] + e
        ff = (vsp[0] - vpos[0] if _isfinite(vsp[0]) else 0.0, vsp[1] - vpos[1] if _isfinite(vsp[1]) else 0.0)
        if _isfinite(vsp[0]) and _isfinite(vsp[1]):
            vsp[0], vsp[1] = _constrain_xy((vpos[0], vpos[1]), ff, self.vel_max_xy)
        if _isfinite(vsp[2]):
            vsp[2] = min(vel_dn_lim, max(-vel_up_lim, vsp[2]))

        # PID velocity -> acceleration.
        vi = self.vel_int
        vi[2] = min(GRAVITY_M_S2, max(-GRAVITY_M_S2, vi[2]))
        acc = list(acc_sp_in)
        verr = [0.0, 0.0, 0.0]
        for i in range(3):
            e = vsp[i] - vel[i]
            a = e * self.kv[i] + vi[i] - vel_dot[i] * self.kd[i]
            if _isfinite(a):
                verr[i] = e
                acc[i] = a if not _isfinite(acc[i]) else acc[i] + a
        for i in range(3):
            if not _isfinite(acc[i]):
                acc[i] = 0.0

        # Acceleration -> thrust vector with hover thrust, tilt limit. The attitude assumes
        # gravity alone vertically (PX4's default MPC_ACC_DECOUPLE = 1).
        bz = [-acc[0], -acc[1], GRAVITY_M_S2]
        n = math.sqrt(bz[0] * bz[0] + bz[1] * bz[1] + bz[2] * bz[2])
        bz = [bz[0] / n, bz[1] / n, bz[2] / n] if n > 1e-6 else [0.0, 0.0, 1.0]
        bz = _limit_tilt(bz, self.tilt_max)
        thr_ned_z = acc[2] * (hover_thrust / GRAVITY_M_S2) - hover_thrust
        cos_b = bz[2]
        coll = min(thr_ned_z / cos_b, -thr_min) if cos_b > 1e-3 else -thr_min
        thr = [bz[0] * coll, bz[1] * coll, bz[2] * coll]

        # Vertical anti-windup.
        self.saturated_z = False
        if (thr[2] >= -thr_min and verr[2] >= 0.0) or (thr[2] <= -self.thr_max and verr[2] <= 0.0):
            verr[2] = 0.0
            self.saturated_z = True
        # Vertical priority with a horizontal margin.
        txy = math.hypot(thr[0], thr[1])
        tmax2 = self.thr_max * self.thr_max
        alloc_h = min(txy, self.thr_xy_margin)
        thr[2] = max(thr[2], -math.sqrt(max(0.0, tmax2 - alloc_h * alloc_h)))
        txy_max2 = tmax2 - thr[2] * thr[2]
        txy_max = math.sqrt(txy_max2) if txy_max2 > 0.0 else 0.0
        if txy > txy_max:
            thr[0] = thr[0] / txy * txy_max
            thr[1] = thr[1] / txy * txy_max
        # Tracking anti-windup horizontally.
        k = GRAVITY_M_S2 / hover_thrust
        px, py = thr[0] * k, thr[1] * k
        if acc[0] * acc[0] + acc[1] * acc[1] > px * px + py * py:
            lx, ly = px, py
        else:
            lx, ly = acc[0], acc[1]
        arw = 2.0 / self.kv[0] if self.kv[0] > 0.0 else 0.0
        verr[0] -= arw * (acc[0] - lx)
        verr[1] -= arw * (acc[1] - ly)
        for i in range(3):
            v = verr[i]
            if _isfinite(v):
                vi[i] += v * self.ki[i] * dt
        return thr, vsp, acc


def max_speed_from_distance(jerk: float, accel: float, dist: float, final_speed: float = 0.0) -> float:
    """PX4 trajectory::computeMaxSpeedFromDistance (a conservative jerk-limited stop)."""
    b = 4.0 * accel * accel / jerk
    c = -2.0 * accel * dist - final_speed * final_speed
    return max(0.5 * (-b + math.sqrt(b * b - 4.0 * c)), final_speed)


class Trajectory:
    """Jerk-limited setpoint generator per axis (a compact stand-in for PositionSmoothing).

    Each axis drives its velocity towards a target with the acceleration bounded and changing
    at most at ``jerk``; position targets become velocity targets through PX4's conservative
    max-speed-from-distance rule, so the vehicle brakes the way PX4's Hold and goto do.
    """

    def __init__(self) -> None:
        self.p = [0.0, 0.0, 0.0]
        self.v = [0.0, 0.0, 0.0]
        self.a = [0.0, 0.0, 0.0]

    def reset(self, p: Sequence[float], v: Sequence[float], a: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        self.p = [x if _isfinite(x) else 0.0 for x in p]
        self.v = [x if _isfinite(x) else 0.0 for x in v]
        self.a = [x if _isfinite(x) else 0.0 for x in a]

    def _axis(self, i: int, v_target: float, acc_max: float, jerk: float, dt: float) -> None:
        dv = v_target - self.v[i]
        ad = math.sqrt(2.0 * jerk * abs(dv))
        ad = min(acc_max, ad)
        if dv < 0.0:
            ad = -ad
        da = ad - self.a[i]
        lim = jerk * dt
        a = self.a[i] + (lim if da > lim else (-lim if da < -lim else da))
        self.a[i] = a
        v = self.v[i] + a * dt
        self.p[i] += 0.5 * (self.v[i] + v) * dt
        self.v[i] = v

    def update(
        self,
        target: Sequence[float],
        vel_target: Sequence[float],
        v_xy: float,
        v_up: float,
        v_dn: float,
        a_xy: float,
        a_up: float,
        a_dn: float,
        jerk: float,
        dt: float,
    ) -> None:
        """Step towards position ``target`` (NaN per axis: follow ``vel_target`` instead)."""
        p = self.p
        vt = list(vel_target)
        if _isfinite(target[0]) and _isfinite(target[1]):
            dx, dy = target[0] - p[0], target[1] - p[1]
            dist = math.hypot(dx, dy)
            if dist > 1e-6:
                s = min(v_xy, max_speed_from_distance(jerk, a_xy, dist))
                vt[0], vt[1] = dx / dist * s, dy / dist * s
            else:
                vt[0] = vt[1] = 0.0
        if _isfinite(target[2]):
            dz = target[2] - p[2]
            if dz < 0.0:
                vt[2] = -min(v_up, max_speed_from_distance(jerk, a_up, -dz))
            else:
                vt[2] = min(v_dn, max_speed_from_distance(jerk, a_dn, dz))
        for i in (0, 1):
            self._axis(i, vt[i] if _isfinite(vt[i]) else 0.0, a_xy, jerk, dt)
        vz = vt[2] if _isfinite(vt[2]) else 0.0
        self._axis(2, vz, a_up if vz < self.v[2] else a_dn, jerk, dt)


class Hysteresis:
    """A boolean that becomes True only after its condition held for ``t_true_s``."""

    __slots__ = ("state", "t_true_s", "_since")

    def __init__(self, t_true_s: float, initial: bool = False) -> None:
        self.state = initial
        self.t_true_s = t_true_s
        self._since = 0.0

    def update(self, cond: bool, dt: float) -> bool:
        if not cond:
            self.state = False
            self._since = 0.0
        elif not self.state:
            self._since += dt
            if self._since >= self.t_true_s - 1e-9:
                self.state = True
        return self.state


class LandDetector:
    """MulticopterLandDetector's chain: ground contact -> maybe landed -> landed.

    Trigger times are PX4's (350 ms, 250 ms) times its hysteresis factor 3, and LNDMC_TRIG_TIME;
    PX4 SITL took 1.2 s, 1.2 s and 1.0 s between these stages (takeoff_land.csv). Each stage
    drops at once when one of its conditions fails, so the movement tests must not trip on the
    estimate's noise:
    - vertical movement is judged on the estimated vertical speed low-passed at
      ``VZ_FILTER_TAU_S``. EKF2's published vz is smooth (armed on the ground it changed by
      0.015 m/s rms between 30 Hz samples, takeoff_land.csv); ours carries per-sample white
      noise (EstimatorConfig.vel_noise_m_s, 0.08 m/s) that EKF2's output does not, and single
      samples above LNDMC_Z_VEL_MAX kept resetting the 1 s hysteresis (landed seconds late,
      dropped again, or never). PX4's fallback on the position derivative (z_deriv) is not
      modelled: our estimate has no vertical-velocity bias large enough to need it;
    - once landed, PX4 widens the vertical-speed and rotation thresholds by 2.5 (EKF2 read up to
      0.4 m/s sitting on the ground, shared/notes/px4-behaviour.md), so "landed" holds until
      the vehicle really moves or the thrust rises for a take-off (the minimal-thrust test).
    """

    VZ_FILTER_TAU_S = 0.1
    LANDED_WIDEN = 2.5

    def __init__(self, params: Mapping[str, float]) -> None:
        self.configure(params)
        self.ground_contact = Hysteresis(1.05, True)
        self.maybe_landed = Hysteresis(0.75, True)
        self.landed_h = Hysteresis(1.0, True)
        self.in_descend = False
        self.vz_filtered = NAN

    def configure(self, params: Mapping[str, float]) -> None:
        self.z_vel_max = params["LNDMC_Z_VEL_MAX"]
        self.xy_vel_max = params["LNDMC_XY_VEL_MAX"]
        self.rot_max = params["LNDMC_ROT_MAX"] * _DEG
        self.thr_min = params["MPC_THR_MIN"]
        self.man_thr_min = params["MPC_MANTHR_MIN"]
        self.landed_time = params["LNDMC_TRIG_TIME"]

    @property
    def landed(self) -> bool:
        return self.landed_h.state

    def update(
        self,
        armed: bool,
        vel: Sequence[float],
        rates: Sequence[float],
        thrust_sp: float,
        vz_sp: float,
        hover_thrust: float,
        dt: float,
        climb_rate_controlled: bool = True,
    ) -> None:
        self.landed_h.t_true_s = self.landed_time
        vz, vxy = vel[2], math.hypot(vel[0], vel[1])
        if not _isfinite(vz):
            self.vz_filtered = NAN
        elif not _isfinite(self.vz_filtered):
            self.vz_filtered = vz
        else:
            self.vz_filtered += min(1.0, dt / self.VZ_FILTER_TAU_S) * (vz - self.vz_filtered)
        if not armed:
            self.ground_contact.state = self.maybe_landed.state = self.landed_h.state = True
            self.in_descend = False
            return
        widen = self.LANDED_WIDEN if self.landed_h.state else 1.0
        vzf = self.vz_filtered
        vert_move = not (abs(vzf) <= self.z_vel_max * widen) if _isfinite(vzf) else True
        horiz_move = not (vxy <= self.xy_vel_max) if _isfinite(vxy) else False
        low_throttle = thrust_sp <= self.thr_min + (hover_thrust - self.thr_min) * 0.3
        self.in_descend = _isfinite(vz_sp) and vz_sp >= 1.1 * self.z_vel_max
        hit_ground = self.in_descend and not vert_move
        gc = self.ground_contact.update((low_throttle or hit_ground) and not horiz_move and not vert_move, dt)
        # PX4's _has_minimal_thrust: without climb-rate control (manual, attitude offboard) the
        # thrust counts as minimal only up to MPC_MANTHR_MIN + 0.01 (real PX4 never reported
        # landed under a companion's 0.12 idle, 2026-12-17; 0.0 landed it)
        minimal = thrust_sp <= (self.thr_min + (hover_thrust - self.thr_min) * 0.1 if climb_rate_controlled else self.man_thr_min + 0.01)
        rotating = math.hypot(rates[0], rates[1]) > self.rot_max * widen
        ml = self.maybe_landed.update(gc and minimal and not rotating, dt)
        self.landed_h.update(ml, dt)


class HoverThrustEstimator:
    """A low-pass stand-in for PX4's hover-thrust estimator (MPC_USE_HTE): runs while flying
    in a position mode, from the collective thrust and the measured vertical acceleration."""

    def __init__(self, initial: float, tau_s: float = 2.0) -> None:
        self.value = initial
        self.tau_s = tau_s

    def update(self, thrust_up: float, acc_d: float, vel_d: float, dt: float) -> None:
        if not (_isfinite(thrust_up) and _isfinite(acc_d)) or abs(vel_d) > 2.0 or thrust_up < 0.05:
            return
        denom = GRAVITY_M_S2 - acc_d
        if denom < 2.0:
            return
        meas = thrust_up * GRAVITY_M_S2 / denom
        self.value += (dt / self.tau_s) * (meas - self.value)
        self.value = min(0.9, max(0.1, self.value))
