"""The one place that talks to MAVSDK (mavsdk 4.1, the native ctypes binding).

Design, from the measured facts in ../shared/notes/mavsdk-4.1.md:

- We use the binding's synchronous plugins with their callbacks directly instead of its asyncio
  wrappers: those feed every sample through an unbounded asyncio.Queue (a stall leaves a
  backlog of stale samples) and run every call, setpoints included, on the default thread pool
  that timed-out commands also occupy. Here every topic callback overwrites a ``Latest`` slot
  (newest value + arrival time) and nothing queues.
- Setpoints: ``Offboard.set_attitude`` only queues a message in C (about 2 us, GIL released),
  so ``send_attitude`` calls it straight from the event-loop thread: no pool, nothing a command
  can delay. ``bench/setpoint_latency.py`` measures it.
- Commands (hold, land, arm, offboard start/stop, mode) use the binding's ``*_async`` calls
  whose result arrives on MAVSDK's callback thread; each has its own timeout and they run one
  at a time (an asyncio lock). Failsafe commands do not wait for that lock. Parameter reads are
  blocking in the binding and go to a dedicated single thread, never the default pool.
- Connection: wait for an autopilot with backoff; MAVSDK declares a disconnect 3 s after the
  last HEARTBEAT. We also time the heartbeat ourselves (``link_age_s``). Requested rates are
  lost on reconnect, so they are requested again on every connect.
- ``action.arm()`` can abort the process in MISSION/RTL: ``arm`` refuses in those modes.
  ``arm_force()`` is a forced disarm (kill): never called.
"""

from __future__ import annotations

import asyncio
import collections
import dataclasses
import json
import queue
import math
import re
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
import structlog

from mavsdk.component_type import ComponentType
from mavsdk.mavsdk import Configuration, Mavsdk
from mavsdk.plugins.action import Action
from mavsdk.plugins.events import Events
from mavsdk.plugins.mavlink_direct import MavlinkDirect, MavlinkMessage
from mavsdk.plugins.offboard import Attitude, Offboard, OffboardError
from mavsdk.plugins.param import Param, ParamError
from mavsdk.plugins.server_utility import ServerUtility, StatusTextType
from mavsdk.plugins.telemetry import Telemetry

from daemon.vehicle import telemetry as tm

log = structlog.get_logger("offboardd.vehicle")
_mavsdk_log = structlog.get_logger("mavsdk")


def _route_mavsdk_log() -> None:
    """MAVSDK prints to stdout by default; send its warnings and errors through structlog.

    One level down from MAVSDK's own: its warnings are the library's diagnostics (e.g. "Unexpected
    component ID 0" from component-metadata discovery on every connect), not events of the flight.
    What matters to the operator (a failsafe, a refusal) is logged by the daemon itself at
    warning, so ``journalctl -p warning`` stays a list of those; MAVSDK's errors still show there."""
    from mavsdk.logging import LogLevel, log_subscribe

    def on_log(level: Any, message: str, file: str | None, line: int) -> bool:
        if level >= LogLevel.WARN:
            emit = _mavsdk_log.warning if level >= LogLevel.ERROR else _mavsdk_log.info
            emit("mavsdk_log", mavsdk_level="error" if level >= LogLevel.ERROR else "warn",
                 message=message, where=f"{file}:{line}")
        return True  # suppress the default print

    log_subscribe(on_log)

# PX4 custom_mode -> the flight-mode names MAVSDK uses (telemetry.FlightMode member names).
_MAIN = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED", 8: "RATTITUDE"}
_AUTO = {1: "READY", 2: "TAKEOFF", 3: "HOLD", 4: "MISSION", 5: "RETURN_TO_LAUNCH", 6: "LAND", 8: "FOLLOW_ME"}
NO_ARM_MODES = frozenset({"MISSION", "RETURN_TO_LAUNCH", "LAND"})
# For DO_SET_MODE: name -> (main, sub)
MODE_IDS = {**{v: (k, 0) for k, v in _MAIN.items()}, **{v: (4, k) for k, v in _AUTO.items()}}

STARTUP_PARAMS = (
    "COM_OBL_RC_ACT", "COM_OF_LOSS_T", "COM_RC_OVERRIDE", "MPC_THR_HOVER", "MPC_XY_VEL_MAX",
    "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN", "MPC_TILTMAX_AIR", "MPC_THR_MIN", "MPC_THR_MAX",
    "RC_MAP_ROLL", "RC_MAP_PITCH", "RC_MAP_YAW", "RC_MAP_THROTTLE", "RC_MAP_FLTMODE",
)


def flight_mode_name(custom_mode: int, base_mode: int) -> str:
    if not base_mode & 1:  # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        return "UNKNOWN"
    main = (custom_mode >> 16) & 0xFF
    sub = (custom_mode >> 24) & 0xFF
    if main == 4:
        return _AUTO.get(sub, "UNKNOWN")
    return _MAIN.get(main, "UNKNOWN")


# What PX4 says about arming, in its status texts (the sim, older PX4) or events (PX4 >= 1.14)
_ARM_TEXT = re.compile(r"preflight|pre-arm|prearm|arming denied|not ready|arming", re.IGNORECASE)
PX4_TEXTS_KEEP = 50
PX4_TEXT_RELEVANT_S = 10.0  # an arming text older than this no longer explains a refusal
_BLOCKING_LEVELS = frozenset({"EMERGENCY", "ALERT", "CRITICAL", "ERROR"})
STATUSTEXT_MAX = 50  # MAVLink STATUSTEXT.text (one chunk)


class CommandError(Exception):
    """A vehicle command failed: ``result`` is the MAVSDK result name (or TIMEOUT/REFUSED)."""

    def __init__(self, what: str, result: str) -> None:
        super().__init__(f"{what}: {result}")
        self.what = what
        self.result = result


@dataclass(frozen=True)
class LinkConfig:
    url: str = "udpin://0.0.0.0:14540"
    rate_hz: float = 50.0
    system_timeout_s: float = 3.0
    retry_backoff_max_s: float = 10.0
    command_timeout_s: float = 3.0
    unused_streams_off: bool = False
    # > 0: while not fast (no engage), ask for the position at this rate and the state streams at
    # 1 Hz; 0: always at the control rate (the vehicle-level tests' and older daemons' behaviour)
    standby_position_hz: float = 0.0


# Streams PX4 sends on an onboard link that nothing here reads (message id, name): attitude comes
# from ODOMETRY.q (the same EKF2 attitude, with the position's timestamp), the rest is for GCSs.
# Every message PX4 sends is parsed by MAVSDK's receive thread whether anyone subscribed or not
# (a census of PX4 SITL's onboard link: ~410 messages/s by default), so each one off is CPU saved.
# The last four are PX4's 10 Hz ones (DISTANCE_SENSOR, POSITION_TARGET_LOCAL_NED,
# SERVO_OUTPUT_RAW, and its own TIMESYNC requests: our round trips are PINGs, answered either way).
UNUSED_STREAMS = ((30, "ATTITUDE"), (31, "ATTITUDE_QUATERNION"), (33, "GLOBAL_POSITION_INT"), (105, "HIGHRES_IMU"),
                  (141, "ALTITUDE"), (74, "VFR_HUD"), (83, "ATTITUDE_TARGET"), (24, "GPS_RAW_INT"),
                  (132, "DISTANCE_SENSOR"), (85, "POSITION_TARGET_LOCAL_NED"), (36, "SERVO_OUTPUT_RAW"), (111, "TIMESYNC"))
MAV_CMD_SET_MESSAGE_INTERVAL = 511
ODOMETRY_ID, LOCAL_POSITION_NED_ID, SYS_STATUS_ID, EXTENDED_SYS_STATE_ID = 331, 32, 1, 245
# Standby (connected, not commanding): nothing is flown, so the samples only keep status and the
# safety checks fresh. Position at a few Hz, health (SYS_STATUS) and landed state at 1 Hz; the
# control rate comes back when an engage begins (``Vehicle.set_fast``).
STANDBY_POSITION_HZ = 4.0
STANDBY_STATE_HZ = 1.0
STANDBY_PING_HZ = 1.0
FAST_UP_TIMEOUT_S = 1.0  # an engage waits at most this for the control-rate samples


# ODOMETRY's time (PX4's boot clock) going back by more than this means PX4 restarted; a smaller
# step back is a reordered or duplicated old datagram, which put_estimate takes as it comes.
REBOOT_TIME_BACK_S = 1.0
REBOOT_REDO_MIN_S = 5.0  # at most one redo of the connect work per this
# Two autopilots with our system id on one link (two SITL instances on one port, two vehicles
# left at MAV_SYS_ID 1): their ODOMETRY clocks interleave. A reboot's clock goes back and then
# runs on; here, within CLOCK_CONFLICT_WINDOW_S of going back, the old clock comes back where
# it would be had it never stopped (within CLOCK_CONFLICT_MATCH_S).
CLOCK_CONFLICT_WINDOW_S = 10.0
CLOCK_CONFLICT_MATCH_S = 1.0
CLOCK_CONFLICT_HOLD_S = 5.0  # the conflict stands this long after it was last seen


def stream_plan(phase: str, rate_hz: float, standby_position_hz: float = STANDBY_POSITION_HZ,
                unused_off: bool = True) -> list[tuple[int, float]]:
    """The SET_MESSAGE_INTERVAL requests (message id, Hz; -1 = off, 0 = the vehicle's default) for
    a phase, "standby" or "flying". bench/mavsdk_floor.py sends the same list, so the floor it
    measures has the daemon's streams on and off."""
    out = [(i, -1.0) for i, _ in UNUSED_STREAMS] if unused_off else []
    if unused_off:
        out.append((LOCAL_POSITION_NED_ID, -1.0))  # the daemon does this once ODOMETRY is seen to flow
    if phase == "standby" and standby_position_hz > 0:
        out += [(ODOMETRY_ID, standby_position_hz), (SYS_STATUS_ID, STANDBY_STATE_HZ), (EXTENDED_SYS_STATE_ID, STANDBY_STATE_HZ)]
    else:
        out += [(ODOMETRY_ID, float(rate_hz)), (SYS_STATUS_ID, 0.0), (EXTENDED_SYS_STATE_ID, 0.0)]
    return out

PING_HZ = 10.0
PING_FORGET_S = 5.0
RTT_WINDOW = 3  # answers in a row above the bound before the failsafe: one host hiccup is not a slow link
RTT_MAX_AGE_S = 3.0


class Vehicle:
    """The vehicle as the service sees it. Construct, then ``await start()``, then ``await close()``."""

    def __init__(self, cfg: LinkConfig) -> None:
        self.cfg = cfg
        self._loop: asyncio.AbstractEventLoop | None = None
        self._sdk: Mavsdk | None = None
        self._system: Any = None
        self._tel: Telemetry | None = None
        self._off: Offboard | None = None
        self._act: Action | None = None
        self._par: Param | None = None
        self._md: MavlinkDirect | None = None
        self._sysid = 1  # the autopilot's system id (PX4 SITL instance N is N + 1)
        self.foreign_messages = 0  # from another system or component than our autopilot: ignored
        self._foreign_systems: set[int] = set()
        self._param_pool = _DaemonWorker("offboardd-param")
        self._cmd_lock = asyncio.Lock()
        self._send_lock = threading.Lock()  # set_attitude vs the watchdog's emergency stop
        self._task: asyncio.Task | None = None
        self.connected = False
        self.connect_count = 0
        self.reboots = 0  # vehicle restarts seen inside MAVSDK's 3 s heartbeat timeout (no disconnect)
        self._rebooted_mono = -math.inf
        self._clock_back: tuple[float, float] | None = None  # (host time, vehicle clock before) of the last step back
        self.clock_conflicts = 0  # ODOMETRY samples from a second clock (another autopilot with our id)
        self.clock_conflict_mono = -math.inf
        self._conflict_logged_mono = -math.inf
        self.connected_event = asyncio.Event()
        self.streaming = False  # MAVSDK holds a setpoint of ours and re-sends it at 20 Hz
        self.stream_since_mono = math.inf
        self.setpoints_sent = 0
        self.setpoint_errors = 0
        self.params: dict[str, float] = {}
        self.on_connection_change: Callable[[bool], None] | None = None
        # called on MAVSDK's callback thread after each new ODOMETRY is stored (the control task's
        # wake-up); must be cheap and thread-safe
        self.on_sample: Callable[[], None] | None = None
        # control-rate samples (fast) or standby rates; fast_ready_mono: when the samples were
        # seen arriving at the control rate after the last raise (inf: not yet)
        self.fast = cfg.standby_position_hz <= 0
        self.fast_requested_mono = -math.inf
        self.fast_ready_mono = -math.inf if self.fast else math.inf
        self.fast_up_s = math.nan  # latency of the last raise: request -> first control-rate interval
        # newest samples
        self.odom: tm.Latest[tm.Odometry] = tm.Latest()
        self.odom_arrivals: collections.deque[float] = collections.deque(maxlen=1000)  # for the loop's phase lock
        self.lpn: tm.Latest[tm.Odometry] = tm.Latest()
        self.position_repeats = 0  # position messages dropped for repeating their vehicle timestamp
        self._repeating: dict[str, int] = {}  # message name -> repeats in the current run
        self.att: tm.Latest[tuple[Any, ...]] = tm.Latest()  # (q array, vehicle t_s)
        self.heartbeat: tm.Latest[tuple[bool, str]] = tm.Latest()  # (armed, flight mode)
        self.health: tm.Latest[Any] = tm.Latest()
        self.battery: tm.Latest[float] = tm.Latest()
        self.landed: tm.Latest[str] = tm.Latest()
        self.rc: tm.Latest[dict[str, Any]] = tm.Latest()
        # PING round trips: our request's seq -> (its time_usec, when it was sent)
        self._pings: dict[int, tuple[int, float]] = {}
        self.rtts: collections.deque[tuple[float, float]] = collections.deque(maxlen=RTT_WINDOW)  # (answered at, rtt)
        self._ping_task: asyncio.Task | None = None
        self._rc_lost_since = math.inf
        # ODOMETRY.quality is only trusted as a validity flag once the vehicle has sent a
        # non-zero one (0 also means "unknown", which some PX4 versions always send).
        self._quality_used = False
        self._init_px4_words()

    # ---- lifecycle ----
    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        self.connected_event = asyncio.Event()
        self._cmd_lock = asyncio.Lock()
        _route_mavsdk_log()
        cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        self._sdk = Mavsdk(cfg)
        self._task = asyncio.create_task(self._find_autopilot(), name="vehicle-connect")
        self._ping_task = asyncio.create_task(self._ping_loop(), name="vehicle-ping")

    async def close(self) -> None:
        for task in (self._task, self._ping_task):
            if task:
                task.cancel()
                try:
                    await task
                except (asyncio.CancelledError, Exception):
                    pass  # closing: the task's own end (cancelled or failed) is not our error
        sdk, self._sdk = self._sdk, None
        # The plugins are destroyed explicitly, in order, on one thread, before the core: dropped
        # instead, each would be released by its __del__ on whatever thread the garbage collector
        # ran on next, MAVSDK's callback thread included (a test worker once died in a segfault
        # in this teardown).
        plugins = [p for p in (self._md, self._ev, self._su, self._tel, self._off, self._act, self._par) if p is not None]
        self._off = self._act = self._tel = self._par = self._md = None
        self._su = self._ev = None
        self._param_pool.stop()
        self._text_pool.stop()
        if sdk is not None:
            def teardown() -> None:
                for plugin in plugins:
                    try:
                        plugin.destroy()
                    except Exception as e:  # noqa: BLE001 - closing: the next one still goes
                        log.warning("mavsdk_plugin_destroy_failed", plugin=type(plugin).__name__, error=repr(e))
                plugins.clear()
                sdk.destroy()
                done.set()

            # destroy() joins MAVSDK's threads; a daemon thread so that exit never waits on it
            done = threading.Event()
            threading.Thread(target=teardown, daemon=True, name="offboardd-mavsdk-destroy").start()
            await asyncio.get_running_loop().run_in_executor(None, done.wait, 0.5)

    async def _find_autopilot(self) -> None:
        assert self._sdk and self._loop
        backoff = 0.5
        url = self.cfg.url
        # The connection itself may fail (a serial adapter not enumerated yet, a port in use):
        # retried with the same backoff as a missing autopilot.
        while True:
            res = await self._param_pool.run(self._sdk.add_any_connection, url)
            name = getattr(res, "name", str(res))
            if name == "SUCCESS":
                log.info("vehicle_listening", url=url)
                break
            log.warning("connection_failed", url=url, result=name, retry_in_s=backoff)
            await asyncio.sleep(backoff)
            backoff = min(backoff * 2, self.cfg.retry_backoff_max_s)
        backoff = 0.5
        while self._system is None:
            fut: asyncio.Future = self._loop.create_future()
            loop = self._loop

            def on_result(system: Any, fut: asyncio.Future = fut) -> None:
                loop.call_soon_threadsafe(_set_if_pending, fut, system)

            handle = self._sdk.first_autopilot_async(self.cfg.system_timeout_s, on_result)
            try:
                system = await fut
            finally:
                if self._sdk is not None:
                    self._sdk.cancel_first_autopilot(handle)
            if system is None:
                log.warning("no_autopilot", url=self.cfg.url, waited_s=self.cfg.system_timeout_s, retry_in_s=backoff)
                await asyncio.sleep(backoff)
                backoff = min(backoff * 2, self.cfg.retry_backoff_max_s)
                continue
            self._attach(system)

    def _attach(self, system: Any) -> None:
        self._system = system
        try:
            self._sysid = int(system.get_system_id()) or 1
        except Exception:  # noqa: BLE001 - an older binding: PX4's usual id
            self._sysid = 1
        self._tel = Telemetry(system)
        self._off = Offboard(system)
        self._act = Action(system)
        self._par = Param(system)
        self._md = MavlinkDirect(system)
        self._md.subscribe_message("HEARTBEAT", self._on_heartbeat)
        self._md.subscribe_message("ODOMETRY", self._on_odometry)
        self._md.subscribe_message("LOCAL_POSITION_NED", self._on_lpn)
        self._md.subscribe_message("RC_CHANNELS", self._on_rc)
        self._md.subscribe_message("PING", self._on_ping)
        self._attach_px4_words(system)
        self._tel.subscribe_attitude_quaternion(self._on_att)
        self._tel.subscribe_health(lambda h, _ud: self.health.put(h))
        self._tel.subscribe_battery(lambda b, _ud: self.battery.put(float(b.remaining_percent)))
        self._tel.subscribe_landed_state(lambda s, _ud: self.landed.put(s.name))
        system.subscribe_is_connected(self._on_connected_cb)
        if system.is_connected():
            self._on_connected_cb(True, None)

    # ---- callbacks (MAVSDK's callback thread: keep them short, no asyncio calls but threadsafe ones) ----
    def _on_connected_cb(self, connected: bool, _ud: Any) -> None:
        self._call_in_loop(self._on_connected, bool(connected))

    def _call_in_loop(self, fn: Callable[..., None], *args: Any) -> None:
        loop = self._loop
        if loop is not None and not loop.is_closed():
            try:
                loop.call_soon_threadsafe(fn, *args)
            except RuntimeError:  # the loop closed meanwhile (shutdown)
                pass

    def _on_rebooted(self, before_s: float, after_s: float) -> None:
        """PX4's clock went back: it restarted. A SITL (or a quick reboot) is heartbeating again
        within MAVSDK's 3 s disconnect timeout, so no disconnect/connect is seen, yet the new
        PX4 has its default streams and may have other parameters: do what a connect does."""
        now = time.monotonic()
        if now - self._rebooted_mono < REBOOT_REDO_MIN_S:
            return  # two clocks interleaving (a second PX4 on our port) must not flood param reads
        self._rebooted_mono = now
        self.reboots += 1
        log.warning("vehicle_rebooted", vehicle_t_s_before=round(before_s, 3), vehicle_t_s_now=round(after_s, 3),
                    action="stream rates and parameter check again")
        if self.connected:
            asyncio.ensure_future(self._request_rates())
            if self.on_connection_change:
                self.on_connection_change(True)

    def _on_clock_conflict(self, one_s: float, other_s: float) -> None:
        now = time.monotonic()
        if now - self._conflict_logged_mono < REBOOT_REDO_MIN_S:
            return
        self._conflict_logged_mono = now
        log.error("two_autopilots_on_link", system_id=self._sysid, vehicle_clocks_s=[round(one_s, 3), round(other_s, 3)],
                  samples=self.clock_conflicts, why="two ODOMETRY clocks interleave: a second autopilot with our system id "
                  "is on this link (give each vehicle its own MAV_SYS_ID and port)", action="failsafe Hold; engage refused")

    def clock_conflict(self, now_mono: float) -> bool:
        """A second autopilot with our system id has been heard lately (its clock interleaves)."""
        return now_mono - self.clock_conflict_mono < CLOCK_CONFLICT_HOLD_S

    def _on_connected(self, connected: bool) -> None:
        if connected == self.connected:
            return
        self.connected = connected
        if connected:
            self.connect_count += 1
            self.connected_event.set()
            log.info("vehicle_connected", url=self.cfg.url, count=self.connect_count)
            asyncio.ensure_future(self._request_rates())
        else:
            self.connected_event.clear()
            log.warning("vehicle_disconnected", url=self.cfg.url, heartbeat_age_s=round(self.heartbeat.age(time.monotonic()), 2))
        if self.on_connection_change:
            self.on_connection_change(connected)

    def _ours(self, msg: MavlinkMessage) -> bool:
        """From our autopilot: its system id, component 1. A link can carry other systems (a
        second vehicle, a ground station, PX4 forwarding what its other links hear), and a
        MavlinkDirect subscription hands us every system's messages."""
        if msg.system_id == self._sysid and msg.component_id == 1:
            return True
        self.foreign_messages += 1
        if msg.system_id != self._sysid and msg.system_id not in self._foreign_systems:
            self._foreign_systems.add(msg.system_id)
            log.warning("foreign_system_heard", system_id=msg.system_id, component_id=msg.component_id,
                        message=msg.message_name, our_system_id=self._sysid,
                        action="its messages are ignored (another vehicle or a ground station on this link)")
        return False

    def _on_heartbeat(self, msg: MavlinkMessage, _ud: Any) -> None:
        if not self._ours(msg):
            return
        f = json.loads(msg.fields_json)
        base = int(f.get("base_mode", 0))
        self.heartbeat.put((bool(base & 128), flight_mode_name(int(f.get("custom_mode", 0)), base)))

    def _on_odometry(self, msg: MavlinkMessage, _ud: Any) -> None:
        if not self._ours(msg):
            return
        od = tm.decode_odometry(json.loads(msg.fields_json))
        if od.quality > 0:
            self._quality_used = True
        t = time.monotonic()
        prev, _ = self.odom.get()
        if prev is not None:
            if od.t_s < prev.t_s - REBOOT_TIME_BACK_S:
                self._clock_back = (t, prev.t_s)
                self._call_in_loop(self._on_rebooted, prev.t_s, od.t_s)
            elif od.t_s > prev.t_s + REBOOT_TIME_BACK_S and self._clock_back is not None:
                t_back, before = self._clock_back
                if t - t_back < CLOCK_CONFLICT_WINDOW_S and abs(od.t_s - (before + (t - t_back))) < CLOCK_CONFLICT_MATCH_S:
                    self.clock_conflicts += 1
                    self.clock_conflict_mono = t
                    self._call_in_loop(self._on_clock_conflict, prev.t_s, od.t_s)
        stored = tm.put_estimate(self.odom, od, t)
        if stored:
            self.odom_arrivals.append(t)
            if self.fast_ready_mono == math.inf and prev is not None and t > self.fast_requested_mono and \
                    tm.fast_interval(od.t_s - prev.t_s, self.cfg.rate_hz):
                self.fast_ready_mono = t
                self.fast_up_s = t - self.fast_requested_mono
            cb = self.on_sample
            if cb is not None:
                cb()
        else:
            self._note_repeat("ODOMETRY", od, stored)
            return
        if self._repeating:
            self._note_repeat("ODOMETRY", od, stored)

    def _on_lpn(self, msg: MavlinkMessage, _ud: Any) -> None:
        if not self._ours(msg):
            return
        od = tm.decode_local_position_ned(json.loads(msg.fields_json))
        self._note_repeat("LOCAL_POSITION_NED", od, tm.put_estimate(self.lpn, od))

    def _note_repeat(self, name: str, od: tm.Odometry, stored: bool) -> None:
        """Count position messages that repeat their vehicle timestamp; log the first of a run
        (the failsafe acts on the age; this says why the stream went stale)."""
        if stored:
            if name in self._repeating:
                log.info("position_timestamp_advancing", message=name, vehicle_t_s=od.t_s, repeats=self._repeating.pop(name))
            return
        self.position_repeats += 1
        n = self._repeating.get(name, 0)
        self._repeating[name] = n + 1
        if n == 0:
            log.warning("position_timestamp_repeated", message=name, vehicle_t_s=od.t_s,
                        why="messages keep coming but the vehicle time does not advance (frozen estimate?)")

    def _on_rc(self, msg: MavlinkMessage, _ud: Any) -> None:
        if not self._ours(msg):
            return
        self.rc.put(json.loads(msg.fields_json))

    def _on_ping(self, msg: MavlinkMessage, _ud: Any) -> None:
        """PX4's answer to one of our PINGs: its autopilot (its system id, component 1) sends the
        request back unchanged but addressed to us (target = our system/component)."""
        if not self._ours(msg):
            return  # another system or component answering a broadcast ping: not the autopilot's round trip
        f = json.loads(msg.fields_json)
        if int(f.get("target_system", 0) or 0) == 0:
            return  # a request (someone pinging everyone), not an answer
        seq = int(f.get("seq", -1))
        sent = self._pings.get(seq)
        if sent is not None and int(f.get("time_usec", -1)) == sent[0]:
            del self._pings[seq]
            now = time.monotonic()
            self.rtts.append((now, now - sent[1]))

    def _on_att(self, q: Any, _ud: Any) -> None:
        self.att.put((np.array([q.w, q.x, q.y, q.z]), q.timestamp_us * 1e-6))

    # ---- link round trip ----
    async def _ping_loop(self) -> None:
        """PING requests (target 0/0) at PING_HZ: PX4 answers each at once with our seq and
        time_usec, addressed to us, so the round trip is measured on the link the setpoints use.
        A delay below position_stale_s cannot be seen in the samples' arrival ages (they keep
        arriving, only late).

        Not TIMESYNC (this link used it first): PX4 answers TIMESYNC with a struct it never
        zeroes (``mavlink_timesync_t rsync;`` in mavlink_timesync.cpp), so the answer's
        target_system extension byte is stack garbage (48 on PX4 SITL here, 2026-12-17), and
        MAVSDK 4.1 drops any message whose target_system is neither 0 nor its own system id before
        MavlinkDirect sees it: no answer ever arrived. PX4's PING answer takes its target from the
        request's sender (mavlink_receiver.cpp handle_message_ping)."""
        seq = 0
        while True:
            await asyncio.sleep(1.0 / (PING_HZ if self.fast else STANDBY_PING_HZ))
            md = self._md
            if md is None or not self.connected:
                continue
            now = time.monotonic()
            for k in [k for k, (_, t) in self._pings.items() if now - t > PING_FORGET_S]:
                del self._pings[k]  # lost, or answered later than anything we would act on
            seq = seq % 0xFFFFFFFF + 1  # uint32, never 0 (PINGs seen with seq 0 are not ours)
            t_us = time.monotonic_ns() // 1000
            try:
                md.send_message(MavlinkMessage("PING", 0, 0, 0, 0, json.dumps(
                    {"time_usec": t_us, "seq": seq, "target_system": 0, "target_component": 0})))
                self._pings[seq] = (t_us, now)
            except Exception as e:  # noqa: BLE001 - a failed ping only means no measurement
                log.debug("ping_send_failed", error=repr(e))

    def last_rtt_s(self) -> float:
        r = self.rtts
        return r[-1][1] if r else math.nan

    def link_rtt(self, now: float) -> float:
        """The least of the last RTT_WINDOW round trips, all answered within RTT_MAX_AGE_S; NaN
        otherwise (no measurement is no evidence: packet loss leaves gaps)."""
        r = list(self.rtts)
        if len(r) < RTT_WINDOW or now - r[0][0] > RTT_MAX_AGE_S:
            return math.nan
        return min(x for _, x in r)

    # ---- PX4's words (status texts, events) and ours to the ground station ----
    def _init_px4_words(self) -> None:
        self._su: ServerUtility | None = None
        self._ev: Events | None = None
        self._text_pool = _DaemonWorker("offboardd-statustext")  # sends never wait on the loop
        # (host monotonic, severity name, text), newest last; from MAVSDK's callback thread
        self.px4_texts: collections.deque[tuple[float, str, str]] = collections.deque(maxlen=PX4_TEXTS_KEEP)
        self.arm_report: tm.Latest[tuple[bool, tuple[tuple[str, str], ...]]] = tm.Latest()  # (can arm, ((level, message), ...))
        self.texts_sent = 0
        self.text_errors = 0
        self._text_parts: dict[int, str] = {}  # a chunked STATUSTEXT being put together, by id

    def _attach_px4_words(self, system: Any) -> None:
        """PX4 >= 1.14 reports arming checks as events (its health and arming check report),
        not as STATUSTEXT on the onboard link (measured on PX4 SITL 2026-12-17: no STATUSTEXT
        reached MAVSDK, the events did); the simulator and older PX4 send STATUSTEXT. Both feed
        ``px4_texts``. ServerUtility sends our STATUSTEXT (from our component, 1/195), which
        PX4 forwards to its ground-station link."""
        assert self._md is not None
        self._md.subscribe_message("STATUSTEXT", self._on_statustext)
        try:
            self._ev = Events(system)
            self._ev.subscribe_events(self._on_event)
            self._ev.subscribe_health_and_arming_checks(self._on_arm_report)
        except Exception as e:  # noqa: BLE001 -- no events plugin: STATUSTEXT still works
            log.warning("events_unavailable", error=repr(e))
        try:
            self._su = ServerUtility(system)
        except Exception as e:  # noqa: BLE001
            log.warning("server_utility_unavailable", error=repr(e))

    def _on_statustext(self, msg: MavlinkMessage, _ud: Any) -> None:
        if not self._ours(msg):
            return  # the autopilot's own texts only (not a camera's, not ours forwarded back)
        f = json.loads(msg.fields_json)
        sev = int(f.get("severity", 6) or 0)
        names = ("EMERGENCY", "ALERT", "CRITICAL", "ERROR", "WARNING", "NOTICE", "INFO", "DEBUG")
        chunk = str(f.get("text", "")).rstrip("\x00")
        # MAVLink 2 splits a longer text into 50-character chunks sharing a non-zero id
        tid = int(f.get("id", 0) or 0)
        if tid:
            head = self._text_parts.pop(tid, "") if int(f.get("chunk_seq", 0) or 0) > 0 else ""
            if len(chunk) >= STATUSTEXT_MAX:
                self._text_parts = {tid: head + chunk}  # more to come (one text in flight at a time)
                return
            chunk = head + chunk
        self.px4_texts.append((time.monotonic(), names[sev] if 0 <= sev < 8 else "INFO", chunk.rstrip("\t ")))

    def _on_event(self, ev: Any, _ud: Any) -> None:
        self.px4_texts.append((time.monotonic(), ev.log_level.name, str(ev.message)))

    def _on_arm_report(self, rep: Any, _ud: Any) -> None:
        m = rep.current_mode_intention
        self.arm_report.put((bool(m.can_arm_or_run), tuple((p.log_level.name, str(p.message)) for p in m.problems)))

    def arm_problems(self, now_mono: float | None = None) -> tuple[str, ...]:
        """Why PX4 will not arm, in its words: the blocking problems of its latest health and
        arming check report while it says it cannot arm; else its newest arming text of the
        last PX4_TEXT_RELEVANT_S (the simulator's, an older PX4's)."""
        now = time.monotonic() if now_mono is None else now_mono
        rep, _ = self.arm_report.get()
        if rep is not None and not rep[0]:
            blocking = [m for lvl, m in rep[1] if lvl in _BLOCKING_LEVELS] or [m for _, m in rep[1]]
            if blocking:
                return tuple(dict.fromkeys(blocking))
        texts = [txt for t, _, txt in list(self.px4_texts) if now - t < PX4_TEXT_RELEVANT_S and _ARM_TEXT.search(txt)]
        return tuple(texts[-1:])

    def px4_texts_since(self, t_mono: float) -> list[str]:
        """PX4's texts (status texts and events) that arrived since ``t_mono``, oldest first."""
        return [txt for t, _, txt in list(self.px4_texts) if t >= t_mono]

    def send_status_text(self, severity: str, text: str) -> bool:
        """Queue one STATUSTEXT for the ground station (never blocks: a dedicated thread makes
        the binding call). ``severity``: a MAV_SEVERITY name (critical, warning, info, ...);
        ``text`` is cut to STATUSTEXT's 50 characters. False if there is no vehicle."""
        su = self._su
        if su is None:
            return False
        sev = StatusTextType[severity.upper()]
        payload = text[:STATUSTEXT_MAX]

        def send() -> None:
            try:
                su.send_status_text(sev, payload)
                self.texts_sent += 1
            except Exception as e:  # noqa: BLE001 -- a lost notice must not take anything down
                self.text_errors += 1
                log.warning("statustext_failed", text=payload, error=repr(e))

        self._text_pool.submit(send)
        return True

    # ---- rates ----
    def set_rate(self, rate_hz: float) -> None:
        """A new control rate (config reload): ask the vehicle for the samples at it."""
        self.cfg = dataclasses.replace(self.cfg, rate_hz=rate_hz)
        if self.connected and self._tel is not None:
            asyncio.ensure_future(self._apply_phase())

    def set_fast(self, on: bool) -> None:
        """Control-rate samples (an engage begins) or standby rates (nobody flies). Raising
        restarts ``fast_ready_mono``: it is set when two samples arrive at the control rate."""
        if self.cfg.standby_position_hz <= 0 or on == self.fast:
            return
        self.fast = on
        if on:
            self.fast_requested_mono = time.monotonic()
            self.fast_ready_mono = math.inf
        else:
            self.fast_ready_mono = math.inf
        log.info("stream_rates", phase="flying" if on else "standby")
        if self.connected and self._tel is not None:
            asyncio.ensure_future(self._apply_phase())

    def fast_ready(self, now: float) -> bool:
        """The control-rate samples flow (or never stopped), or the raise has been waited for long
        enough (a vehicle that ignores SET_MESSAGE_INTERVAL: then it is flown at the rate it sends)."""
        return self.fast and (self.fast_ready_mono <= now or now - self.fast_requested_mono > FAST_UP_TIMEOUT_S)

    def _set_interval(self, msg_id: int, name: str, hz: float) -> None:
        """SET_MESSAGE_INTERVAL (-1 off, 0 default), fire and forget: PX4 acks with COMMAND_ACK,
        which nothing here waits for; a stream that stays on costs CPU, nothing else."""
        if self._md is None:
            return
        fields = {"target_system": self._sysid, "target_component": 1, "command": MAV_CMD_SET_MESSAGE_INTERVAL, "confirmation": 0,
                  "param1": float(msg_id), "param2": -1.0 if hz < 0 else (1e6 / hz if hz > 0 else 0.0),
                  "param3": 0.0, "param4": 0.0, "param5": 0.0, "param6": 0.0, "param7": 0.0}
        try:
            self._md.send_message(MavlinkMessage("COMMAND_LONG", 0, 0, self._sysid, 1, json.dumps(fields)))
        except Exception as e:  # noqa: BLE001
            log.warning("stream_rate_failed", message=name, hz=hz, error=repr(e))

    def _set_interval_off(self, msg_id: int, name: str) -> None:
        self._set_interval(msg_id, name, -1.0)

    async def _apply_phase(self) -> None:
        """The position (and attitude) rate of the current phase, acked; in standby also health and
        landed state down to 1 Hz, back to the vehicle's defaults when fast."""
        assert self._tel
        fast = self.fast
        rate = float(self.cfg.rate_hz) if fast else float(self.cfg.standby_position_hz)
        calls = [("odometry", self._tel.set_rate_odometry_async)]
        if not self.cfg.unused_streams_off:
            calls.append(("attitude_quaternion", self._tel.set_rate_attitude_quaternion_async))
        if self.cfg.standby_position_hz > 0:
            hz = 0.0 if fast else STANDBY_STATE_HZ
            self._set_interval(SYS_STATUS_ID, "SYS_STATUS", hz)
            self._set_interval(EXTENDED_SYS_STATE_ID, "EXTENDED_SYS_STATE", hz)
        for name, call in calls:
            try:
                await self._async_call(f"set_rate_{name}", lambda cb, call=call: call(rate, cb), ok_names=("SUCCESS",))
                log.info("rate_set", topic=name, rate_hz=rate)
            except CommandError as e:
                log.warning("rate_not_set", topic=name, rate_hz=rate, result=e.result)

    async def _request_rates(self) -> None:
        """Ask for the position (and attitude) at the phase's rate, and stop the streams nobody
        reads (again after every reconnect: a rebooted PX4 is back to its defaults)."""
        assert self._tel
        if self.cfg.unused_streams_off and self._md is not None:
            for msg_id, name in UNUSED_STREAMS:
                self._set_interval_off(msg_id, name)
            log.info("streams_off", messages=[n for _, n in UNUSED_STREAMS], why="connection.unused_streams_off")
        await self._apply_phase()
        if self.cfg.unused_streams_off and self._md is not None:
            # LOCAL_POSITION_NED is the fallback for a vehicle that does not stream ODOMETRY:
            # off only once ODOMETRY is seen to arrive (a few samples: standby rate is low)
            n0 = self.odom.count
            for _ in range(30):
                await asyncio.sleep(0.1)
                if self.odom.count >= n0 + (5 if self.fast else 2):
                    self._set_interval_off(LOCAL_POSITION_NED_ID, "LOCAL_POSITION_NED")
                    log.info("streams_off", messages=["LOCAL_POSITION_NED"], why="ODOMETRY streams")
                    break
            else:
                log.warning("odometry_not_streaming", keeps="LOCAL_POSITION_NED (attitude then from ATTITUDE_QUATERNION if streamed)")

    # ---- snapshot for the control task ----
    def snapshot(self, now_mono: float | None = None, rc_available_timeout_s: float = 0.5) -> tm.Snapshot:
        now = time.monotonic() if now_mono is None else now_mono
        odom, t_odom = self.odom.get()
        from_odometry = odom is not None
        if odom is None or now - t_odom > 0.5:
            lpn, t_lpn = self.lpn.get()
            if lpn is not None and t_lpn > t_odom:
                if odom is not None:
                    # LOCAL_POSITION_NED carries no reset counter: standing in for a stalled
                    # ODOMETRY it keeps ODOMETRY's, or the switch of message (and back) would read
                    # as two estimator resets and the law would shift its setpoints by the difference
                    lpn = dataclasses.replace(lpn, reset_counter=odom.reset_counter)
                odom, t_odom, from_odometry = lpn, t_lpn, False
        att, t_att = self.att.get()
        q = att[0] if att else None
        att_t_s = att[1] if att else math.nan
        # the newer of ATTITUDE_QUATERNION and ODOMETRY.q (the same EKF2 attitude; the former is
        # off with connection.unused_streams_off). When the newer is an ODOMETRY whose q was not a
        # rotation (decoded as None), the attitude is invalid now: an older sample does not stand in.
        if from_odometry and (q is None or t_odom >= t_att):
            q, t_att, att_t_s = odom.q_ned_frd, t_odom, odom.t_s
        q = tm.unit_quaternion(q)  # None when not finite or not a rotation: attitude invalid
        hb, t_hb = self.heartbeat.get()
        health, _ = self.health.get()
        batt, t_batt = self.battery.get()
        landed, _ = self.landed.get()
        rc, t_rc = self.rc.get()
        rc_ok = rc is not None and now - t_rc < rc_available_timeout_s and int(rc.get("chancount", 0) or 0) > 0 and int(rc.get("rssi", 255) or 0) != 0
        if rc_ok:
            self._rc_lost_since = math.inf
        elif self._rc_lost_since == math.inf and rc is not None:
            self._rc_lost_since = min(now, t_rc + rc_available_timeout_s)
        return tm.make_snapshot(
            now_mono=now,
            connected=self.connected,
            odom=odom,
            odom_age_s=now - t_odom,
            q_ned_frd=q,
            att_t_s=att_t_s,
            att_age_s=now - t_att,
            armed=bool(hb[0]) if hb else False,
            flight_mode=hb[1] if hb else "UNKNOWN",
            landed_state=landed or "UNKNOWN",
            healthy=(bool(health.is_local_position_ok) if health is not None else True) and not (self._quality_used and odom is not None and odom.quality == 0),
            armable=bool(health.is_armable) if health is not None else False,
            home_ok=bool(health.is_home_position_ok) if health is not None else False,
            health_known=health is not None,
            battery_pct=batt if batt is not None and now - t_batt < 10.0 else math.nan,
            rc_available=rc_ok,
            rc_lost_for_s=0.0 if rc_ok or self._rc_lost_since == math.inf else now - self._rc_lost_since,
            rc_fields=rc if rc_ok else None,
            link_age_s=now - t_hb,
            link_rtt_s=self.link_rtt(now),
            vehicle_conflict=now - self.clock_conflict_mono < CLOCK_CONFLICT_HOLD_S,
        )

    # ---- setpoints ----
    def send_attitude(self, roll_deg: float, pitch_deg: float, yaw_deg: float, thrust: float) -> bool:
        """Queue one attitude setpoint (called on the event-loop thread every tick; never blocks)."""
        off = self._off
        if off is None:
            return False
        with self._send_lock:
            try:
                off.set_attitude(Attitude(roll_deg, pitch_deg, yaw_deg, thrust))
            except OffboardError:
                self.setpoint_errors += 1
                return False
            if not self.streaming:
                self.streaming = True
                self.stream_since_mono = time.monotonic()
            self.setpoints_sent += 1
        return True

    def emergency_stop_offboard(self) -> None:
        """From any thread (the watchdog, while the event loop is blocked): stop the setpoint
        stream and let MAVSDK switch the vehicle to Hold. Does not wait for the ack."""
        off = self._off
        if off is None:
            return
        got = self._send_lock.acquire(timeout=0.05)
        try:
            self.streaming = False
            self.stream_since_mono = math.inf
            off.stop_async(lambda result, _ud: log.warning("watchdog_offboard_stop", result=result.name))
        finally:
            if got:
                self._send_lock.release()

    # ---- commands ----
    async def _async_call(self, what: str, start: Callable[[Callable], None], ok_names: tuple[str, ...] = ("SUCCESS",), timeout_s: float | None = None) -> str:
        loop = asyncio.get_running_loop()
        fut: asyncio.Future = loop.create_future()

        def cb(result: Any, _ud: Any) -> None:
            loop.call_soon_threadsafe(_set_if_pending, fut, result)

        start(cb)
        try:
            result = await asyncio.wait_for(fut, timeout_s or self.cfg.command_timeout_s)
        except asyncio.TimeoutError:
            raise CommandError(what, "TIMEOUT") from None
        name = getattr(result, "name", str(result))
        if name not in ok_names:
            raise CommandError(what, name)
        return name

    async def _command(self, what: str, start: Callable[[Callable], None], urgent: bool) -> None:
        if self._system is None:
            raise CommandError(what, "NO_SYSTEM")
        t0 = time.monotonic()
        if urgent:
            await self._async_call(what, start)
        else:
            async with self._cmd_lock:
                await self._async_call(what, start)
        log.info("command_done", command=what, took_s=round(time.monotonic() - t0, 3))

    async def start_offboard(self) -> None:
        assert self._off is not None
        await self._command("offboard.start", lambda cb: self._off.start_async(cb), urgent=False)  # type: ignore[union-attr]

    async def stop_offboard(self, urgent: bool = True) -> None:
        """Stop the stream; MAVSDK then commands Hold (and waits for its ack)."""
        off = self._off
        if off is None:
            raise CommandError("offboard.stop", "NO_SYSTEM")
        with self._send_lock:
            self.streaming = False
            self.stream_since_mono = math.inf
        await self._command("offboard.stop", lambda cb: off.stop_async(cb), urgent=urgent)

    async def hold(self, urgent: bool = True) -> None:
        await self._command("action.hold", lambda cb: self._act.hold_async(cb), urgent=urgent)  # type: ignore[union-attr]

    async def land(self, urgent: bool = True) -> None:
        await self._command("action.land", lambda cb: self._act.land_async(cb), urgent=urgent)  # type: ignore[union-attr]

    async def arm(self) -> None:
        hb, _ = self.heartbeat.get()
        mode = hb[1] if hb else "UNKNOWN"
        if mode in NO_ARM_MODES or mode == "UNKNOWN":
            # action.arm() aborts the process in MISSION/RTL when MAVSDK's switch to Hold is refused
            raise CommandError("action.arm", f"REFUSED_IN_{mode}")
        await self._command("action.arm", lambda cb: self._act.arm_async(cb), urgent=False)  # type: ignore[union-attr]

    async def set_mode(self, name: str) -> None:
        """DO_SET_MODE to a PX4 mode by MAVSDK name (e.g. "POSCTL", "HOLD")."""
        if name not in MODE_IDS or self._md is None:
            raise CommandError("set_mode", f"UNKNOWN_MODE_{name}")
        main, sub = MODE_IDS[name]
        # Addressed to the autopilot we attached to: PX4 SITL instance N is system N + 1, and a
        # DO_SET_MODE for system 1 is ignored (or taken by another vehicle) there.
        fields = {"target_system": self._sysid, "target_component": 1, "command": 176, "confirmation": 0,
                  "param1": 1.0, "param2": float(main), "param3": float(sub), "param4": 0.0, "param5": 0.0, "param6": 0.0, "param7": 0.0}
        msg = MavlinkMessage("COMMAND_LONG", 0, 0, self._sysid, 1, json.dumps(fields))
        loop = asyncio.get_running_loop()
        fut: asyncio.Future = loop.create_future()

        def cb(result: Any, ack: Any, _ud: Any) -> None:
            loop.call_soon_threadsafe(_set_if_pending, fut, (result, ack))

        async with self._cmd_lock:
            self._md.send_command_async(msg, cb)
            try:
                result, ack = await asyncio.wait_for(fut, self.cfg.command_timeout_s)
            except asyncio.TimeoutError:
                raise CommandError("set_mode", "TIMEOUT") from None
        if result.name != "SUCCESS":
            raise CommandError("set_mode", result.name)
        mav_result = json.loads(ack.fields_json).get("result", -1) if ack.fields_json else -1
        if mav_result != 0:
            raise CommandError("set_mode", f"MAV_RESULT_{mav_result}")

    # ---- params ----
    def _get_param_blocking(self, name: str) -> float | None:
        par = self._par
        if par is None:
            return None
        try:
            return float(par.get_param_float(name))
        except ParamError as e:
            if e.result.name not in ("WRONG_TYPE", "TYPE_MISMATCH"):
                return None
        try:
            return float(par.get_param_int(name))
        except ParamError:
            return None

    async def read_params(self, names: tuple[str, ...] = STARTUP_PARAMS) -> dict[str, float]:
        """Read parameters one by one on the dedicated param thread (missing ones are left out)."""
        out: dict[str, float] = {}
        for n in names:
            v = await self._param_pool.run(self._get_param_blocking, n)
            if v is not None:
                out[n] = v
        self.params.update(out)
        return out


class _DaemonWorker:
    """One daemon thread running blocking binding calls in order (params, connection set-up).

    Not a ThreadPoolExecutor: its threads are joined at interpreter exit, and a parameter read
    blocked in C for seconds would then hold up the 2 s shutdown."""

    def __init__(self, name: str) -> None:
        self._q: queue.Queue = queue.Queue()
        self._thread = threading.Thread(target=self._work, name=name, daemon=True)
        self._thread.start()

    def _work(self) -> None:
        while True:
            item = self._q.get()
            if item is None:
                return
            fn, args, loop, fut = item
            if loop is None:  # submitted: nobody awaits it
                try:
                    fn(*args)
                except Exception:  # noqa: BLE001 -- the function reports its own errors
                    pass
                continue
            try:
                res = fn(*args)
            except BaseException as e:  # handed to the awaiting coroutine
                loop.call_soon_threadsafe(_set_exc_if_pending, fut, e)
            else:
                loop.call_soon_threadsafe(_set_if_pending, fut, res)

    def submit(self, fn: Callable[[], Any]) -> None:
        """Run ``fn()`` on the thread, nobody waiting for it (its errors are its own business)."""
        self._q.put((fn, (), None, None))

    async def run(self, fn: Callable[..., Any], *args: Any) -> Any:
        loop = asyncio.get_running_loop()
        fut = loop.create_future()
        self._q.put((fn, args, loop, fut))
        return await fut

    def stop(self) -> None:
        self._q.put(None)


def _set_exc_if_pending(fut: asyncio.Future, exc: BaseException) -> None:
    if not fut.done():
        fut.set_exception(exc)


def _set_if_pending(fut: asyncio.Future, value: Any) -> None:
    if not fut.done():
        fut.set_result(value)


def check_vehicle_params(params: dict[str, float], profile_hover_thrust: float, hover_warn_diff: float = 0.08) -> list[tuple[str, dict[str, Any]]]:
    """Warnings (event, fields) about vehicle settings that matter to us."""
    out: list[tuple[str, dict[str, Any]]] = []
    act = params.get("COM_OBL_RC_ACT")
    if act is not None and int(act) != 5:
        names = {0: "Position", 1: "Altitude", 2: "Manual", 3: "Return", 4: "Land", 5: "Hold", 6: "Terminate", 7: "Disarm"}
        out.append(("px4_offboard_loss_action_not_hold", {"COM_OBL_RC_ACT": int(act), "action": names.get(int(act), "?"),
                    "hint": "set COM_OBL_RC_ACT=5 so that PX4 holds position when our setpoints stop (with 0 and no RC it descends without holding position)"}))
    hover = params.get("MPC_THR_HOVER")
    if hover is not None and abs(hover - profile_hover_thrust) > hover_warn_diff:
        out.append(("profile_hover_thrust_far_from_vehicle", {"MPC_THR_HOVER": round(hover, 3), "profile": round(profile_hover_thrust, 3)}))
    loss_t = params.get("COM_OF_LOSS_T")
    if loss_t is not None and loss_t > 2.0:
        out.append(("px4_offboard_loss_timeout_long", {"COM_OF_LOSS_T": loss_t}))
    if params.get("COM_RC_OVERRIDE") is not None and int(params["COM_RC_OVERRIDE"]) & 2:
        out.append(("px4_rc_override_in_offboard", {"COM_RC_OVERRIDE": int(params["COM_RC_OVERRIDE"]), "note": "stick motion takes the vehicle out of OFFBOARD"}))
    return out
