"""SIH ground truth from a running PX4 SITL instance (UDP 19410+N), on PX4's own clock.

PX4 sends HIL_STATE_QUATERNION (the simulated vehicle's true state: attitude, lat/lon/alt,
velocity) and HIL_ACTUATOR_CONTROLS (whose ``time_usec`` is PX4's simulation time;
HIL_STATE_QUATERNION's own ``time_usec`` is 0 on this link) plus a 1 Hz HEARTBEAT carrying the
mode PX4 reports. Position is converted to NED metres about a reference point with PX4's own
azimuthal-equidistant map projection (``lib/geo``: ``MapProjection::project``), so it is
comparable with PX4's local frame.

Times are PX4 simulation seconds: PX4 SITL's clock runs at ~0.99 of the host's, so a wait
judged in sim time does not fail when the host is slow.
"""

from __future__ import annotations

import math
import socket
import threading
import time
from dataclasses import dataclass
from typing import Callable, Iterator

from pymavlink.dialects.v20 import common as mavlink

EARTH_RADIUS_M = 6371000.0  # PX4's CONSTANTS_RADIUS_OF_EARTH

# HEARTBEAT.custom_mode = main_mode << 16 | sub_mode << 24 (PX4's px4_custom_mode)
_MAIN = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED",
         8: "RATTITUDE"}
_AUTO_SUB = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND",
             8: "FOLLOW_TARGET", 9: "PRECLAND"}


def px4_mode_name(custom_mode: int) -> str:
    """'OFFBOARD', 'POSCTL', 'AUTO_LOITER' (Hold), 'AUTO_LAND', ... from HEARTBEAT.custom_mode."""
    main = (custom_mode >> 16) & 0xFF
    sub = (custom_mode >> 24) & 0xFF
    name = _MAIN.get(main, f"MAIN_{main}")
    if main == 4:
        return f"AUTO_{_AUTO_SUB.get(sub, sub)}"
    return name


@dataclass(frozen=True)
class GeoRef:
    """Reference point of the map projection (degrees, metres AMSL)."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    def project(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        """(north, east, down) metres of a point about this reference (PX4's MapProjection)."""
        ref_lat = math.radians(self.lat_deg)
        ref_lon = math.radians(self.lon_deg)
        lat = math.radians(lat_deg)
        lon = math.radians(lon_deg)
        sin_lat, cos_lat = math.sin(lat), math.cos(lat)
        cos_d_lon = math.cos(lon - ref_lon)
        arg = math.sin(ref_lat) * sin_lat + math.cos(ref_lat) * cos_lat * cos_d_lon
        arg = min(1.0, max(-1.0, arg))
        c = math.acos(arg)
        k = 1.0 if abs(c) < 1e-12 else c / math.sin(c)
        north = k * (math.cos(ref_lat) * sin_lat - math.sin(ref_lat) * cos_lat * cos_d_lon) * EARTH_RADIUS_M
        east = k * cos_lat * math.sin(lon - ref_lon) * EARTH_RADIUS_M
        return north, east, -(alt_m - self.alt_m)


@dataclass(frozen=True)
class Truth:
    """One ground-truth sample. ``pos_ned`` is about the reader's reference (NaN before one)."""

    t_s: float                       # PX4 simulation time of the sample
    host_t_s: float                  # host monotonic time it arrived
    lat_deg: float
    lon_deg: float
    alt_m: float
    pos_ned: tuple[float, float, float]
    vel_ned: tuple[float, float, float]
    q_ned_frd: tuple[float, float, float, float]  # w, x, y, z
    rates_frd: tuple[float, float, float]
    mode: str                        # PX4's reported mode (last HEARTBEAT), '' before one
    armed: bool

    @property
    def euler_deg(self) -> tuple[float, float, float]:
        w, x, y, z = self.q_ned_frd
        roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        return math.degrees(roll), math.degrees(pitch), math.degrees(yaw)

    @property
    def tilt_deg(self) -> float:
        w, x, y, z = self.q_ned_frd
        return math.degrees(math.acos(max(-1.0, min(1.0, 1 - 2 * (x * x + y * y)))))


class GroundTruthError(RuntimeError):
    pass


class GroundTruth:
    """Reads one PX4 instance's SIH link on a background thread.

    ``latest()`` is the newest sample; ``record()`` collects every sample while it is open;
    ``wait_for(pred, sim_timeout_s)`` polls until ``pred(truth)``, judged on PX4's clock.
    The reference of ``pos_ned`` is the first sample's position unless ``set_reference`` moves it
    (e.g. to the take-off point)."""

    def __init__(self, port: int, on_error: Callable[[], str] = lambda: "") -> None:
        self.port = port
        self._on_error = on_error
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("127.0.0.1", port))
        self._sock.settimeout(0.2)
        self._mav = mavlink.MAVLink(None)
        self._mav.robust_parsing = True
        self._lock = threading.Lock()
        self._ref: GeoRef | None = None
        self._latest: Truth | None = None
        self._sim_t_s = math.nan       # last HIL_ACTUATOR_CONTROLS time
        self._sim_host_t = math.nan    # host time it arrived
        self._mode = ""
        self._armed = False
        self._recorders: list[list[Truth]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"px4-truth-{port}", daemon=True)
        self._thread.start()

    # -- reading -----------------------------------------------------------------------------
    def _sim_now(self, host_t: float) -> float:
        # HIL_ACTUATOR_CONTROLS comes at 200 Hz; advance by the host time since (<= 10 ms).
        if math.isnan(self._sim_t_s):
            return math.nan
        return self._sim_t_s + min(max(host_t - self._sim_host_t, 0.0), 0.01)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, _ = self._sock.recvfrom(65536)
            except socket.timeout:
                continue
            except OSError:
                return
            host_t = time.monotonic()
            try:
                msgs = self._mav.parse_buffer(data) or []
            except Exception:  # a corrupt datagram is dropped, the stream goes on
                continue
            for msg in msgs:
                kind = msg.get_type()
                if kind == "HIL_ACTUATOR_CONTROLS":
                    self._sim_t_s = msg.time_usec * 1e-6
                    self._sim_host_t = host_t
                elif kind == "HEARTBEAT" and msg.autopilot == mavlink.MAV_AUTOPILOT_PX4:
                    self._mode = px4_mode_name(msg.custom_mode)
                    self._armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                elif kind == "HIL_STATE_QUATERNION":
                    self._on_state(msg, host_t)

    def _on_state(self, msg: mavlink.MAVLink_hil_state_quaternion_message, host_t: float) -> None:
        lat, lon, alt = msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3
        with self._lock:
            if self._ref is None:
                self._ref = GeoRef(lat, lon, alt)
            pos = self._ref.project(lat, lon, alt)
            tr = Truth(
                t_s=self._sim_now(host_t), host_t_s=host_t, lat_deg=lat, lon_deg=lon, alt_m=alt,
                pos_ned=pos, vel_ned=(msg.vx * 0.01, msg.vy * 0.01, msg.vz * 0.01),
                q_ned_frd=tuple(float(v) for v in msg.attitude_quaternion),  # type: ignore[arg-type]
                rates_frd=(msg.rollspeed, msg.pitchspeed, msg.yawspeed),
                mode=self._mode, armed=self._armed)
            self._latest = tr
            for rec in self._recorders:
                rec.append(tr)

    def latest(self) -> Truth | None:
        return self._latest

    def truth(self, timeout_s: float = 20.0) -> Truth:
        """The newest sample; waits (wall time, bounded) for the first one."""
        deadline = time.monotonic() + timeout_s
        while self._latest is None or math.isnan(self._latest.t_s):
            if time.monotonic() > deadline:
                raise GroundTruthError(f"no ground truth on udp {self.port} within {timeout_s} s{self._on_error()}")
            time.sleep(0.02)
        return self._latest

    @property
    def reference(self) -> GeoRef | None:
        return self._ref

    def set_reference(self, ref: GeoRef | None = None) -> GeoRef:
        """Move the NED origin to ``ref`` (default: where the vehicle is now)."""
        if ref is None:
            t = self.truth()
            ref = GeoRef(t.lat_deg, t.lon_deg, t.alt_m)
        with self._lock:
            self._ref = ref
        return ref

    class _Recording:
        def __init__(self, owner: "GroundTruth") -> None:
            self.samples: list[Truth] = []
            self._owner = owner

        def __enter__(self) -> list[Truth]:
            with self._owner._lock:
                self._owner._recorders.append(self.samples)
            return self.samples

        def __exit__(self, *exc: object) -> None:
            with self._owner._lock:
                self._owner._recorders.remove(self.samples)

    def record(self) -> "GroundTruth._Recording":
        """``with gt.record() as samples:`` collects every sample while open."""
        return GroundTruth._Recording(self)

    def wait_for(self, pred: Callable[[Truth], bool], sim_timeout_s: float, what: str = "condition",
                 poll_s: float = 0.02) -> Truth:
        """Poll until ``pred(truth)``; give up after ``sim_timeout_s`` of PX4's simulation time
        (or 3x that + 30 s of wall time, should PX4's clock stop)."""
        t0 = self.truth()
        deadline_sim = t0.t_s + sim_timeout_s
        deadline_wall = time.monotonic() + 3.0 * sim_timeout_s + 30.0
        tr = t0
        while True:
            if pred(tr):
                return tr
            if tr.t_s > deadline_sim or time.monotonic() > deadline_wall:
                raise GroundTruthError(
                    f"{what}: not within {sim_timeout_s} s of PX4 time; last truth: mode={tr.mode} "
                    f"armed={tr.armed} pos_ned={[round(v, 2) for v in tr.pos_ned]} t_s={tr.t_s:.2f}"
                    f"{self._on_error()}")
            time.sleep(poll_s)
            tr = self.truth()

    def sleep_sim(self, seconds: float) -> Truth:
        """Wait for ``seconds`` of PX4 simulation time."""
        t0 = self.truth().t_s
        return self.wait_for(lambda t: t.t_s >= t0 + seconds, sim_timeout_s=seconds + 1.0,
                             what=f"sleep {seconds} s")

    def samples_between(self, samples: list[Truth], t0_s: float, t1_s: float) -> Iterator[Truth]:
        return (s for s in samples if t0_s <= s.t_s <= t1_s)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._sock.close()

    def __enter__(self) -> "GroundTruth":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
