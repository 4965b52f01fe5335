"""MAVLink 2 over UDP for the simulated PX4: transport, stream scheduler, telemetry, commands.

One ``MavlinkLink`` is one PX4 MAVLink instance: the onboard link (PX4 sends to 127.0.0.1:14540
from 14580; companions listen with ``udpin://0.0.0.0:14540``) or the ground-station link (sends to
14550 from 18570). Like PX4, each link streams from boot before any peer speaks, takes the first
peer that speaks as its partner for good (or, with a port given, hears only that port), and keeps
its own message rates (SET_MESSAGE_INTERVAL changes only the
link it arrived on).

Encoding and decoding is pymavlink's (generated from the same XML PX4 uses). Every message goes
in its own datagram, from compid 1 of the system id MAV_SYS_ID gives at boot (PX4's default 1;
PX4 SITL instance N is N + 1), as PX4 does; messages addressed to another system are ignored.

Faults are per link (``LinkFaults``): drop everything, add latency, random packet loss, stop the
heartbeat, stop or freeze the position messages.
"""

from __future__ import annotations

import heapq
import math
import random
import socket
import struct
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

import numpy as np
from pymavlink.dialects.v20 import common as mavlink
from pymavlink.generator.mavcrc import x25crc

from daemon.sim import commander as cmdr
from daemon.sim.commander import Commander, Nav, OffboardSetpoint, nav_from_custom
from daemon.sim.params import ParamStore, encode_value

GRAVITY = 9.80665
EARTH_R = 6378137.0

# PX4's default rates on the onboard link (../shared/data/px4-sitl-sih/README.md, 4.5), Hz.
ONBOARD_RATES_HZ: dict[str, float] = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 5.0,
    "EXTENDED_SYS_STATE": 5.0,
    "ATTITUDE": 100.0,
    "ATTITUDE_QUATERNION": 50.0,
    "GLOBAL_POSITION_INT": 50.0,
    "HIGHRES_IMU": 50.0,
    "LOCAL_POSITION_NED": 30.0,
    "ODOMETRY": 30.0,
    "ALTITUDE": 10.0,
    "VFR_HUD": 10.0,
    "ATTITUDE_TARGET": 10.0,
    "GPS_RAW_INT": 8.0,
    "RC_CHANNELS": 20.0,
    "SYSTEM_TIME": 1.0,
    "BATTERY_STATUS": 0.5,
    "HOME_POSITION": 0.5,
}
# The ground-station link carries the same messages at PX4's slower "normal" mode rates.
GCS_RATES_HZ: dict[str, float] = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 1.0,
    "EXTENDED_SYS_STATE": 1.0,
    "ATTITUDE": 20.0,
    "ATTITUDE_QUATERNION": 10.0,
    "GLOBAL_POSITION_INT": 5.0,
    "HIGHRES_IMU": 1.0,
    "LOCAL_POSITION_NED": 1.0,
    "ODOMETRY": 1.0,
    "ALTITUDE": 1.0,
    "VFR_HUD": 4.0,
    "ATTITUDE_TARGET": 2.0,
    "GPS_RAW_INT": 1.0,
    "RC_CHANNELS": 5.0,
    "SYSTEM_TIME": 1.0,
    "BATTERY_STATUS": 0.5,
    "HOME_POSITION": 0.5,
}
POSITION_MESSAGES = ("LOCAL_POSITION_NED", "ODOMETRY", "GLOBAL_POSITION_INT")

MSG_ID = {name: getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in ONBOARD_RATES_HZ}
MSG_ID["AUTOPILOT_VERSION"] = mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
MSG_NAME = {v: k for k, v in MSG_ID.items()}

# SYS_STATUS sensor bits (what MAVSDK's health reads)
S_GYRO = mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
S_ACCEL = mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
S_MAG = mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
S_BARO = mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
S_GPS = mavlink.MAV_SYS_STATUS_SENSOR_GPS
S_RC = mavlink.MAV_SYS_STATUS_SENSOR_RC_RECEIVER
S_MOTORS = mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
S_AHRS = mavlink.MAV_SYS_STATUS_AHRS
S_BATTERY = mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
S_PREARM = mavlink.MAV_SYS_STATUS_PREARM_CHECK  # 0x10000000


# ------------------------------------------------------------------------------ estimate
@dataclass(frozen=True)
class Est:
    """The vehicle's estimate as the wire needs it (one adapter to SimQuad's estimate)."""

    t_s: float
    pos_ned: np.ndarray
    vel_ned: np.ndarray
    q_ned_frd: np.ndarray
    omega_frd: np.ndarray
    pos_valid: bool
    xy_reset_counter: int
    z_reset_counter: int


def _first(obj: Any, names: tuple[str, ...], default: Any) -> Any:
    for n in names:
        if hasattr(obj, n):
            return getattr(obj, n)
    return default


def estimate_of(quad: Any) -> Est:
    e = getattr(quad, "estimate", None)
    if e is None or not hasattr(e, "pos_ned"):
        e = quad.truth  # a vehicle without an estimator publishes its truth
    omega = getattr(e, "omega_frd", None)
    if omega is None:
        omega = quad.truth.omega_frd
    reset = int(_first(e, ("reset_counter",), 0))
    return Est(
        t_s=float(_first(e, ("t_s", "timestamp_s"), 0.0)),
        pos_ned=np.asarray(e.pos_ned, dtype=float),
        vel_ned=np.asarray(e.vel_ned, dtype=float),
        q_ned_frd=np.asarray(e.q_ned_frd, dtype=float),
        omega_frd=np.asarray(omega, dtype=float),
        pos_valid=bool(_first(e, ("pos_valid", "valid", "xy_valid"), True)),
        xy_reset_counter=int(_first(e, ("xy_reset_counter",), reset)),
        z_reset_counter=int(_first(e, ("z_reset_counter",), reset)),
    )


def quat_to_euler(q: np.ndarray) -> tuple[float, float, float]:
    w, x, y, z = (float(v) for v in q)
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def quat_rotate_inv(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate a NED vector into body FRD (q rotates body into NED)."""
    w, x, y, z = (float(a) for a in q)
    r = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])
    return r.T @ v


# ------------------------------------------------------------------------------ vehicle view
class Vehicle(Protocol):
    """What the link reads and calls; daemon.sim.runner.Autopilot implements it."""

    quad: Any
    commander: Commander
    params: ParamStore
    rng: random.Random
    t_s: float
    ref_lat_deg: float
    ref_lon_deg: float
    ref_alt_m: float
    battery_remaining: float  # 0..1
    battery_voltage_v: float

    def est(self) -> Est: ...
    def tr(self) -> Any: ...  # the quad's truth, once per step
    def statustext(self, severity: int, text: str) -> None: ...
    def all_links(self) -> list["MavlinkLink"]: ...
    def manual_control(self, msg: Any) -> None: ...  # MANUAL_CONTROL (a MAVLink joystick)


# ------------------------------------------------------------------------------ faults
@dataclass
class LinkFaults:
    drop: bool = False  # nothing in, nothing out
    delay_s: float = 0.0  # added one-way latency, both directions
    loss_pct: float = 0.0  # random datagram loss, each direction
    # deterministic loss (the fault matrix: an outcome that does not depend on the dice): of every
    # ``loss_of`` consecutive datagrams of one message id, each direction, the first ``loss_drop``
    # are lost; so a stream at f Hz has gaps of exactly (loss_drop + 1) / f s
    loss_drop: int = 0
    loss_of: int = 0
    heartbeats: bool = True  # False: HEARTBEAT not sent (MAVSDK declares loss after 3 s)
    health: bool = True  # False: SYS_STATUS not sent (PX4's health: a peer has none until it comes)
    position_stream: str = "normal"  # "normal" | "stopped" | "frozen"

    def as_dict(self) -> dict[str, Any]:
        return {"drop": self.drop, "delay_s": self.delay_s, "loss_pct": self.loss_pct,
                "loss_pattern": [self.loss_drop, self.loss_of] if self.loss_of else None,
                "heartbeats": self.heartbeats, "health": self.health, "position_stream": self.position_stream}


class _Writer:
    """pymavlink's MAVLink.send() writes to a file; ours hands the datagram to the link."""

    def __init__(self, link: "MavlinkLink") -> None:
        self._link = link

    def write(self, buf: bytes) -> None:
        self._link._emit(bytes(buf))


@dataclass
class _Stream:
    default_interval_s: float | None
    interval_s: float | None
    next_due_s: float = 0.0
    last_est_t_s: float = -math.inf  # estimate streams: the estimate time last sent


# Streams PX4 sends from the estimator's output: its mavlink stream is due every interval but sends
# only when a new estimate has been published since the last message (EKF2: every 8 ms), keeping
# the average rate. So at 50 Hz ODOMETRY leaves 16 and 24 ms apart, at 100 Hz 8 and 16 ms (measured
# on PX4 SITL, ../shared/notes/px4-behaviour.md). A frozen estimate still goes out after this long
# past due (the link faults replay the last message; PX4's estimator never stops publishing).
ESTIMATE_STREAMS = frozenset({"ODOMETRY", "LOCAL_POSITION_NED"})
ESTIMATE_WAIT_MAX_S = 0.010


@dataclass
class LinkStats:
    sent: dict[str, int] = field(default_factory=dict)
    received: dict[str, int] = field(default_factory=dict)
    dropped_out: int = 0
    dropped_in: int = 0
    foreign_in: int = 0  # datagrams from another address than the link's peer: ignored


class MavlinkLink:
    def __init__(self, name: str, bind: tuple[str, int], target: tuple[str, int],
                 rates_hz: dict[str, float], rng: random.Random,
                 clock: Callable[[], float] = time.monotonic, sysid: int = 1, fixed_peer: bool = False) -> None:
        self.name = name
        self.sysid = sysid  # PX4's MAV_SYS_ID (read once at boot)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(bind)
        self.sock.setblocking(False)
        self.bound = self.sock.getsockname()
        self.target = target
        # Who the link talks to. PX4 (mavlink_receiver.cpp) takes the first local sender as its
        # partner, once ("partner IP"), and sends to it from then on. With ``fixed_peer`` (a port
        # given on the command line: the test harness's way) the target is the only peer: a
        # datagram from anywhere else is dropped. Ephemeral ports are reused, and a process that
        # still sends to a dead peer's port (PX4 streaming its GCS link to a closed ground-station
        # socket) must not capture a new simulator bound there: in a CI run one did, and PX4
        # forwarded the simulator's stream to a test's daemon as a second vehicle.
        self.fixed_peer = fixed_peer
        self.peer_learned = fixed_peer
        self.rng = rng
        self.clock = clock
        self.faults = LinkFaults()
        self.stats = LinkStats()
        self.mav = mavlink.MAVLink(_Writer(self), srcSystem=sysid, srcComponent=1)
        self.mav.robust_parsing = True
        self.streams: dict[str, _Stream] = {}
        for msg_name in ONBOARD_RATES_HZ:
            hz = rates_hz.get(msg_name)
            iv = 1.0 / hz if hz else None
            self.streams[msg_name] = _Stream(iv, iv)
        self._delayed_out: list[tuple[float, int, bytes]] = []
        self._delayed_in: list[tuple[float, int, bytes, tuple[str, int]]] = []
        self._seq = 0
        self._pattern_count: dict[tuple[str, int], int] = {}  # (direction, msgid) -> datagrams seen
        self.param_queue: list[int] = []  # indices still to send for PARAM_REQUEST_LIST
        self.frozen: dict[str, Any] = {}  # last position messages, for the "frozen" fault
        self.peer_seen_t: float | None = None

    def close(self) -> None:
        self.sock.close()

    def fileno(self) -> int:
        return self.sock.fileno()

    # -- transport -----------------------------------------------------------------------
    def _pattern_lost(self, buf: bytes, direction: str) -> bool:
        """The deterministic loss pattern, counted per message id (MAVLink v2 or v1 framing)."""
        f = self.faults
        if f.loss_of <= 0 or f.loss_drop <= 0 or len(buf) < 10:
            return False
        msgid = int.from_bytes(buf[7:10], "little") if buf[0] == 0xFD else buf[5]
        key = (direction, msgid)
        k = self._pattern_count.get(key, 0)
        self._pattern_count[key] = k + 1
        return k % f.loss_of < f.loss_drop

    def _emit(self, buf: bytes) -> None:
        f = self.faults
        if f.drop or (f.loss_pct > 0 and self.rng.random() * 100.0 < f.loss_pct) or self._pattern_lost(buf, "out"):
            self.stats.dropped_out += 1
            return
        if f.delay_s > 0:
            self._seq += 1
            heapq.heappush(self._delayed_out, (self.clock() + f.delay_s, self._seq, buf))
            return
        self._sendto(buf)

    def _sendto(self, buf: bytes) -> None:
        try:
            self.sock.sendto(buf, self.target)
        except (BlockingIOError, ConnectionRefusedError, OSError):
            pass  # nobody listening yet (PX4 streams into the void too)

    def send(self, msg: Any) -> None:
        self.mav.send(msg)
        name = msg.get_type()
        self.stats.sent[name] = self.stats.sent.get(name, 0) + 1

    def flush_delayed(self) -> None:
        now = self.clock()
        while self._delayed_out and self._delayed_out[0][0] <= now:
            _, _, buf = heapq.heappop(self._delayed_out)
            self._sendto(buf)

    def receive(self) -> list[Any]:
        """Datagrams waiting on the socket (after faults), decoded."""
        out: list[Any] = []
        now = self.clock()
        while True:
            try:
                data, addr = self.sock.recvfrom(4096)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            f = self.faults
            if f.drop or (f.loss_pct > 0 and self.rng.random() * 100.0 < f.loss_pct) or self._pattern_lost(data, "in"):
                self.stats.dropped_in += 1
                continue
            if f.delay_s > 0:
                self._seq += 1
                heapq.heappush(self._delayed_in, (now + f.delay_s, self._seq, data, addr))
                continue
            out.extend(self._decode(data, addr))
        while self._delayed_in and self._delayed_in[0][0] <= now:
            _, _, data, addr = heapq.heappop(self._delayed_in)
            out.extend(self._decode(data, addr))
        return out

    def _decode(self, data: bytes, addr: tuple[str, int]) -> list[Any]:
        if self.fixed_peer:
            if addr != self.target:
                self.stats.foreign_in += 1
                return []
        elif not self.peer_learned:
            self.target = addr  # PX4's partner: the first peer that spoke, kept from then on
            self.peer_learned = True  # (PX4 still takes in what others send: so does this)
        try:
            msgs = self.mav.parse_buffer(data) or []
        except mavlink.MAVError:
            return []
        for m in msgs:
            name = m.get_type()
            self.stats.received[name] = self.stats.received.get(name, 0) + 1
        return [m for m in msgs if m.get_type() != "BAD_DATA"]

    # -- streams -------------------------------------------------------------------------
    def due(self, t_s: float, est_t_s: float | None = None) -> list[str]:
        """Streams to send now; with ``est_t_s`` (the time of the newest estimate) the estimate
        streams wait, once due, for an estimate newer than the one they last carried."""
        out = []
        for name, st in self.streams.items():
            if st.interval_s is None:
                continue
            if t_s + 1e-9 >= st.next_due_s:
                if est_t_s is not None and name in ESTIMATE_STREAMS:
                    if est_t_s <= st.last_est_t_s and t_s < st.next_due_s + ESTIMATE_WAIT_MAX_S:
                        continue  # no new estimate yet: PX4 sends nothing until there is one
                    st.last_est_t_s = est_t_s
                out.append(name)
                st.next_due_s += st.interval_s
                if st.next_due_s < t_s:  # fell behind (e.g. rate raised): restart the phase
                    st.next_due_s = t_s + st.interval_s
        return out

    def set_interval(self, msg_id: int, interval_us: float, t_s: float) -> int:
        name = MSG_NAME.get(int(msg_id))
        if name is None or name not in self.streams:
            return cmdr.DENIED
        st = self.streams[name]
        if interval_us == 0:
            st.interval_s = st.default_interval_s
        elif interval_us < 0:
            st.interval_s = None
        else:
            st.interval_s = max(0.004, interval_us * 1e-6)  # one sim step is the fastest
        st.next_due_s = t_s
        return cmdr.ACCEPTED

    def interval_us(self, msg_id: int) -> int:
        name = MSG_NAME.get(int(msg_id))
        if name is None or name not in self.streams:
            return 0
        iv = self.streams[name].interval_s
        return -1 if iv is None else int(round(iv * 1e6))


# ------------------------------------------------------------------------------ telemetry
def _lat_lon_alt(v: Vehicle, pos_ned: np.ndarray) -> tuple[int, int, int]:
    lat0 = math.radians(v.ref_lat_deg)
    lat = v.ref_lat_deg + math.degrees(float(pos_ned[0]) / EARTH_R)
    lon = v.ref_lon_deg + math.degrees(float(pos_ned[1]) / (EARTH_R * math.cos(lat0)))
    alt = v.ref_alt_m - float(pos_ned[2])
    return int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000))


def _base_mode(c: Commander) -> int:
    nav = c.nav
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if c.armed:
        base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    if nav.is_manual:
        base |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if nav == Nav.POSCTL:
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    else:
        base |= (mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
                 | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED)
    return base


def build(v: Vehicle, link: MavlinkLink, name: str) -> Any | None:
    """The message ``name`` as PX4 would send it now, or None when PX4 would not send it."""
    t = v.t_s
    mav = link.mav
    c = v.commander
    ms = int(t * 1000)
    us = int(t * 1e6)
    if name == "HEARTBEAT":
        return mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                    _base_mode(c), c.nav.custom_mode, c.system_status(t), 3)
    if name == "SYS_STATUS":
        present = S_GYRO | S_ACCEL | S_MAG | S_BARO | S_GPS | S_MOTORS | S_AHRS | S_BATTERY | S_PREARM
        if v.commander.rc.connected:
            present |= S_RC
        enabled = present
        health = S_GYRO | S_ACCEL | S_MAG | S_BARO | S_MOTORS
        if c.position_valid(t):
            health |= S_GPS | S_AHRS
        if v.commander.rc.active:
            health |= S_RC
        if v.battery_remaining > 0.05:
            health |= S_BATTERY
        if c.ready(t) and not c.armed and not v.commander.battery_dead:
            health |= S_PREARM
        elif c.armed and c.ready(t):
            health |= S_PREARM
        return mav.sys_status_encode(present, enabled, health, 200,
                                     int(v.battery_voltage_v * 1000), -1,
                                     int(round(v.battery_remaining * 100)), 0, 0, 0, 0, 0, 0)
    if name == "EXTENDED_SYS_STATE":
        return mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, c.landed_state(t))
    if name in POSITION_MESSAGES and link.faults.position_stream != "normal":
        if link.faults.position_stream == "stopped":
            return None
        frozen = link.frozen.get(name)
        if frozen is not None:
            return frozen
    e = v.est()
    if name == "ATTITUDE":
        roll, pitch, yaw = quat_to_euler(e.q_ned_frd)
        w = e.omega_frd
        return mav.attitude_encode(ms, roll, pitch, yaw, float(w[0]), float(w[1]), float(w[2]))
    if name == "ATTITUDE_QUATERNION":
        q = e.q_ned_frd
        w = e.omega_frd
        return mav.attitude_quaternion_encode(ms, float(q[0]), float(q[1]), float(q[2]), float(q[3]),
                                              float(w[0]), float(w[1]), float(w[2]), (0, 0, 0, 0))
    if name == "LOCAL_POSITION_NED":
        if t < c.boot.local_position_s or not e.pos_valid:
            return None  # PX4 sends it only while xy and v_xy are valid
        p, vel = e.pos_ned, e.vel_ned
        m = mav.local_position_ned_encode(ms, float(p[0]), float(p[1]), float(p[2]),
                                          float(vel[0]), float(vel[1]), float(vel[2]))
        link.frozen[name] = m
        return m
    if name == "ODOMETRY":
        if t < c.boot.local_position_s:
            return None
        p, vel, q, w = e.pos_ned, e.vel_ned, e.q_ned_frd, e.omega_frd
        nan21 = [math.nan] * 21
        # PX4 v1.16: frame LOCAL_NED, velocity in LOCAL_NED too (child_frame_id says so)
        m = mav.odometry_encode(int(e.t_s * 1e6), mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_NED,
                                float(p[0]), float(p[1]), float(p[2]),
                                [float(q[0]), float(q[1]), float(q[2]), float(q[3])],
                                float(vel[0]), float(vel[1]), float(vel[2]),
                                float(w[0]), float(w[1]), float(w[2]), nan21, nan21,
                                (e.xy_reset_counter + e.z_reset_counter) % 256,
                                mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100 if e.pos_valid else 0)
        link.frozen[name] = m
        return m
    if name == "GLOBAL_POSITION_INT":
        if t < c.boot.armable_s or c.home_ned is None or not e.pos_valid:
            return None  # no vehicle_global_position without a valid estimate
        p, vel = e.pos_ned, e.vel_ned
        lat, lon, alt = _lat_lon_alt(v, p)
        rel = -(float(p[2]) - float(c.home_ned[2]))
        _, _, yaw = quat_to_euler(e.q_ned_frd)
        hdg = int(round(math.degrees(yaw) % 360.0 * 100)) % 36000
        m = mav.global_position_int_encode(ms, lat, lon, alt, int(round(rel * 1000)),
                                           int(round(vel[0] * 100)), int(round(vel[1] * 100)),
                                           int(round(vel[2] * 100)), hdg)
        link.frozen[name] = m
        return m
    if name == "HOME_POSITION":
        if c.home_ned is None:
            return None
        h = c.home_ned
        lat, lon, alt = _lat_lon_alt(v, h)
        return mav.home_position_encode(lat, lon, alt, float(h[0]), float(h[1]), float(h[2]),
                                        [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(c.home_set_t_s * 1e6))
    if name == "ALTITUDE":
        if t < c.boot.local_position_s:
            return None
        d = float(e.pos_ned[2])
        home_d = float(c.home_ned[2]) if c.home_ned is not None else 0.0
        amsl = v.ref_alt_m - d
        return mav.altitude_encode(us, amsl, amsl, -d, -(d - home_d), math.nan, math.nan)
    if name == "VFR_HUD":
        vel = e.vel_ned
        _, _, yaw = quat_to_euler(e.q_ned_frd)
        thrust = float(getattr(v.tr(), "thrust", 0.0) or 0.0)
        return mav.vfr_hud_encode(0.0, float(math.hypot(vel[0], vel[1])),
                                  int(round(math.degrees(yaw) % 360.0)) % 360,
                                  int(round(100 * thrust)), v.ref_alt_m - float(e.pos_ned[2]), -float(vel[2]))
    if name == "ATTITUDE_TARGET":
        sp = getattr(v.quad, "attitude_setpoint", None)
        if sp is None:
            return None
        q, thrust = sp
        rates = getattr(v.quad, "rate_sp", (0.0, 0.0, 0.0))
        return mav.attitude_target_encode(ms, 0, [float(x) for x in q], float(rates[0]), float(rates[1]),
                                          float(rates[2]), float(thrust) if c.armed else 0.0)
    if name == "GPS_RAW_INT":
        if t < c.boot.local_position_s:
            return None
        tr = v.tr()
        lat, lon, alt = _lat_lon_alt(v, tr.pos_ned)
        vel = tr.vel_ned
        fix = 3 if c.position_valid(t) else 0
        cog = int(round(math.degrees(math.atan2(vel[1], vel[0])) % 360.0 * 100)) % 36000
        return mav.gps_raw_int_encode(us, fix, lat, lon, alt, 70, 90,
                                      int(round(math.hypot(vel[0], vel[1]) * 100)), cog, 16)
    if name == "RC_CHANNELS":
        rc = c.rc
        if not rc.active:
            return None  # PX4 only streams RC_CHANNELS while RC input is published
        ch = rc.channels(v.params)
        n = max(0, min(18, v.params.i("RC_CHAN_CNT")))
        ch = [ch[i] if i < n else 65535 for i in range(18)]
        return mav.rc_channels_encode(ms, n, *ch, 255)
    if name == "HIGHRES_IMU":
        tr = v.tr()
        f_body = getattr(tr, "accel_frd", None)  # the specific force an accelerometer reads
        if f_body is None:
            acc_ned = np.asarray(getattr(tr, "acc_ned", np.zeros(3)), dtype=float)
            f_body = quat_rotate_inv(np.asarray(tr.q_ned_frd, dtype=float), acc_ned - np.array([0.0, 0.0, GRAVITY]))
        w = np.asarray(tr.omega_frd, dtype=float)
        r = v.rng
        moving = float(getattr(tr, "thrust", 0.0) or 0.0) > 0.0
        sa = (0.5, 1.7, 1.4) if moving else (0.1, 0.1, 0.1)  # SIH's IMU noise (README section 1)
        sg = (0.14, 0.07, 0.03) if moving else (0.01, 0.01, 0.01)
        mag = quat_rotate_inv(np.asarray(tr.q_ned_frd, dtype=float), np.array([0.21, 0.015, 0.43]))
        press_alt = v.ref_alt_m - float(tr.pos_ned[2])
        press = 1013.25 * (1.0 - 2.25577e-5 * press_alt) ** 5.25588
        return mav.highres_imu_encode(us, f_body[0] + r.gauss(0, sa[0]), f_body[1] + r.gauss(0, sa[1]),
                                      f_body[2] + r.gauss(0, sa[2]), w[0] + r.gauss(0, sg[0]),
                                      w[1] + r.gauss(0, sg[1]), w[2] + r.gauss(0, sg[2]),
                                      mag[0], mag[1], mag[2], press, 0.0, press_alt, 25.0, 0x1FFF, 0)
    if name == "SYSTEM_TIME":
        return mav.system_time_encode(int(time.time() * 1e6), ms)
    if name == "BATTERY_STATUS":
        cell_mv = int(v.battery_voltage_v * 1000 / 4)
        volts = [cell_mv] * 4 + [65535] * 6
        return mav.battery_status_encode(0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO,
                                         32767, volts, -1, -1, -1, int(round(v.battery_remaining * 100)),
                                         0, mavlink.MAV_BATTERY_CHARGE_STATE_OK if v.battery_remaining > 0.15
                                         else mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL)
    if name == "AUTOPILOT_VERSION":
        caps = (mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
        return mav.autopilot_version_encode(caps, 0, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 1)
    return None


def send_due(v: Vehicle, link: MavlinkLink) -> None:
    t = v.t_s
    if t < v.commander.boot.heartbeat_s:
        return  # PX4 is not up yet: nothing on the wire
    for name in link.due(t, v.est().t_s):
        if (name == "HEARTBEAT" and not link.faults.heartbeats) or (name == "SYS_STATUS" and not link.faults.health):
            continue
        m = build(v, link, name)
        if m is not None:
            link.send(m)
    # Parameters requested with PARAM_REQUEST_LIST go out a few per step, like PX4's rate limit.
    for _ in range(min(20, len(link.param_queue))):
        send_param(v, link, link.param_queue.pop(0))


def send_param(v: Vehicle, link: MavlinkLink, index: int) -> None:
    p = v.params.by_index(index)
    if p is None:
        return
    link.send(link.mav.param_value_encode(p.name.encode(), encode_value(p.ptype, p.value),
                                          p.ptype, len(v.params), index))


# ------------------------------------------------------------------------------ incoming
def _ack(link: MavlinkLink, msg: Any, command: int, result: int) -> None:
    link.send(link.mav.command_ack_encode(command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))


def _for_us(msg: Any, sysid: int) -> bool:
    """Addressed to this autopilot (system ``sysid``, component 1) or to everyone. PX4 drops a
    command or setpoint for another system id (mavlink_receiver.cpp: target_system against its
    MAV_SYS_ID); it also drops most COMMAND_LONGs with target_system 0, which the sim still takes."""
    ts = getattr(msg, "target_system", 0)
    tc = getattr(msg, "target_component", 0)
    return ts in (0, sysid) and tc in (0, 1)


def timesync_answer_frame(link: "MavlinkLink", tc1: int, ts1: int) -> bytes:
    """TIMESYNC answer as PX4 sends it: PX4 fills tc1/ts1 of a ``mavlink_timesync_t`` it never
    zeroes, so the target_system/target_component extension bytes carry whatever was on the
    stack: 48 and 0 on PX4 SITL here (2026-12-17, read at the relay: 17-byte payload ending 0x30).
    MAVSDK drops such an answer (target_system is not its own), which is why the daemon measures
    its round trip with PING. pymavlink 2.4.50 has no TIMESYNC extension fields, so the frame is
    built here (MAVLink 2, trailing zero bytes cut, CRC_EXTRA 34)."""
    payload = struct.pack("<qqBB", tc1, ts1, PX4_TIMESYNC_TARGET_GARBAGE, 0).rstrip(b"\0") or b"\0"
    seq = link.mav.seq
    link.mav.seq = (seq + 1) % 256
    hdr = struct.pack("<BBBBBBB", 0xFD, len(payload), 0, 0, seq, link.sysid, 1) + (111).to_bytes(3, "little")
    crc = x25crc(hdr[1:] + payload)
    crc.accumulate(bytes([34]))
    return hdr + payload + struct.pack("<H", crc.crc)


PX4_TIMESYNC_TARGET_GARBAGE = 48  # see timesync_answer_frame


def handle(v: Vehicle, link: MavlinkLink, msg: Any) -> None:
    """React to one received message as PX4 would."""
    if v.t_s < v.commander.boot.heartbeat_s:
        return  # PX4 not up yet
    name = msg.get_type()
    c = v.commander
    t = v.t_s
    if name == "HEARTBEAT":
        link.peer_seen_t = t
    elif name in ("COMMAND_LONG", "COMMAND_INT"):
        if not _for_us(msg, link.sysid):
            return
        _command(v, link, msg)
    elif name == "SET_ATTITUDE_TARGET":
        if not _for_us(msg, link.sysid):
            return
        mask = msg.type_mask
        q = None if mask & 128 else np.array(msg.q, dtype=float)
        if q is not None:
            n = float(np.linalg.norm(q))
            if not math.isfinite(n) or n < 1e-6:
                return  # PX4 drops a setpoint with an invalid quaternion
            q = q / n
        thrust = None if mask & 64 else float(msg.thrust)
        if thrust is not None:
            if not math.isfinite(thrust):
                return
            thrust = min(1.0, max(0.0, thrust))  # PX4 clamps the normalised thrust
        if thrust is None:  # thrust ignored: keep flying the previous one
            thrust = c.sp.thrust if c.sp is not None and c.sp.kind == "attitude" and c.sp.thrust is not None else 0.0
        rates = None
        if mask & 7 != 7:  # some body rate given (an ignored axis flies 0 rate / no feed-forward)
            rates = np.array([0.0 if mask & 1 else msg.body_roll_rate,
                              0.0 if mask & 2 else msg.body_pitch_rate,
                              0.0 if mask & 4 else msg.body_yaw_rate], dtype=float)
            if not np.all(np.isfinite(rates)):
                return
        if q is None and rates is None:
            return
        c.offboard_setpoint(t, OffboardSetpoint("attitude", t, q_ned_frd=q, thrust=thrust, body_rates=rates))
    elif name == "SET_POSITION_TARGET_LOCAL_NED":
        if not _for_us(msg, link.sysid):
            return
        if msg.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED:
            v.statustext(4, f"SET_POSITION_TARGET_LOCAL_NED frame {msg.coordinate_frame} not supported")
            return
        m = msg.type_mask
        nan = math.nan

        def vec(bit: int, a: float, b: float, cc: float) -> np.ndarray:
            return np.array([nan if m & (bit << 0) else a, nan if m & (bit << 1) else b,
                             nan if m & (bit << 2) else cc], dtype=float)

        pos = vec(1, msg.x, msg.y, msg.z)
        vel = vec(8, msg.vx, msg.vy, msg.vz)
        acc = vec(64, msg.afx, msg.afy, msg.afz)
        yaw = nan if m & 1024 else float(msg.yaw)
        yaw_rate = nan if m & 2048 else float(msg.yaw_rate)
        if any(math.isinf(x) for x in (*pos, *vel, *acc, yaw, yaw_rate)):
            return  # PX4 drops a setpoint with infinities
        c.offboard_setpoint(t, OffboardSetpoint("position", t, pos_ned=pos, vel_ned=vel, acc_ned=acc,
                                                yaw_rad=yaw, yaw_rate_rad_s=yaw_rate))
    elif name == "PARAM_REQUEST_LIST":
        if _for_us(msg, link.sysid):
            link.param_queue = list(range(len(v.params)))
    elif name == "PARAM_REQUEST_READ":
        if not _for_us(msg, link.sysid):
            return
        if msg.param_index >= 0:
            send_param(v, link, msg.param_index)
        else:
            pid = msg.param_id
            if pid in v.params:
                send_param(v, link, v.params.index_of(pid))
    elif name == "PARAM_SET":
        if not _for_us(msg, link.sysid):
            return
        p = v.params.set_raw(msg.param_id, msg.param_value)
        if p is not None:
            for lk in v.all_links():  # PX4 announces a change on every link
                send_param(v, lk, v.params.index_of(p.name))
    elif name == "SET_MODE":
        if msg.target_system in (0, link.sysid) and msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            main = (msg.custom_mode >> 16) & 0xFF
            sub = (msg.custom_mode >> 24) & 0xFF
            nav = nav_from_custom(main, sub)
            if nav is not None:
                c.set_mode(t, nav)
    elif name == "TIMESYNC":
        if msg.tc1 == 0:
            link._emit(timesync_answer_frame(link, int(t * 1e9), msg.ts1))
            link.stats.sent["TIMESYNC"] = link.stats.sent.get("TIMESYNC", 0) + 1
    elif name == "PING":
        # PX4's handle_message_ping: a request (target 0/0) goes back unchanged, addressed to its sender
        if msg.target_system == 0 and msg.target_component == 0:
            link.send(link.mav.ping_encode(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()))
    elif name == "MANUAL_CONTROL":
        v.manual_control(msg)
    elif name == "STATUSTEXT" and msg.get_srcComponent() != 1:
        forward(v, link, msg)


def forward(v: Vehicle, link: MavlinkLink, msg: Any) -> None:
    """PX4's MAVLink forwarding (``mavlink start -f``, on every SITL link): a message from
    another component, here a companion's STATUSTEXT, goes out unchanged (its own system and
    component ids) on the other links, but only on those that have heard a peer (PX4's
    component_was_seen for broadcast messages: a ground station that never sent anything gets
    nothing forwarded; measured on PX4 SITL 2026-12-17)."""
    buf = bytes(msg.get_msgbuf())
    for lk in v.all_links():
        if lk is not link and lk.peer_seen_t is not None:
            lk._emit(buf)
            lk.stats.sent[msg.get_type()] = lk.stats.sent.get(msg.get_type(), 0) + 1


def _int(x: float, default: int = 0) -> int:
    """A command parameter as an integer (NaN, as MAVSDK sends for 'unused', -> default)."""
    return int(round(x)) if math.isfinite(x) else default


def _command(v: Vehicle, link: MavlinkLink, msg: Any) -> None:
    try:
        _command_inner(v, link, msg)
    except (ValueError, TypeError) as exc:  # malformed: refuse it, do not go silent
        v.statustext(4, f"command {msg.command} rejected: {exc}"[:50])
        _ack(link, msg, msg.command, cmdr.FAILED)


def _command_inner(v: Vehicle, link: MavlinkLink, msg: Any) -> None:
    c = v.commander
    t = v.t_s
    cmd = msg.command
    p1, p2 = msg.param1, msg.param2
    C = mavlink
    if cmd == C.MAV_CMD_COMPONENT_ARM_DISARM:
        if p1 >= 0.5:
            res = c.arm(t)
        else:
            res = c.disarm(t, force=_int(p2) == 21196)
    elif cmd == C.MAV_CMD_DO_SET_MODE:
        if _int(p1) & C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            nav = nav_from_custom(_int(p2), _int(msg.param3))
            res = cmdr.UNSUPPORTED if nav is None else c.set_mode(t, nav)
        else:
            res = cmdr.UNSUPPORTED
    elif cmd == C.MAV_CMD_NAV_TAKEOFF:
        res = c.takeoff(t)
    elif cmd == C.MAV_CMD_NAV_LAND:
        res = c.land(t)
    elif cmd == C.MAV_CMD_NAV_RETURN_TO_LAUNCH:
        res = c.rtl(t)
    elif cmd == C.MAV_CMD_NAV_LOITER_UNLIM:
        res = c.hold(t)
    elif cmd == C.MAV_CMD_DO_FLIGHTTERMINATION:
        res = c.terminate(t) if p1 > 0.5 else cmdr.ACCEPTED
    elif cmd == C.MAV_CMD_SET_MESSAGE_INTERVAL:
        res = link.set_interval(_int(p1, -1), p2 if math.isfinite(p2) else 0.0, t)
    elif cmd == C.MAV_CMD_GET_MESSAGE_INTERVAL:
        link.send(link.mav.message_interval_encode(_int(p1), link.interval_us(_int(p1))))
        res = cmdr.ACCEPTED
    elif cmd in (C.MAV_CMD_REQUEST_MESSAGE, C.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
        msg_id = C.MAVLINK_MSG_ID_AUTOPILOT_VERSION if cmd == C.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES else _int(p1, -1)
        name = MSG_NAME.get(msg_id)
        m = build(v, link, name) if name else None
        _ack(link, msg, cmd, cmdr.ACCEPTED if m is not None else cmdr.DENIED)
        if m is not None:
            link.send(m)
        return
    else:
        res = cmdr.UNSUPPORTED
    _ack(link, msg, cmd, res)
