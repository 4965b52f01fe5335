"""Pure helpers of the vehicle boundary: decoding raw MAVLink fields, quaternions, RC mapping.

No mavsdk import here, so all of this is unit-tested without a vehicle. Samples arrive on
MAVSDK's callback thread; each topic keeps only its newest sample and the host monotonic time
it arrived (``Latest``), never a queue: a slow consumer must see the present, not a backlog.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

import numpy as np

from daemon.control.types import Mode, Sticks

T = TypeVar("T")

# MAV_FRAME ids in ODOMETRY.child_frame_id meaning "velocity is in the body frame".
_BODY_FRAMES = {8, 12}  # MAV_FRAME_BODY_NED (legacy meaning body), MAV_FRAME_BODY_FRD


class Latest(Generic[T]):
    """The newest sample of one topic and its arrival time (host monotonic, s).

    Written from MAVSDK's callback thread, read from the event loop: the pair is one tuple,
    and rebinding an attribute is atomic under the GIL, so a reader never sees a torn pair.
    """

    __slots__ = ("_pair", "count")

    def __init__(self) -> None:
        self._pair: tuple[T | None, float] = (None, -math.inf)
        self.count = 0

    def put(self, value: T, t_mono: float | None = None) -> None:
        self._pair = (value, time.monotonic() if t_mono is None else t_mono)
        self.count += 1

    def get(self) -> tuple[T | None, float]:
        return self._pair

    def age(self, now_mono: float) -> float:
        return now_mono - self._pair[1]

    def clear(self) -> None:
        self._pair = (None, -math.inf)


_NAN4 = (math.nan,) * 4


def _f(v: Any) -> float:
    """A JSON number, or NaN for null (MAVSDK encodes NaN as null)."""
    return math.nan if v is None else float(v)


@dataclass(frozen=True)
class Odometry:
    """Decoded ODOMETRY (or LOCAL_POSITION_NED): the estimate with its vehicle timestamp."""

    t_s: float  # vehicle time of the estimate
    pos_ned: np.ndarray
    vel_ned: np.ndarray
    q_ned_frd: np.ndarray | None  # None: the message carries no attitude
    reset_counter: int
    quality: int = -1  # ODOMETRY.quality: 0 = invalid/unknown, -1 = failed, 1..100 = ok


def put_estimate(latest: Latest[Odometry], od: Odometry, t_mono: float | None = None) -> bool:
    """Store a position estimate unless it repeats the vehicle timestamp of the one stored.

    A repeat (same vehicle time: a frozen estimator or a link replaying its last message) is
    not new information, so it must not refresh the arrival time: the sample then ages, and the
    position_stale failsafe sees a frozen stream as stale although messages keep arriving. A
    timestamp going backwards is taken (the vehicle rebooted), and so is a NaN one (no time to
    compare). Returns False for a repeat.
    """
    prev, _ = latest.get()
    if prev is not None and od.t_s == prev.t_s:
        return False
    latest.put(od, t_mono)
    return True


def health_reported(health: Any) -> bool:
    """Has PX4 reported its health since we connected? MAVSDK publishes its Health on every
    HEARTBEAT, with every flag False until the first SYS_STATUS has been processed (in standby
    that comes at 1 Hz), so "not armable" alone cannot tell "PX4 says no" from "PX4 has not said
    yet". A SYS_STATUS sets the sensor flags from the sensors PX4 has (a gyro and an accelerometer
    on every PX4 that flies) and the pre-arm bit: all of them False means no report yet."""
    if health is None:
        return False
    flags = ("is_gyrometer_calibration_ok", "is_accelerometer_calibration_ok", "is_magnetometer_calibration_ok", "is_armable")
    return any(bool(getattr(health, f, False)) for f in flags)


def fast_interval(dt_s: float, rate_hz: float) -> bool:
    """Whether two consecutive position samples ``dt_s`` apart (vehicle time) show the control-rate
    stream rather than the standby one (a few Hz). Up to two control periods, for a missed sample;
    at least 30 ms, because EKF2 makes an estimate every 8 ms (250 Hz asked for gives 125 Hz, and
    50 Hz gives 16/24 ms intervals); at most 150 ms, below any standby interval."""
    return 0.0 < dt_s <= min(0.15, max(2.0 / rate_hz, 0.03))


def rotate_frd_to_ned(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    r = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    return r @ v


def _odometry(t_s: float, pos_ned: np.ndarray, vel_ned: np.ndarray, q_ned_frd: np.ndarray | None, reset_counter: int,
              quality: int) -> Odometry:
    """``Odometry(...)`` without the frozen dataclass ``__init__`` (once per sample, on MAVSDK's
    callback thread); an ordinary, equal-comparing Odometry."""
    od = object.__new__(Odometry)
    od.__dict__.update(t_s=t_s, pos_ned=pos_ned, vel_ned=vel_ned, q_ned_frd=q_ned_frd, reset_counter=reset_counter, quality=quality)
    return od


def decode_odometry(fields: dict[str, Any]) -> Odometry:
    # Plain floats until the end: this runs for every ODOMETRY (100+ a second, on MAVSDK's
    # callback thread holding the GIL), and numpy's per-call overhead dominates on 4-vectors.
    get = fields.get
    ql = [_f(c) for c in get("q", _NAN4)]
    q_ok = False
    if len(ql) == 4:
        w, x, y, z = ql
        q_ok = math.isfinite(w) and math.isfinite(x) and math.isfinite(y) and math.isfinite(z)
    q = np.array(ql, dtype=float)
    vel = np.array((_f(get("vx")), _f(get("vy")), _f(get("vz"))))
    if int(get("child_frame_id", 0)) in _BODY_FRAMES and q_ok:
        vel = rotate_frd_to_ned(q, vel)
    unit = q_ok and abs(math.sqrt(w * w + x * x + y * y + z * z) - 1.0) < 0.1
    quality = get("quality")
    return _odometry(
        _f(get("time_usec")) * 1e-6,
        np.array((_f(get("x")), _f(get("y")), _f(get("z")))),
        vel,
        q if unit else None,
        int(get("reset_counter", 0) or 0),
        int(quality) if quality is not None else -1,
    )


def decode_local_position_ned(fields: dict[str, Any]) -> Odometry:
    return Odometry(
        t_s=_f(fields.get("time_boot_ms")) * 1e-3,
        pos_ned=np.array([_f(fields.get("x")), _f(fields.get("y")), _f(fields.get("z"))]),
        vel_ned=np.array([_f(fields.get("vx")), _f(fields.get("vy")), _f(fields.get("vz"))]),
        q_ned_frd=None,
        reset_counter=0,
    )


def unit_quaternion(q: Any) -> np.ndarray | None:
    """q (w, x, y, z) normalised, or None unless it is finite with a norm near 1 (a rotation)."""
    if q is None:
        return None
    # plain floats: once per tick, and numpy's per-call cost dominates on a 4-vector
    try:
        a, b, c, d = q.tolist() if isinstance(q, np.ndarray) else q
        w, x, y, z = float(a), float(b), float(c), float(d)
    except (TypeError, ValueError):
        return None  # not four numbers
    n = math.sqrt(w * w + x * x + y * y + z * z)
    # a non-finite component makes n non-finite, and abs(nan - 1) > 0.05 is False: test both
    if not math.isfinite(n) or abs(n - 1.0) > 0.05:
        return None
    return np.array((w / n, x / n, y / n, z / n))


def floats(a: Any) -> list[float]:
    """A vector as a list of Python floats: ``tolist()`` for a float64 array (arithmetic on the
    numpy scalars that unpacking an array gives is several times slower than on floats)."""
    if type(a) is np.ndarray and a.dtype == np.float64:
        return a.tolist()
    return [float(x) for x in a]


def yaw_of(q: np.ndarray) -> float:
    w, x, y, z = floats(q)
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def tilt_deg_of(q: np.ndarray) -> float:
    """Angle between body z and NED down, degrees."""
    w, x, y, z = floats(q)
    c = 1 - 2 * (x * x + y * y)  # (R e_z) . e_z
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def euler_deg(roll_rad: float, pitch_rad: float, yaw_rad: float) -> tuple[float, float, float]:
    return math.degrees(roll_rad), math.degrees(pitch_rad), math.degrees(yaw_rad)


# ---- RC ----
@dataclass(frozen=True)
class RcMap:
    """1-based channel numbers (0 = not mapped), like PX4's RC_MAP_* parameters."""

    roll: int = 0
    pitch: int = 0
    yaw: int = 0
    throttle: int = 0
    mode_switch: int = 0
    # mode-switch PWM thresholds: below low -> modes[0], below high -> modes[1], else modes[2]
    switch_low_us: int = 1333
    switch_high_us: int = 1666
    switch_modes: tuple[Mode, Mode, Mode] = (Mode.POSCTL, Mode.ALTCTL, Mode.OFFBOARD)
    pwm_min_us: int = 1000
    pwm_max_us: int = 2000

    @property
    def sticks_mapped(self) -> bool:
        return all((self.roll, self.pitch, self.yaw, self.throttle))


def rc_map_from_params(values: dict[str, float], base: RcMap | None = None) -> RcMap:
    """RC_MAP_ROLL/PITCH/YAW/THROTTLE from the vehicle (0 = unmapped). The mode switch is not
    taken from RC_MAP_FLTMODE: that channel switches PX4's own modes; ours is configured."""
    base = base or RcMap()

    def ch(name: str, old: int) -> int:
        v = values.get(name)
        return int(v) if v is not None and 0 < int(v) <= 18 else old

    return RcMap(
        roll=ch("RC_MAP_ROLL", base.roll),
        pitch=ch("RC_MAP_PITCH", base.pitch),
        yaw=ch("RC_MAP_YAW", base.yaw),
        throttle=ch("RC_MAP_THROTTLE", base.throttle),
        mode_switch=base.mode_switch,
        switch_low_us=base.switch_low_us,
        switch_high_us=base.switch_high_us,
        switch_modes=base.switch_modes,
        pwm_min_us=base.pwm_min_us,
        pwm_max_us=base.pwm_max_us,
    )


def _chan(fields: dict[str, Any], n: int) -> int | None:
    if n <= 0:
        return None
    v = fields.get(f"chan{n}_raw")
    if v is None or v in (0, 65535) or n > int(fields.get("chancount", 18) or 0):
        return None
    return int(v)


def sticks_from_rc(fields: dict[str, Any], rc: RcMap) -> Sticks | None:
    """RC_CHANNELS -> Sticks (roll/pitch/yaw -1..1, throttle 0..1), None when not all mapped."""
    raw = [_chan(fields, c) for c in (rc.roll, rc.pitch, rc.yaw, rc.throttle)]
    if any(r is None for r in raw):
        return None
    span = (rc.pwm_max_us - rc.pwm_min_us) / 2.0
    mid = (rc.pwm_max_us + rc.pwm_min_us) / 2.0

    def sym(us: int) -> float:
        return max(-1.0, min(1.0, (us - mid) / span))

    r, p, y, t = raw  # type: ignore[misc]
    # RC pitch stick forward (high PWM) = nose down = move north; Sticks.pitch follows PX4's
    # manual_control_setpoint convention (positive = forward).
    return Sticks(roll=sym(r), pitch=sym(p), yaw=sym(y), throttle=max(0.0, min(1.0, (t - rc.pwm_min_us) / (2 * span))))


def mode_from_rc(fields: dict[str, Any], rc: RcMap) -> Mode | None:
    us = _chan(fields, rc.mode_switch)
    if us is None:
        return None
    if us < rc.switch_low_us:
        return rc.switch_modes[0]
    if us < rc.switch_high_us:
        return rc.switch_modes[1]
    return rc.switch_modes[2]


@dataclass(frozen=True)
class Snapshot:
    """Everything the control task needs from the vehicle at one instant (host monotonic)."""

    now_mono: float
    connected: bool
    odom: Odometry | None
    odom_age_s: float
    q_ned_frd: np.ndarray | None
    att_t_s: float
    att_age_s: float
    armed: bool
    flight_mode: str
    landed_state: str
    healthy: bool
    health_known: bool
    battery_pct: float
    rc_available: bool
    rc_lost_for_s: float
    rc_fields: dict[str, Any] | None
    link_age_s: float
    link_rtt_s: float = math.nan  # least of the last PING round trips (NaN: not measured lately)
    armable: bool = True  # MAVSDK health.is_armable (PX4's pre-arm checks pass)
    home_ok: bool = True  # MAVSDK health.is_home_position_ok
    vehicle_conflict: bool = False  # a second autopilot with our system id heard lately (Vehicle.clock_conflict)
    extra: dict[str, Any] = field(default_factory=dict)


_SNAPSHOT_FIELDS = frozenset(Snapshot.__dataclass_fields__)


def make_snapshot(**values: Any) -> Snapshot:
    """``Snapshot(**values)`` without the frozen dataclass ``__init__`` (21
    ``object.__setattr__`` calls, once per tick); missing fields take their defaults (``extra``
    a new dict), an unknown field is an error. An ordinary, equal-comparing Snapshot."""
    if not _SNAPSHOT_REQUIRED <= values.keys() <= _SNAPSHOT_FIELDS:
        raise TypeError(f"Snapshot: unknown field(s) {sorted(values.keys() - _SNAPSHOT_FIELDS)}, "
                        f"missing {sorted(_SNAPSHOT_REQUIRED - values.keys())}")
    snap = object.__new__(Snapshot)
    d = snap.__dict__
    d.update(_SNAPSHOT_DEFAULTS)
    d["extra"] = {}
    d.update(values)
    return snap


_SNAPSHOT_DEFAULTS = {k: f.default for k, f in Snapshot.__dataclass_fields__.items() if f.default is not dataclasses.MISSING}
_SNAPSHOT_REQUIRED = frozenset(k for k, f in Snapshot.__dataclass_fields__.items()
                               if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING)
