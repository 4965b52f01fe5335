"""Small vector math of the law (PX4's ControlMath), on plain float tuples.

3-vectors are tuples ``(x, y, z)`` of floats internally: numpy's per-call overhead on 3-element
arrays is larger than the arithmetic, and the whole update must stay well under 100 us.
Frames: NED world, FRD body. Thrust vectors are normalised (hover ~ MPC_THR_HOVER) and point
where the force points, so "up" is negative z. Nothing here keeps state.
"""

from __future__ import annotations

import math

G = 9.80665  # CONSTANTS_ONE_G
_EPS = 1.1920929e-07  # FLT_EPSILON, kept so corner cases switch where PX4's do
_TWO_PI = 2.0 * math.pi

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
isfinite = math.isfinite


def clamp(v: float, lo: float, hi: float) -> float:
    """PX4's math::constrain: lo wins when lo > hi (the takeoff ramp relies on that)."""
    return lo if v < lo else (hi if v > hi else v)


def wrap_pi(a: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    if -math.pi <= a < math.pi:
        return a
    return (a + math.pi) % _TWO_PI - math.pi


def finite3(v: Vec3) -> bool:
    return isfinite(v[0]) and isfinite(v[1]) and isfinite(v[2])


def nan_to_zero(v: Vec3) -> Vec3:
    return (v[0] if isfinite(v[0]) else 0.0, v[1] if isfinite(v[1]) else 0.0, v[2] if isfinite(v[2]) else 0.0)


def add_if_not_nan(sp: Vec3, add: Vec3) -> Vec3:
    """PX4 addIfNotNan: a NaN setpoint axis takes the feedback; a NaN feedback axis adds nothing.

    (feed-forward + feedback only where both are finite; where the feed-forward is NaN the
    feedback alone, which may itself be NaN = axis not controlled at this level.)
    """
    s0, s1, s2 = sp
    a0, a1, a2 = add
    # unrolled on purpose: this runs several times per tick
    return (
        (s0 + a0 if isfinite(a0) else s0) if isfinite(s0) else a0,
        (s1 + a1 if isfinite(a1) else s1) if isfinite(s1) else a1,
        (s2 + a2 if isfinite(a2) else s2) if isfinite(s2) else a2,
    )


# --- stick shaping -------------------------------------------------------------------------
def deadzone(v: float, dz: float) -> float:
    """Zero inside +/-dz, then rescaled so that +/-1 still maps to +/-1 (PX4 math::deadzone)."""
    v = clamp(v, -1.0, 1.0)
    if abs(v) <= dz:
        return 0.0
    return (v - math.copysign(dz, v)) / (1.0 - dz)


def expo(v: float, e: float) -> float:
    """PX4 math::expo: (1-e) v + e v^3, soft around centre, full deflection unchanged."""
    v = clamp(v, -1.0, 1.0)
    return (1.0 - e) * v + e * v * v * v


def expo_deadzone(v: float, e: float, dz: float) -> float:
    d = deadzone(v, dz)  # already within [-1, 1]
    return (1.0 - e) * d + e * d * d * d


# --- velocity limiting ---------------------------------------------------------------------
def constrain_xy(v0: tuple[float, float], v1: tuple[float, float], vmax: float) -> tuple[float, float]:
    """|v0 + v1| <= vmax keeping v0 (the P part) first, then as much of v1 (feed-forward) as fits.

    PX4 ControlMath::constrainXY: solve |v0 + s*u1| = vmax for s >= 0.
    """
    sx, sy = v0[0] + v1[0], v0[1] + v1[1]
    if math.hypot(sx, sy) <= vmax:
        return (sx, sy)
    n0 = math.hypot(v0[0], v0[1])
    if n0 >= vmax:
        return (v0[0] / n0 * vmax, v0[1] / n0 * vmax)
    if math.hypot(v1[0] - v0[0], v1[1] - v0[1]) < 0.001:
        return (v0[0] / n0 * vmax, v0[1] / n0 * vmax)
    n1 = math.hypot(v1[0], v1[1])
    if n0 < 0.001:
        return (v1[0] / n1 * vmax, v1[1] / n1 * vmax)
    ux, uy = v1[0] / n1, v1[1] / n1
    m = ux * v0[0] + uy * v0[1]
    c = v0[0] * v0[0] + v0[1] * v0[1] - vmax * vmax
    s = -m + math.sqrt(m * m - c)
    return (v0[0] + ux * s, v0[1] + uy * s)


# --- acceleration -> thrust ----------------------------------------------------------------
def limit_tilt(bz: Vec3, max_angle: float) -> Vec3:
    """Rotate the unit body-z vector towards world down (0, 0, 1) so its tilt <= max_angle."""
    dot = clamp(bz[2], -1.0, 1.0)
    angle = math.acos(dot)
    if angle <= max_angle:
        return bz
    rx, ry = bz[0], bz[1]  # rejection from world z
    n = math.hypot(rx, ry)
    if n * n < _EPS:
        rx, ry, n = 1.0, 0.0, 1.0
    s = math.sin(max_angle) / n
    return (s * rx, s * ry, math.cos(max_angle))


def acc_to_thrust(acc: Vec3, hover_thrust: float, tilt_max: float, thr_min: float) -> Vec3:
    """PX4 _accelerationControl: acceleration setpoint (NED, m/s^2) -> normalised thrust vector.

    Body z from (-ax, -ay, g) assumes gravity is what the vertical thrust carries; the tilt is
    limited; the vertical thrust scales with the hover thrust (T_z = az*h/g - h) and is
    projected onto the body axis (the seed's "tilt compensation"); never less than thr_min
    upwards, which is also "never a downward thrust".
    """
    bx, by, bz_ = -acc[0], -acc[1], G
    n = math.sqrt(bx * bx + by * by + bz_ * bz_)
    bz = limit_tilt((bx / n, by / n, bz_ / n), tilt_max)
    collective = acc[2] * (hover_thrust / G) - hover_thrust
    collective /= bz[2]
    collective = min(collective, -thr_min)
    return (bz[0] * collective, bz[1] * collective, bz[2] * collective)


def thrust_priority(
    thr: Vec3, thr_max: float, xy_margin: float, tilt_max: float = math.pi / 2, thr_min: float = 0.0
) -> Vec3:
    """Vertical thrust first, but keep a horizontal margin (MPC_THR_XY_MARG) for steering.

    PX4 keeps the margin even when that shortens the vertical part, which can tilt the vector
    past the tilt limit, or (margin close to MPC_THR_MAX) push the vertical part under
    MPC_THR_MIN; we also cap |xy| at |z| tan(tilt_max) and never trade the vertical part below
    thr_min, so both bounds always hold.
    """
    nxy = math.hypot(thr[0], thr[1])
    tmax2 = thr_max * thr_max
    alloc_xy = min(nxy, xy_margin)
    tz = max(thr[2], -math.sqrt(max(tmax2 - alloc_xy * alloc_xy, thr_min * thr_min)))
    rem = tmax2 - tz * tz
    max_xy = math.sqrt(rem) if rem > 0.0 else 0.0
    if tilt_max < math.pi / 2:
        max_xy = min(max_xy, -tz * math.tan(tilt_max)) if tz < 0.0 else 0.0
    if nxy > max_xy:
        k = max_xy / nxy
        return (thr[0] * k, thr[1] * k, tz)
    return (thr[0], thr[1], tz)


# --- thrust -> attitude --------------------------------------------------------------------
def bodyz_to_dcm(bz: Vec3, yaw: float) -> tuple[Vec3, Vec3, Vec3]:
    """The seed's attitude from thrust: body z along the thrust, x from the yaw direction, y = z x x.

    Returns the columns (x_b, y_b, z_b) of R (body FRD -> NED). A zero vector gives level.
    """
    zx, zy, zz = bz
    n2 = zx * zx + zy * zy + zz * zz
    if n2 < _EPS:
        zx, zy, zz, n2 = 0.0, 0.0, 1.0, 1.0
    n = math.sqrt(n2)
    zx, zy, zz = zx / n, zy / n, zz / n
    # desired heading direction turned by 90 deg (y_C), crossed with z gives x
    cx, cy = -math.sin(yaw), math.cos(yaw)
    xx, xy, xz = cy * zz, -cx * zz, cx * zy - cy * zx
    if zz < 0.0:  # keep the nose to the front while inverted
        xx, xy, xz = -xx, -xy, -xz
    if abs(zz) < 1e-6:  # thrust in the horizontal plane: yaw is meaningless, pick x down
        xx, xy, xz = 0.0, 0.0, 1.0
    nx = math.sqrt(xx * xx + xy * xy + xz * xz)
    xx, xy, xz = xx / nx, xy / nx, xz / nx
    yx, yy, yz = zy * xz - zz * xy, zz * xx - zx * xz, zx * xy - zy * xx
    return (xx, xy, xz), (yx, yy, yz), (zx, zy, zz)


def dcm_to_quat(cx: Vec3, cy: Vec3, cz: Vec3) -> Quat:
    """Rotation matrix given by columns -> unit quaternion (w, x, y, z), w >= 0."""
    r00, r10, r20 = cx
    r01, r11, r21 = cy
    r02, r12, r22 = cz
    tr = r00 + r11 + r22
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        w, x, y, z = 0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s
    elif r00 > r11 and r00 > r22:
        s = math.sqrt(1.0 + r00 - r11 - r22) * 2.0
        w, x, y, z = (r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s
    elif r11 > r22:
        s = math.sqrt(1.0 + r11 - r00 - r22) * 2.0
        w, x, y, z = (r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s
    else:
        s = math.sqrt(1.0 + r22 - r00 - r11) * 2.0
        w, x, y, z = (r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if w < 0.0:
        n = -n
    return (w / n, x / n, y / n, z / n)


def dcm_to_euler(cx: Vec3, cy: Vec3, cz: Vec3) -> Vec3:
    """ZYX Euler (roll, pitch, yaw) of R; for logs and the stick modes, never for control."""
    r20, r21, r22 = cx[2], cy[2], cz[2]
    pitch = math.asin(clamp(-r20, -1.0, 1.0))
    if abs(pitch - math.pi / 2) < 1e-3:
        return (0.0, pitch, math.atan2(cz[1], cz[0]))
    if abs(pitch + math.pi / 2) < 1e-3:
        return (0.0, pitch, math.atan2(-cz[1], -cz[0]))
    return (math.atan2(r21, r22), pitch, math.atan2(cx[1], cx[0]))


def euler_to_dcm(roll: float, pitch: float, yaw: float) -> tuple[Vec3, Vec3, Vec3]:
    """Columns of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cyw, syw = math.cos(yaw), math.sin(yaw)
    col_x = (cyw * cp, syw * cp, -sp)
    col_y = (cyw * sp * sr - syw * cr, syw * sp * sr + cyw * cr, cp * sr)
    col_z = (cyw * sp * cr + syw * sr, syw * sp * cr - cyw * sr, cp * cr)
    return col_x, col_y, col_z


def quat_to_dcm(q: Quat) -> tuple[Vec3, Vec3, Vec3]:
    w, x, y, z = q
    col_x = (1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y))
    col_y = (2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x))
    col_z = (2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y))
    return col_x, col_y, col_z


def yaw_from_quat(q: Quat) -> float:
    w, x, y, z = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def tilt_of_bodyz(bz: Vec3) -> float:
    """Angle between body z and world down."""
    n = math.sqrt(bz[0] * bz[0] + bz[1] * bz[1] + bz[2] * bz[2])
    return math.acos(clamp(bz[2] / n, -1.0, 1.0)) if n > 0.0 else 0.0
