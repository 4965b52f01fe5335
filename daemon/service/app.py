"""The daemon: vehicle + control task + watchdog + supervisor + control socket, in one asyncio loop.

One event loop, one control task at a fixed rate. Each tick: take the newest vehicle samples,
compute the control law when we command, build the supervisor's observation, step the
supervisor, carry out its actions, and send the attitude setpoint last (only if the supervisor
still says we command). Commands from the socket are handled between ticks (asyncio runs one
thing at a time), so a setpoint change, a profile switch or a SIGHUP reload can never land in
the middle of a tick.
"""

from __future__ import annotations

import asyncio
import dataclasses
import datetime as _dt
import math
import os
import signal
import time
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import structlog

from daemon import commands as C
from daemon import sdnotify
from daemon.config import Config, ConfigError, load_config
from daemon.control.controller import PositionController
from daemon.control.land_detector import GroundContactState, ground_contact_step
from daemon.flightlog.recorder import TickTiming, from_log_config
from daemon.control.types import (
    ControlInput,
    ControlOutput,
    Follow,
    Land,
    Mode,
    OffboardSetpoint,
    Sticks,
    Takeoff,
    VehicleState,
    Waypoints,
    make_vehicle_state,
)
from daemon.service import notice as N
from daemon.service import outcome as O
from daemon.service import supervisor as S
from daemon.service.control_task import LoopClock, Watchdog, control_dt
from daemon.service.timer import DeadlineTimer
from daemon.vehicle import telemetry as tm
from daemon.vehicle.link import CommandError, LinkConfig, Vehicle, check_vehicle_params

log = structlog.get_logger("offboardd")
_isf = math.isfinite

CENTRE = Sticks(0.0, 0.0, 0.0, 0.5)
LAND_IDLE_THRUST = 0.0  # the end of our land, from ground contact (see _tick)
ARM_TEXT_WAIT_S = 0.3  # after a refused arm, how long PX4's reason may still take to arrive
STREAM_BEFORE_START_S = 1.0  # PX4 wants the setpoint stream for about a second before OFFBOARD
IDLE_TICK_HZ = 10.0  # not commanding: status, link and fallback checks; the vehicle flies itself
STANDBY_AFTER_S = 2.0  # not commanding this long -> standby stream rates (a quick re-engage keeps them)
JUMP_CHECK_MAX_DT_S = 0.5  # beyond this gap between samples the velocity no longer predicts the position


def unexplained_jump_m(prev: tm.Odometry, od: tm.Odometry) -> float:
    """|dpos - v dt| between two consecutive estimates (vehicle timestamps), 0 when not judgeable.

    The mean of both velocities explains a steady acceleration too. Not judged: a gap longer
    than JUMP_CHECK_MAX_DT_S (link loss: position_stale covers it), time standing still or going
    backwards (a reboot), and non-finite samples (estimate_invalid covers those).
    """
    dt = od.t_s - prev.t_s
    if not (math.isfinite(dt) and 0.0 < dt <= JUMP_CHECK_MAX_DT_S):
        return 0.0
    p0, p1 = tm.floats(prev.pos_ned), tm.floats(od.pos_ned)
    v0, v1 = tm.floats(prev.vel_ned), tm.floats(od.vel_ned)
    miss = [b - a - 0.5 * (va + vb) * dt for a, b, va, vb in zip(p0, p1, v0, v1)]
    return math.sqrt(sum(m * m for m in miss)) if all(math.isfinite(m) for m in miss) else 0.0


def standby_position_hz(cfg: Config) -> float:
    """The standby position rate: the configured one, but at least 2.5 samples per stale bound
    (an engage is refused, and an engaging vehicle fails safe, on a sample older than the bound),
    and never above the control rate. 0: no standby rates."""
    hz = cfg.connection.standby_position_hz
    if hz <= 0:
        return 0.0
    f = cfg.failsafe
    return min(cfg.control.rate_hz, max(hz, 2.5 / min(f.position_stale_s, f.attitude_stale_s)))


# A fault hook for the systemd tests (tests/systemd/test_real_flight.py): with this variable set
# to N seconds, SIGUSR2 blocks the event loop for N s, as a hung call in the loop would (the
# watchdog thread, MAVSDK's threads and systemd's watchdog see a real hang). Unset (always, on a
# vehicle) there is no handler and nothing changes.
TEST_HANG_ENV = "OFFBOARDD_TEST_HANG_S"
TEST_HANG_MAX_S = 600.0


def hang_hook_seconds(env: dict[str, str] | os._Environ[str]) -> float | None:
    """$OFFBOARDD_TEST_HANG_S as seconds in (0, 600], else None (unset or not a valid number)."""
    raw = env.get(TEST_HANG_ENV, "")
    try:
        s = float(raw)
    except ValueError:
        return None
    return s if 0.0 < s <= TEST_HANG_MAX_S else None


def arm_refusal_reason(result: str, px4_words: list[str]) -> str:
    """A refused arm in PX4's words when it gave some, with MAVSDK's result name after them."""
    return f"{'; '.join(px4_words)} ({result})" if px4_words else result


def limits_from_config(cfg: Config) -> S.Limits:
    f = cfg.failsafe
    g = f.geofence
    return S.Limits(
        position_stale_s=f.position_stale_s,
        attitude_stale_s=f.attitude_stale_s,
        reset_jump_max_m=f.reset_jump_max_m if f.reset_jump_max_m > 0 else None,
        loop_stall_s=f.loop_stall_s,
        tracking_error_max_m=f.tracking_error_max_m,
        tracking_error_time_s=f.tracking_error_time_s,
        tilt_max_deg=f.tilt_max_deg,
        battery_land_pct=f.battery_land_pct if f.battery_land_pct > 0 else None,
        link_lost_s=f.link_lost_s,
        link_latency_max_s=f.link_latency_max_s if f.link_latency_max_s > 0 else None,
        rc_lost_s=f.rc_lost_s,
        geofence_north_m=tuple(g.north_m) if g.enabled else None,  # type: ignore[arg-type]
        geofence_east_m=tuple(g.east_m) if g.enabled else None,  # type: ignore[arg-type]
        geofence_down_m=tuple(g.down_m) if g.enabled else None,  # type: ignore[arg-type]
    )


def rc_map_from_config(cfg: Config, vehicle_params: dict[str, float]) -> tm.RcMap:
    rc = cfg.rc
    modes = tuple(Mode[m] for m in rc.mode_switch_modes) + (Mode.POSCTL,) * 3
    base = tm.RcMap(roll=rc.roll, pitch=rc.pitch, yaw=rc.yaw, throttle=rc.throttle, mode_switch=rc.mode_switch,
                    switch_modes=modes[:3], pwm_min_us=rc.pwm_min, pwm_max_us=rc.pwm_max)  # type: ignore[arg-type]
    if rc.source == "vehicle":
        return tm.rc_map_from_params(vehicle_params, base)
    return base


@dataclass
class Source:
    """What the controller is asked to fly in the current mode (replaced, never mutated)."""

    kind: str  # hold | goto | waypoints | velocity | follow | takeoff | land | sticks
    offboard: OffboardSetpoint | None = None
    auto: Takeoff | Land | Waypoints | Follow | None = None
    expires_mono: float = math.inf  # velocity / follow time to live
    follow_t_mono: float = math.nan  # when the follow target was measured (extrapolated from it)


class App:
    def __init__(self, cfg: Config, config_path: str | None = None, *, socket_path: str | None = None, env: dict[str, str] | None = None,
                 overrides: dict[str, Any] | None = None) -> None:
        self.cfg = cfg
        self.overrides = {k: v for k, v in (overrides or {}).items() if v is not None}  # --profile/--connect, kept across reloads
        self.config_path = config_path
        self.env = env
        self.profile = cfg.control.profile
        self.controller = PositionController(cfg.params(self.profile))
        self.sv = S.Supervisor(limits=limits_from_config(cfg))
        self.vehicle = Vehicle(LinkConfig(url=cfg.connection.url, rate_hz=cfg.control.rate_hz,
                                          unused_streams_off=cfg.connection.unused_streams_off,
                                          standby_position_hz=standby_position_hz(cfg),
                                          system_timeout_s=cfg.connection.system_timeout_s,
                                          retry_backoff_max_s=cfg.connection.retry_backoff_max_s,
                                          command_timeout_s=cfg.connection.command_timeout_s))
        from daemon.config import socket_path as _sp

        self.socket_path = socket_path or _sp(cfg, env)
        self.source: Source | None = None
        self.virtual_sticks: Sticks = CENTRE
        self.sticks_virtual = False
        self.sticks_expires_mono = math.inf  # virtual sticks fall back to centre (hold) after this
        self.last_out: ControlOutput | None = None
        self.last_state: VehicleState | None = None
        self.last_snap: tm.Snapshot | None = None
        self.clock = self._new_clock()
        self.watchdog = Watchdog(cfg.failsafe.loop_stall_s, self._on_stall_thread, lambda: self._commanding_flag)
        self._commanding_flag = False
        self._t_ctrl: float | None = None  # estimate time the law last ran on
        self._out_fresh: ControlOutput | None = None  # its output, re-sent until a new estimate
        self.computed = 0
        self._prev_odom: tm.Odometry | None = None
        self._reset_jump_m = 0.0
        self._pos_valid_of: tm.Snapshot | None = None
        self._input_cache: tuple[Source | None, Mode, ControlInput] | None = None  # _control_input's last (source, mode, input)
        self._pos_valid_v = False
        self._estimate_jump_m = 0.0
        self._tasks: set[asyncio.Task] = set()
        self._stop = asyncio.Event()
        self._server: Any = None
        self._ready_sent = False
        self._reload_task: asyncio.Task | None = None
        self._reloads_asked = 0
        self.reloads_done = 0  # SIGHUPs handled (applied or rejected)
        self._last_wd_notify = 0.0
        self._last_status_text = ""
        self._last_tick_mono = time.monotonic()
        self._timer: DeadlineTimer | None = None
        self._waiting_sample = False  # the control task sleeps and wants a wake-up on a new sample
        self._seen_count = 0  # ODOMETRY count the last tick saw
        self._idle_since = time.monotonic()  # not commanding since
        self._law_waits_since = math.nan  # commanding, law held until control-rate samples flow
        self.param_warnings: list[dict[str, Any]] = []
        self.rc_map = rc_map_from_config(cfg, {})
        self.exit_code = 0
        self.recorder = from_log_config(cfg.log)  # ULog per engaged flight (None: off)
        # command outcomes: every accepted command that changes what is flown gets an id; the
        # tracked ones (outcome.TRACKED) are judged every tick until they succeed or fail
        self.book = O.Book()
        self._source_owner: tuple[int, str, float] | None = None  # (id, name, when) of the command whose source is flown
        self._law_mono = -math.inf  # when the law last ran on a new estimate
        self.last_refused: dict[str, Any] | None = None
        self.last_failed: dict[str, Any] | None = None
        self._gcs_budget = N.Budget()
        self._ground = GroundContactState()  # the daemon's land: PX4's ground-contact stage
        self._ground_t = -math.inf  # law output time the stage was last stepped on
        self._ground_vt = -math.inf  # vehicle time (estimate timestamp) of that step

    # ------------------------------------------------------------------ lifecycle
    async def run(self) -> int:
        loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, self.request_stop, sig.name)
        loop.add_signal_handler(signal.SIGHUP, self.reload)
        hang_s = hang_hook_seconds(os.environ if self.env is None else self.env)
        if hang_s is not None:
            loop.add_signal_handler(signal.SIGUSR2, self._test_hang, hang_s)
            log.warning("test_hang_armed", signal="SIGUSR2", seconds=hang_s, why=f"${TEST_HANG_ENV} is set (a test hook)")
        from daemon.service.socket_server import IDLE_TIMEOUT_S, serve

        # socket.idle_timeout_s is not a config key (yet): the constant unless CONFIG adds one
        idle_s = getattr(self.cfg.socket, "idle_timeout_s", IDLE_TIMEOUT_S)
        self._server = await serve(self, self.socket_path, self.cfg.socket.mode, self.cfg.socket.max_clients, idle_s)
        await self.vehicle.start()
        self.vehicle.on_connection_change = self._on_connection_change
        log.info("offboardd_started", socket=self.socket_path, url=self.cfg.connection.url, profile=self.profile, rate_hz=self.cfg.control.rate_hz)
        self.watchdog.start()
        ctl = asyncio.create_task(self._control_loop(), name="control")
        try:
            await self._stop.wait()
        finally:
            await self._shutdown(ctl)
        return self.exit_code

    def _test_hang(self, seconds: float) -> None:
        # deliberately blocks the event loop: the control loop, the socket and sd_notify stop
        log.error("test_hang", seconds=seconds)
        time.sleep(seconds)

    def request_stop(self, why: str = "stop") -> None:
        log.info("stop_requested", signal=why, state=self.sv.state.value)
        self._stop.set()

    async def _shutdown(self, ctl: asyncio.Task) -> None:
        t0 = time.monotonic()
        sdnotify.stopping(f"stopping ({self.sv.state.value})", env=self.env)
        ctl.cancel()
        try:
            await ctl
        except (asyncio.CancelledError, Exception):
            pass
        self.watchdog.stop()
        flying_ours = self.last_snap is not None and self.last_snap.flight_mode == "OFFBOARD" and self.vehicle.streaming
        if self.sv.commanding or flying_ours:
            # Hand the vehicle to Hold before we go: stop() ends the stream and commands Hold.
            # Not when someone else flies it (a pilot in POSCTL): that would be a mode command
            # against the pilot.
            self._commanding_flag = False
            try:
                await asyncio.wait_for(self.vehicle.stop_offboard(urgent=True), 1.2)
                log.info("shutdown_hold", result="ok", took_s=round(time.monotonic() - t0, 3))
            except (CommandError, asyncio.TimeoutError) as e:
                log.error("shutdown_hold", result=str(e) or "timeout")
                try:
                    await asyncio.wait_for(self.vehicle.hold(urgent=True), 0.4)
                except (CommandError, asyncio.TimeoutError):
                    pass
        if self._server is not None:
            await self._server.close()
        for t in list(self._tasks):
            t.cancel()
        try:
            await asyncio.wait_for(self.vehicle.close(), 0.5)
        except asyncio.TimeoutError:
            pass
        if self.recorder is not None:
            await asyncio.get_running_loop().run_in_executor(None, self.recorder.close, 0.5)
        log.info("offboardd_stopped", took_s=round(time.monotonic() - t0, 3))

    def _spawn(self, coro: Any, name: str) -> asyncio.Task:
        t = asyncio.create_task(coro, name=name)
        self._tasks.add(t)
        t.add_done_callback(self._task_done)
        return t

    def _task_done(self, t: asyncio.Task) -> None:
        self._tasks.discard(t)
        if not t.cancelled() and t.exception() is not None:
            log.error("task_failed", task=t.get_name(), error=repr(t.exception()))

    def _on_connection_change(self, connected: bool) -> None:
        if connected:
            self._spawn(self._startup_checks(), "param-check")

    async def _startup_checks(self) -> None:
        params = await self.vehicle.read_params()
        self.rc_map = rc_map_from_config(self.cfg, params)
        hover = self.cfg.params(self.profile).hover_thrust
        self.param_warnings = []
        for event, fields in check_vehicle_params(params, hover, self.cfg.control.hover_warn_diff):
            self.param_warnings.append({"event": event, **fields})
            log.warning(event, **fields)
        log.info("vehicle_params", **{k: v for k, v in params.items()})

    # ------------------------------------------------------------------ watchdog
    def _on_stall_thread(self, stalled_s: float) -> None:
        # Watchdog thread, event loop possibly blocked: stop the stream now (-> Hold).
        self._commanding_flag = False
        self.vehicle.emergency_stop_offboard()

    # ------------------------------------------------------------------ control loop
    async def _control_loop(self) -> None:
        self.clock = self._new_clock()
        timer = DeadlineTimer()
        self._timer = timer
        loop = asyncio.get_running_loop()
        vehicle = self.vehicle

        def on_sample() -> None:  # MAVSDK's callback thread, after the sample is stored
            if self._waiting_sample:
                loop.call_soon_threadsafe(timer.wake)

        vehicle.on_sample = on_sample
        log.info("loop_timer", precise=timer.precise, phase_lock=self.clock.lock, rate_hz=self.cfg.control.rate_hz,
                 sample_triggered=self.clock.sample_triggered)
        idle_deadline = time.monotonic()
        was_commanding = False
        try:
            while True:
                if self.sv.commanding and not was_commanding:
                    # from idle ticks to the control rate: deadlines from now, no old sample
                    self.clock.restart(time.monotonic(), vehicle.odom.count)
                was_commanding = self.sv.commanding
                if not self.sv.commanding:
                    # Nobody flies: a slow tick keeps status, link and fallback checks going; an
                    # engage (a socket command, on this loop) wakes it at once.
                    idle_deadline = max(idle_deadline + 1.0 / IDLE_TICK_HZ, time.monotonic() - 1.0 / IDLE_TICK_HZ)
                    await timer.sleep_until(idle_deadline)
                    if not self.sv.commanding:  # else an engage woke us: on to the control rate
                        self._tick_once(time.monotonic(), "idle")
                    continue
                clock = self.clock
                if not clock.sample_triggered:
                    await timer.sleep_until(clock.deadline)
                    now = time.monotonic()
                    clock.woke(now)
                    self._tick_once(now, "deadline")
                    continue
                # Sample-triggered: the order (flag, then count; the vehicle stores, then reads the
                # flag) means a sample is never left unseen until the deadline.
                self._waiting_sample = True
                if vehicle.odom.count == clock.seen_count:
                    await timer.sleep_until(clock.deadline)
                self._waiting_sample = False
                now = time.monotonic()
                kind = clock.poll(now, vehicle.odom.count, vehicle.odom.get()[1])
                if kind is not None:
                    self._tick_once(now, kind)
        finally:
            vehicle.on_sample = None
            self._timer = None
            timer.close()

    def _new_clock(self) -> LoopClock:
        return LoopClock(self.cfg.control.rate_hz, time.monotonic(), lock=self.cfg.control.phase_lock, arrivals=self.vehicle.odom_arrivals,
                         sample_triggered=self.cfg.control.sample_triggered)

    def _tick_once(self, now: float, kind: str = "deadline") -> None:
        """One tick at ``now``; kind: "sample" / "deadline" (commanding, the clock already recorded
        it) or "idle" (not commanding, off the clock's figures)."""
        try:
            self._tick(now)
        except Exception as e:  # a bug must not leave the vehicle flying a stale setpoint
            log.exception("tick_failed", error=repr(e))
            self._apply(S.step(self.sv, S.ControllerFault("tick_exception", repr(e)), now), now)
        if kind != "idle":
            self.clock.compute_s.append(time.monotonic() - now)

    def _law_ready(self, now: float) -> bool:
        """Commanding, and the samples come at the control rate (an engage from standby raised them:
        until they flow the law is held, so its first tick has fresh samples and a true dt)."""
        if self.vehicle.fast_ready(now):
            if not math.isnan(self._law_waits_since):
                log.info("stream_rates_raised", after_s=round(now - self._law_waits_since, 3),
                         first_fast_sample_after_s=round(self.vehicle.fast_up_s, 3) if math.isfinite(self.vehicle.fast_up_s) else None,
                         timed_out=not self.vehicle.fast_ready_mono <= now)
                self._law_waits_since = math.nan
            return True
        if math.isnan(self._law_waits_since):
            self._law_waits_since = now
        return False

    def _tick(self, now: float) -> None:
        if not self.sv.commanding and self.vehicle.fast and now - self._idle_since > STANDBY_AFTER_S:
            self.vehicle.set_fast(False)  # nobody flies: standby stream rates
        gap = now - self._last_tick_mono
        self._last_tick_mono = now
        self.watchdog.beat()
        stalled = self.watchdog.take()
        if stalled is not None:
            log.error("loop_stalled", stalled_s=round(max(gap, stalled), 3), bound_s=self.cfg.failsafe.loop_stall_s)
            self._apply(S.step(self.sv, S.LoopStalled(max(gap, stalled)), now), now)

        snap = self.vehicle.snapshot(now)
        self.last_snap = snap
        state = self._vehicle_state(snap)
        self.last_state = state
        out: ControlOutput | None = None
        finite = True
        if self.sv.commanding and state is not None and self._law_ready(now):
            # The law runs once per new estimate, with dt between the estimates' own timestamps
            # (like PX4's mc_pos_control). A tick without a new sample re-sends the last output:
            # running the law on the same sample and then on the next one with a ~2 ms dt would
            # turn the velocity derivative into spikes.
            fresh = self._t_ctrl is None or self._out_fresh is None or state.t_s != self._t_ctrl
            if fresh:
                dt = control_dt(state.t_s, self._t_ctrl, self.clock.period_s)
                self._t_ctrl = state.t_s
                inputs = self._control_input(now, state)
                t_c = time.monotonic()
                try:
                    out = self.controller.update(state, inputs, dt)
                except Exception as e:
                    log.exception("controller_failed", error=repr(e))
                    self._apply(S.step(self.sv, S.ControllerFault("controller_exception", repr(e)), now), now)
                    out = None
                if self.recorder is not None:
                    self.recorder.record_tick(now, state, inputs, dt, out, TickTiming(
                        jitter_s=self.clock.jitter_s[-1] if self.clock.jitter_s else math.nan, state_age_s=snap.odom_age_s,
                        compute_s=time.monotonic() - t_c, pos_arrival_s=now - snap.odom_age_s, att_arrival_s=now - snap.att_age_s,
                        overruns=self.clock.overruns), vehicle_mode=snap.flight_mode)
                self._out_fresh = out
                self._law_mono = now
                self.clock.state_age_s.append(snap.odom_age_s)
                self.computed += 1
            else:
                out = self._out_fresh
            if out is not None:
                finite = _isf(out.roll_rad) and _isf(out.pitch_rad) and _isf(out.yaw_rad) and _isf(out.thrust)
                self.last_out = out
        obs = self._observation(snap, state, out, finite, now)
        self._apply(S.step(self.sv, S.Tick(obs), now), now)
        self._judge_outcomes(now)

        # the setpoint goes out last, and only if we still command after this tick's decisions
        self._commanding_flag = self.sv.commanding
        if self.sv.commanding and out is not None and finite and self.watchdog.tripped_s is None:
            if self._landing_idle(out, state):
                # on the ground at the end of our land: idle thrust, level, as PX4's own land
                # does at ground contact, so PX4's land detector and auto-disarm follow at once.
                # Zero, not MPC_THR_MIN: without climb-rate control (attitude offboard) PX4's land
                # detector counts the thrust as minimal only below MPC_MANTHR_MIN + 0.01 (0.09);
                # at 0.12 real PX4 never reported landed (measured 2026-12-17, > 140 s).
                self.vehicle.send_attitude(0.0, 0.0, math.degrees(out.yaw_rad), LAND_IDLE_THRUST)
            else:
                self.vehicle.send_attitude(math.degrees(out.roll_rad), math.degrees(out.pitch_rad), math.degrees(out.yaw_rad), min(1.0, max(0.0, out.thrust)))
        self._notify(now)

    def _landing_idle(self, out: ControlOutput, state: VehicleState | None) -> bool:
        """Our land task on the ground (PX4's ground-contact stage, judged on each new law
        output): from then on idle thrust until the vehicle disarms or the task changes."""
        src = self.source
        if src is None or src.kind != "land" or self.sv.mode != Mode.AUTO or state is None:
            self._ground, self._ground_t, self._ground_vt = GroundContactState(), -math.inf, -math.inf
            return False
        if out is self._out_fresh and self._law_mono == self._ground_t:
            return self._ground.contact
        p = self.controller.params
        # Time on the vehicle's clock (the estimates' own timestamps), like PX4's land detector:
        # the wall time between two law runs shrinks or stretches with the host's load. A gap is
        # counted up to 0.25 s (missed samples: the condition is only seen at both ends).
        vt = state.t_s
        dt = vt - self._ground_vt if math.isfinite(self._ground_vt) and math.isfinite(vt) else 0.0
        self._ground_t, self._ground_vt = self._law_mono, vt
        v = np.asarray(state.vel_ned, dtype=float).tolist()
        was = self._ground.contact
        self._ground = ground_contact_step(self._ground, float(np.asarray(out.vel_sp_ned)[2]), (v[0], v[1], v[2]),
                                           min(max(dt, 0.0), 0.25), p.land_speed, p.lnd_z_vel_max, p.lnd_xy_vel_max)
        if self._ground.contact and not was:
            log.info("land_ground_contact", action="idle thrust", thrust=LAND_IDLE_THRUST, after_s=round(self._ground.since_s, 3))
        return self._ground.contact

    def _vehicle_state(self, snap: tm.Snapshot) -> VehicleState | None:
        od = snap.odom
        self._reset_jump_m = 0.0
        self._estimate_jump_m = 0.0
        if od is None or snap.q_ned_frd is None:
            return None
        pos = np.array(od.pos_ned, dtype=float)
        if not self._snap_pos_valid(snap):
            pos = np.full(3, np.nan)
        # estimator reset: how far the estimate jumped (beyond what the velocity explains)
        prev = self._prev_odom
        if prev is not None and od is not prev and od.reset_counter != prev.reset_counter:
            dt = max(0.0, od.t_s - prev.t_s) if math.isfinite(od.t_s - prev.t_s) else 0.0
            pred = np.asarray(prev.pos_ned) + np.nan_to_num(np.asarray(prev.vel_ned)) * min(dt, 0.2)
            jump = np.asarray(od.pos_ned) - pred
            self._reset_jump_m = float(np.linalg.norm(np.nan_to_num(jump)))
            log.info("estimator_reset", counter=od.reset_counter, jump_m=round(self._reset_jump_m, 3))
        elif prev is not None and od is not prev:
            # No reset counted, yet the estimate moved by more than its own velocity explains: an
            # estimator (or a link) that jumps without saying so must not be flown as a real move.
            self._estimate_jump_m = unexplained_jump_m(prev, od)
            bound = self.sv.limits.reset_jump_max_m
            if bound is not None and self._estimate_jump_m > max(bound, S.ESTIMATE_JUMP_FLOOR_M):
                log.warning("estimate_jump", jump_m=round(self._estimate_jump_m, 3), dt_s=round(od.t_s - prev.t_s, 4),
                            counter=od.reset_counter, bound_m=bound)
        self._prev_odom = od
        q = np.asarray(snap.q_ned_frd, dtype=float)
        return make_vehicle_state(od.t_s, pos, np.array(od.vel_ned, dtype=float), q, tm.yaw_of(q), snap.armed, od.reset_counter, od.reset_counter)

    def _snap_pos_valid(self, snap: tm.Snapshot) -> bool:
        """_pos_valid once per snapshot (the state and the observation both ask)."""
        if self._pos_valid_of is not snap:
            self._pos_valid_of, self._pos_valid_v = snap, self._pos_valid(snap)
        return self._pos_valid_v

    @staticmethod
    def _pos_valid(snap: tm.Snapshot) -> bool:
        od = snap.odom
        if od is None or not snap.healthy:
            return False
        # finite and physically plausible for a multicopter (not a corrupted or runaway estimate);
        # plain floats: twice per tick, and numpy's per-call cost dominates on 3-vectors
        px, py, pz = tm.floats(od.pos_ned)
        vx, vy, vz = tm.floats(od.vel_ned)
        # abs(nan) < bound is False, so these also reject NaN; an infinity fails the bound too
        return abs(px) < 1e5 and abs(py) < 1e5 and abs(pz) < 1e5 and abs(vx) < 100.0 and abs(vy) < 100.0 and abs(vz) < 100.0

    def _control_input(self, now: float, state: VehicleState) -> ControlInput:
        mode = self.sv.mode or Mode.OFFBOARD
        if mode in S.STICK_MODES:
            return ControlInput(mode, sticks=self._sticks())
        src = self.source
        cached = self._input_cache
        if cached is not None and cached[0] is src and cached[1] is mode:
            # the same source in the same mode (a Source is replaced, never mutated): the same
            # input as last tick, without re-checking it and re-building it on every tick
            return cached[2]
        if src is None or (mode == Mode.AUTO and src.auto is None) or (mode == Mode.OFFBOARD and src.offboard is None) or not np.all(np.isfinite(self._src_pos(src, mode))):
            src = self._hold_source(state)  # fixed once, not re-made every tick
            self.source = src
        if mode == Mode.AUTO:
            task = src.auto
            if isinstance(task, Follow) and math.isfinite(src.follow_t_mono):
                ahead = min(now - src.follow_t_mono, 1.0)  # extrapolate the target since its update
                pos, vel, acc = np.asarray(task.target_pos_ned), np.asarray(task.target_vel_ned), np.asarray(task.target_acc_ned)
                if np.all(np.isfinite(acc)):
                    task = replace(task, target_pos_ned=pos + vel * ahead + 0.5 * acc * ahead * ahead, target_vel_ned=vel + acc * ahead)
                else:
                    task = replace(task, target_pos_ned=pos + vel * ahead)
            inp = ControlInput(Mode.AUTO, auto=task)
            if task is src.auto:  # not a followed target extrapolated to now
                self._input_cache = (src, mode, inp)
            return inp
        inp = ControlInput(Mode.OFFBOARD, offboard=src.offboard)
        self._input_cache = (src, mode, inp)
        return inp

    @staticmethod
    def _src_pos(src: Source, mode: Mode) -> np.ndarray:
        """The held position of a hold source (must be finite); zeros for the other kinds."""
        if src.kind != "hold":
            return np.zeros(3)
        if mode == Mode.AUTO and isinstance(src.auto, Waypoints):
            return np.array(src.auto.points_ned_yaw[0][:3])
        return np.asarray(src.offboard.pos_ned if src.offboard is not None else np.full(3, np.nan))

    def _sticks(self) -> Sticks:
        snap = self.last_snap
        if not self.sticks_virtual and snap is not None and snap.rc_fields is not None and self.rc_map.sticks_mapped:
            s = tm.sticks_from_rc(snap.rc_fields, self.rc_map)
            if s is not None:
                return s
        # Virtual sticks are a stream (a joystick client sends them continuously): a client
        # that stops must not leave them deflected. After the TTL they centre, which holds.
        if self.virtual_sticks != CENTRE and time.monotonic() > self.sticks_expires_mono:
            log.warning("sticks_expired", ttl_s=self.cfg.failsafe.setpoint_ttl_s, sticks=dataclasses.astuple(self.virtual_sticks))
            self.virtual_sticks = CENTRE
        return self.virtual_sticks

    def _sticks_from_rc(self) -> bool:
        snap = self.last_snap
        return not self.sticks_virtual and self.rc_map.sticks_mapped and snap is not None and (snap.rc_fields is not None or snap.rc_lost_for_s > 0)

    def _hold_source(self, state: VehicleState | None) -> Source:
        """Hold where the vehicle is now, as an offboard setpoint and as an auto task."""
        pos = np.array(state.pos_ned, dtype=float) if state is not None else np.full(3, np.nan)
        yaw = state.yaw_rad if state is not None else math.nan
        p = self.controller.params
        wp = Waypoints(((float(pos[0]), float(pos[1]), float(pos[2]), yaw),), p.xy_cruise, p.acceptance_radius_m)
        return Source("hold", offboard=OffboardSetpoint(pos_ned=pos, yaw_rad=yaw), auto=wp)

    def _observation(self, snap: tm.Snapshot, state: VehicleState | None, out: ControlOutput | None, finite: bool, now: float) -> S.Observation:
        pos = tuple(tm.floats(snap.odom.pos_ned)) if snap.odom is not None else (math.nan,) * 3
        tracking = math.nan
        # Tracking error against a setpoint that stands still (or a followed target): during a
        # takeoff ramp or on the way to a waypoint, the law's setpoint is the goal, not a track.
        kind = self.source.kind if self.source is not None else None
        tracked = kind in ("hold", "follow") or (kind in ("goto", "waypoints", "takeoff") and out is not None and out.auto_done)
        if out is not None and state is not None and tracked:
            sx, sy, sz = np.asarray(out.pos_sp_ned, dtype=float).tolist()
            px, py, pz = state.pos_ned.tolist()
            tracking = math.sqrt((sx - px) ** 2 + (sy - py) ** 2 + (sz - pz) ** 2)
            if not _isf(tracking):
                tracking = math.nan  # a NaN setpoint axis (or estimate): no tracking error
        overdue = -math.inf
        if self.source is not None and math.isfinite(self.source.expires_mono) and self.sv.mode in (Mode.OFFBOARD, Mode.AUTO):
            overdue = now - self.source.expires_mono
        rc_mode = tm.mode_from_rc(snap.rc_fields, self.rc_map) if snap.rc_fields is not None else None
        return S.make_observation(
            connected=snap.connected,
            armed=snap.armed,
            flight_mode=snap.flight_mode,
            pos_ned=pos,  # type: ignore[arg-type]
            pos_valid=self._snap_pos_valid(snap),
            healthy=snap.healthy,
            pos_age_s=snap.odom_age_s,
            att_age_s=snap.att_age_s,
            att_valid=snap.q_ned_frd is not None,
            link_age_s=snap.link_age_s,
            link_rtt_s=snap.link_rtt_s,
            vehicle_conflict=snap.vehicle_conflict,
            reset_jump_m=self._reset_jump_m,
            estimate_jump_m=self._estimate_jump_m,
            tilt_deg=tm.tilt_deg_of(snap.q_ned_frd) if snap.q_ned_frd is not None else 0.0,
            tracking_error_m=tracking,
            output_finite=finite,
            setpoint_overdue_s=overdue,
            rc_available=snap.rc_available,
            rc_lost_for_s=snap.rc_lost_for_s,
            sticks_from_rc=self._sticks_from_rc(),
            battery_pct=snap.battery_pct,
            rc_mode=rc_mode,
            streaming=self.vehicle.streaming,
            heartbeat_t_s=now - snap.link_age_s,
            armable=snap.armable,
            home_ok=snap.home_ok,
            arm_problems=self.vehicle.arm_problems(now) if not snap.armable else (),
            health_reported=self._health_reported(snap),
        )

    def _health_reported(self, snap: tm.Snapshot) -> bool:
        return snap.armable or (snap.health_known and tm.health_reported(self.vehicle.health.get()[0]))

    # ------------------------------------------------------------------ supervisor actions
    def _apply(self, st: S.Step, now: float) -> None:
        was_commanding = self.sv.commanding
        self.sv = st.sv
        rec = self.recorder
        for a in st.actions:
            if isinstance(a, S.Log):
                getattr(log, a.level)(a.event, **a.fields)
                if rec is not None:
                    rec.event(a.event, now, **a.fields)
            elif isinstance(a, S.ResetController):
                self._restart_controller(a.reason)
            elif isinstance(a, S.SetMode):
                self._on_set_mode(a)
            elif isinstance(a, S.Arm):
                self._spawn(self._do_arm(), "arm")
            elif isinstance(a, S.StartOffboard):
                self._spawn(self._do_start_offboard(), "offboard-start")
            elif isinstance(a, S.CommandFallback):
                self._commanding_flag = self.sv.commanding
                self._spawn(self._do_fallback(a.kind, a.reason), f"fallback-{a.kind}")
            elif isinstance(a, S.Notify):
                self.notify_gcs(a.severity, a.text, now)
        if self.sv.commanding != was_commanding:
            if self.sv.commanding:  # control-rate samples from now; the watchdog watches again
                self.vehicle.set_fast(True)
                self._commanding_flag = True
                self.watchdog.beat()
                self.watchdog.wake()
                if self._timer is not None:
                    self._timer.wake()  # end the idle tick's sleep
            else:
                self._idle_since = now
        if rec is not None and self.sv.commanding != was_commanding:
            if self.sv.commanding:  # a flight for us begins: one log file per engagement
                rec.start_flight(self.controller.params, {"profile": self.profile, "url": self.cfg.connection.url,
                                                          "mode": self.sv.mode.name if self.sv.mode else ""}, self.controller)
            else:
                rec.end_flight()

    def _in_air(self) -> bool:
        snap, out = self.last_snap, self.last_out
        if snap is None or not snap.armed:
            return False
        return snap.landed_state in ("IN_AIR", "LANDING", "TAKING_OFF") or (out is not None and not out.landed)

    def _restart_controller(self, reason: str) -> None:
        """Reset the law: fully on the ground; in the air only integrators, held setpoints and
        filters. ``PositionController.reset()`` means "disarmed on the ground": after it, a law
        engaged in flight would spool down as if before a takeoff and drop the vehicle."""
        self._t_ctrl = None
        self._out_fresh = None
        now = time.monotonic()
        if not self._in_air() or reason == "arming_edge":
            self.controller.reset()
            if self.recorder is not None:
                self.recorder.controller_reset(now)
            return
        self.controller.restart_in_air()
        if self.recorder is not None:
            self.recorder.controller_state(now, self.controller)

    def _on_set_mode(self, a: S.SetMode) -> None:
        # Bumpless: the new mode starts from where the vehicle is now (position hold / centred
        # sticks); the controller keeps its integrators across the switch. A command that
        # switched the mode sets its own source right after this.
        self._source_owner = None  # whatever a command set is no longer flown
        if a.new in S.STICK_MODES:
            self.virtual_sticks = CENTRE
        else:
            self.source = self._hold_source(self.last_state)
        log.info("setpoint_source", mode=a.new.name, kind=self.source.kind if self.source else None)

    async def _do_arm(self) -> None:
        t0 = time.monotonic()
        try:
            await self.vehicle.arm()
            ev: S.Event = S.ArmResult(True)
        except CommandError as e:
            # PX4 says why just before (or just after) its refusal: give its words, not only
            # MAVSDK's result name
            if e.result == "COMMAND_DENIED" and not self.vehicle.px4_texts_since(t0 - 0.5):
                await asyncio.sleep(ARM_TEXT_WAIT_S)
            words = list(dict.fromkeys(self.vehicle.px4_texts_since(t0 - 0.5) + list(self.vehicle.arm_problems())))
            reason = arm_refusal_reason(e.result, words)
            log.warning("arm_failed", result=e.result, px4_says=words)
            ev = S.ArmResult(False, reason)
        self._apply(S.step(self.sv, ev, time.monotonic()), time.monotonic())

    async def _do_start_offboard(self) -> None:
        # Setpoints must be streaming first: MAVSDK refuses start() without one, and PX4 wants
        # the stream for about a second. Counted from this engage's own setpoints: a stop()
        # from an earlier fallback may have ended the stream after our flag last said so.
        # The second counts from this engage's first setpoint: the law may wait for the
        # control-rate samples first (an engage from standby raises the stream rates).
        n0, t_first = self.vehicle.setpoints_sent, math.inf
        while self.sv.state == S.State.ENGAGING:
            if self.vehicle.setpoints_sent > n0:
                t_first = min(t_first, time.monotonic())
                if time.monotonic() - t_first >= STREAM_BEFORE_START_S:
                    break
            await asyncio.sleep(0.02)
        ev: S.Event | None = None
        for attempt in range(3):
            if self.sv.state != S.State.ENGAGING:
                return
            try:
                await self.vehicle.start_offboard()
                ev = S.OffboardStarted(True)
                break
            except CommandError as e:
                ev = S.OffboardStarted(False, e.result)
                if e.result != "NO_SETPOINT_SET":
                    break
                # a stop() (an earlier fallback completing) ended MAVSDK's stream between our
                # last setpoint and start(): the next tick restarts it
                n = self.vehicle.setpoints_sent
                while self.vehicle.setpoints_sent == n and self.sv.state == S.State.ENGAGING:
                    await asyncio.sleep(0.005)
        assert ev is not None
        if not ev.ok:
            log.warning("offboard_start_failed", result=ev.error)
        self._apply(S.step(self.sv, ev, time.monotonic()), time.monotonic())

    async def _do_fallback(self, kind: str, reason: str) -> None:
        t0 = time.monotonic()
        ok, err = True, ""
        try:
            await self.vehicle.stop_offboard(urgent=True)  # ends the stream; MAVSDK commands Hold
        except CommandError as e:
            ok, err = False, e.result
            if kind == "hold":
                try:
                    await self.vehicle.hold(urgent=True)
                    ok, err = True, ""
                except CommandError as e2:
                    err = f"{err}; hold: {e2.result}"
        if kind == "land":
            try:
                await self.vehicle.land(urgent=True)
                ok, err = True, ""
            except CommandError as e:
                ok, err = False, e.result
        log.info("fallback_commanded", kind=kind, reason=reason, ok=ok, error=err, took_s=round(time.monotonic() - t0, 3))
        self._apply(S.step(self.sv, S.FallbackResult(kind, ok, err), time.monotonic()), time.monotonic())

    # ------------------------------------------------------------------ sd_notify
    def _notify(self, now: float) -> None:
        if not self._ready_sent and self.vehicle.connected and self._server is not None:
            sdnotify.ready(f"connected, {self.sv.state.value}", env=self.env)
            self._ready_sent = True
            log.info("ready", socket=self.socket_path)
        text = self.sv.state.value + (f" {self.sv.mode.name}" if self.sv.mode else "")
        if text != self._last_status_text:
            sdnotify.status(text, env=self.env)
            self._last_status_text = text
        # WATCHDOG=1 only from a loop that ticks on time
        if now - self._last_wd_notify >= 0.5 and self.watchdog.tripped_s is None:
            late = self.clock.jitter_s[-1] if self.clock.jitter_s else 0.0
            if late < self.cfg.failsafe.loop_stall_s:
                sdnotify.watchdog(env=self.env)
                self._last_wd_notify = now

    # ------------------------------------------------------------------ reload
    def reload(self) -> None:
        """SIGHUP: re-read the config, validated first; applied between ticks without a bump.

        The file is read and parsed in a worker thread: the YAML parse takes 0.1-0.3 s on a busy
        computer, and on the event loop that stalled the control loop past failsafe.loop_stall_s
        (a real systemd showed `systemctl reload` in flight ending in a loop_stalled Hold). A
        SIGHUP during a reload reads the file once more afterwards."""
        sdnotify.reloading(env=self.env)
        self._reloads_asked += 1
        if self._reload_task is None or self._reload_task.done():
            self._reload_task = self._spawn(self._reload(), "reload")

    async def _reload(self) -> None:
        loop = asyncio.get_running_loop()
        while self.reloads_done < self._reloads_asked:
            asked = self._reloads_asked
            path = self.config_path
            try:
                loaded = await loop.run_in_executor(None, load_config, path)
                self._apply_config(loaded, path)
            except (ConfigError, KeyError) as e:
                log.error("reload_rejected", file=path, error=str(e), kept=self.cfg.source)
            self.reloads_done = asked
        sdnotify.ready(self.sv.state.value, env=self.env)

    def _apply_config(self, loaded: Config, path: str | None) -> None:
        """On the loop, between ticks. Raises ConfigError/KeyError before changing anything."""
        new = loaded.with_overrides(**self.overrides)
        # the file's profile if the file changed it, else the one flown now (a `profile`
        # command may have switched it) if it still exists
        profile = new.control.profile if (new.control.profile != self.cfg.control.profile or self.profile not in new.profiles) else self.profile
        params = new.params(profile)
        changed = [s for s in ("connection", "socket") if getattr(new, s) != getattr(self.cfg, s)]
        if changed:
            log.warning("reload_needs_restart", sections=changed)
        if new.control.rate_hz != self.cfg.control.rate_hz:
            self.clock.set_rate(new.control.rate_hz, time.monotonic())
            self.vehicle.set_rate(new.control.rate_hz)
        self.clock.sample_triggered = new.control.sample_triggered
        self.clock.lock = new.control.phase_lock and not new.control.sample_triggered
        self.profile = profile
        self.controller.set_params(params)
        if self.recorder is not None:
            self.recorder.params_changed(time.monotonic(), params)
        self.cfg = new
        self.sv = replace(self.sv, limits=limits_from_config(new))
        self.watchdog.stall_s = new.failsafe.loop_stall_s
        self.rc_map = rc_map_from_config(new, self.vehicle.params)
        log.info("reloaded", file=path, profile=self.profile)

    # ------------------------------------------------------------------ commands
    def status(self) -> dict[str, Any]:
        snap, st, out = self.last_snap, self.last_state, self.last_out
        src = self.source
        d = self.sv.as_dict()
        d["last_refused"] = dict(self.last_refused) if self.last_refused else None
        d["last_failed"] = dict(self.last_failed) if self.last_failed else None
        mono, wall = time.monotonic(), time.time()
        for key in ("last_failsafe", "last_engage_failure", "last_refused", "last_failed"):
            rec = d.get(key)
            if rec:  # monotonic times are for the daemon; people want an age and a wall-clock time
                rec["age_s"] = mono - rec["t_s"]
                rec["utc"] = _dt.datetime.fromtimestamp(wall - (mono - rec["t_s"]), _dt.timezone.utc).isoformat(timespec="milliseconds")
        return {
            **d,
            "armed": snap.armed if snap else False,
            "connected": self.vehicle.connected,
            "flight_mode": snap.flight_mode if snap else "UNKNOWN",
            "landed_state": snap.landed_state if snap else "UNKNOWN",
            "position_ned": list(snap.odom.pos_ned) if snap and snap.odom else None,
            "velocity_ned": list(snap.odom.vel_ned) if snap and snap.odom else None,
            "yaw_deg": math.degrees(st.yaw_rad) if st else None,
            "position_age_s": snap.odom_age_s if snap else None,
            "link_rtt_ms": self.vehicle.last_rtt_s() * 1e3 if self.vehicle.rtts else None,
            "battery_pct": snap.battery_pct if snap else None,
            "vehicle_ready": {"armable": snap.armable, "home_ok": snap.home_ok, "health_reported": self._health_reported(snap),
                              "arm_problems": list(self.vehicle.arm_problems()) if not snap.armable else []} if snap else None,
            "setpoint": {
                "kind": src.kind if src else None,
                "pos_sp_ned": list(out.pos_sp_ned) if out is not None and self.sv.commanding else None,
                "vel_sp_ned": list(out.vel_sp_ned) if out is not None and self.sv.commanding else None,
                "thrust": out.thrust if out is not None and self.sv.commanding else None,
                "expires_in_s": (src.expires_mono - time.monotonic()) if src and math.isfinite(src.expires_mono) else None,
                "auto_done": out.auto_done if out is not None else None,
            },
            "profile": self.profile,
            "hover_thrust": out.hover_thrust if out is not None else None,
            "loop": {**self.clock.figures(), "watchdog_trips": self.watchdog.trips, "setpoints_sent": self.vehicle.setpoints_sent, "law_runs": self.computed,
                     "streams": "flying" if self.vehicle.fast else "standby",
                     "rates_up_ms": self.vehicle.fast_up_s * 1e3 if math.isfinite(self.vehicle.fast_up_s) else None},
            "vehicle_warnings": self.param_warnings,
            "config": self.cfg.source,
        }

    def handle(self, cmd: C.Command) -> tuple[bool, Any]:
        """One parsed request -> (ok, state | error). A refused request changes nothing (but
        is remembered in ``status`` as ``last_refused``). An accepted command that changes what
        is flown gets an id; a tracked one (takeoff, engage, land, goto, waypoints, release)
        comes back with ``state["command"]`` = {id, cmd, outcome: pending} and its outcome is
        asked for with ``{"cmd": "outcome", "id": N}``."""
        if isinstance(cmd, C.OutcomeQuery):
            tr = self.book.get(cmd.id)
            if tr is None:
                return False, f"outcome: no command with id {cmd.id} (the daemon keeps the last {O.KEEP}; next id {self.book.next_id})"
            return True, tr.as_dict(time.monotonic())
        if isinstance(cmd, C.Status):
            return self._handle(cmd)
        was_commanding = self.sv.commanding
        ok, result = self._handle(cmd)
        now = time.monotonic()
        name = C.command_name(cmd)
        if not ok:
            self.last_refused = {"cmd": name, "reason": str(result), "t_s": now}
            if S.PX4_NOT_READY in str(result):  # refused because of the vehicle: the pilot should know too
                self.notify_gcs("warning", f"{name} refused: PX4 not ready to arm", now)
            return ok, result
        if isinstance(cmd, C.Profile):
            return ok, result
        cid = self.book.next_id
        self.book = replace(self.book, next_id=cid + 1)
        sets_source = isinstance(cmd, (C.Takeoff, C.Goto, C.WaypointsCmd, C.Velocity, C.FollowCmd, C.Hold)) or (isinstance(cmd, C.Land) and was_commanding)
        if sets_source:
            self._source_owner = (cid, name, now)
        if name in O.TRACKED:
            tr = self._track(cmd, cid, name, now, via_px4=isinstance(cmd, C.Land) and not was_commanding)
            self.book = self.book.add(tr)
            if isinstance(result, dict):
                result = {**result, "command": {"id": cid, "cmd": name, "outcome": tr.outcome}}
        return ok, result

    def _track(self, cmd: C.Command, cid: int, name: str, now: float, via_px4: bool) -> O.Tracked:
        st = self.last_state
        d = float(st.pos_ned[2]) if st is not None and math.isfinite(float(st.pos_ned[2])) else math.nan
        target = ""
        if isinstance(cmd, C.Takeoff):
            alt = cmd.alt_m if cmd.alt_m is not None else self.controller.params.takeoff_alt_m
            target = f"{alt:.1f} m"
        elif isinstance(cmd, C.Goto):
            target = f"({cmd.n:g}, {cmd.e:g}, {cmd.d:g})"
        elif isinstance(cmd, C.WaypointsCmd):
            n, e, dd, _ = cmd.points[-1]
            target = f"point {len(cmd.points)} of {len(cmd.points)} ({n:g}, {e:g}, {dd:g})"
        tr = O.Tracked(cid, name, now, start_d=d, target=target, via_px4=via_px4)
        return O.judge(tr, self._outcome_view(), now)  # an engage of an engaged vehicle is done already

    def _outcome_view(self) -> O.View:
        snap, out, sv = self.last_snap, self.last_out, self.sv
        st = self.last_state
        lf, ef = sv.last_failsafe, sv.last_engage_failure
        owner = self._source_owner
        return O.View(
            state=sv.state.value, mode=sv.mode.name if sv.mode else None,
            connected=self.vehicle.connected and (snap is None or snap.connected),
            armed=snap.armed if snap is not None else False,
            flight_mode=snap.flight_mode if snap is not None else "UNKNOWN",
            pos_d=float(st.pos_ned[2]) if st is not None else math.nan,
            source_owner=owner[0] if owner else None,
            src_kind=f"{owner[1]}" if owner else "a mode change",
            # done by an output the law computed for this command's task (not an earlier one re-sent)
            auto_done=bool(out is not None and out.auto_done and owner is not None and self._law_mono > owner[2]
                           and self.source is not None and self.source.kind != "hold"),
            commanding=sv.commanding, fallback_pending=sv.fallback_kind is not None,
            failsafe_t_s=lf.t_s if lf else None, failsafe=S.failsafe_text(lf.reason, lf.action) if lf else "",
            engage_failure_t_s=ef.t_s if ef else None, engage_failure=ef.reason if ef else "",
            released_by=sv.released_by,
        )

    def _judge_outcomes(self, now: float) -> None:
        if not self.book.pending():
            return
        self.book, decided = self.book.judge_all(self._outcome_view(), now)
        for tr in decided:
            log.info("command_outcome", id=tr.id, command=tr.cmd, outcome=tr.outcome, reason=tr.reason, took_s=round(now - tr.started_s, 3))
            if tr.outcome == O.FAILED:
                self.last_failed = {"id": tr.id, "cmd": tr.cmd, "reason": tr.reason, "t_s": now}

    def notify_gcs(self, severity: str, text: str, now: float | None = None) -> None:
        """A STATUSTEXT to the ground station (via PX4), rate-limited; never blocks."""
        now = time.monotonic() if now is None else now
        self._gcs_budget, ok = N.admit(self._gcs_budget, text, now)
        if not ok:
            log.info("gcs_notice_dropped", text=text, dropped=self._gcs_budget.dropped)
            return
        sent = self.vehicle.send_status_text(severity, N.line(text))
        log.info("gcs_notice", severity=severity, text=N.line(text), queued=sent)

    def _handle(self, cmd: C.Command) -> tuple[bool, Any]:
        now = time.monotonic()
        st = self.last_state
        p = self.controller.params
        if isinstance(cmd, C.Status):
            return True, self.status()
        if isinstance(cmd, C.Engage):
            return self._engage(Mode[cmd.mode], None, arm=False, now=now)
        if isinstance(cmd, C.Takeoff):
            alt = cmd.alt_m if cmd.alt_m is not None else p.takeoff_alt_m
            return self._engage(Mode.AUTO, Source("takeoff", auto=Takeoff(float(alt))), arm=True, now=now)
        if isinstance(cmd, C.Release):
            return self._step_request(S.ReleaseRequest(), now)
        if isinstance(cmd, C.Profile):
            if cmd.name not in self.cfg.profiles:
                return False, f"profile: unknown profile {cmd.name!r}"
            self.controller.set_params(self.cfg.params(cmd.name))
            self.profile = cmd.name
            if self.recorder is not None:
                self.recorder.params_changed(time.monotonic(), self.controller.params)
            log.info("profile_changed", profile=cmd.name)
            return True, self.status()
        if isinstance(cmd, C.SticksCmd):
            self.virtual_sticks = Sticks(cmd.roll, cmd.pitch, cmd.yaw, cmd.throttle)
            self.sticks_virtual = True
            self.sticks_expires_mono = time.monotonic() + self.cfg.failsafe.setpoint_ttl_s
            return True, self.status()
        if isinstance(cmd, (C.Hold, C.Land)) and not self.sv.commanding:
            return self._px4_command("hold" if isinstance(cmd, C.Hold) else "land")
        if not self.sv.commanding:
            return False, f"{C.command_name(cmd)}: not engaged (state {self.sv.state.value}); engage or takeoff first"
        if isinstance(cmd, C.Hold):
            return self._set_source(Mode.OFFBOARD, self._hold_source(st), now)
        if isinstance(cmd, C.Land):
            return self._set_source(Mode.AUTO, Source("land", auto=Land()), now)
        if isinstance(cmd, C.Goto):
            yaw = cmd.yaw_rad if cmd.yaw_rad is not None else math.nan
            wp = Waypoints(((cmd.n, cmd.e, cmd.d, yaw),), p.xy_cruise, p.acceptance_radius_m)
            return self._set_source(Mode.AUTO, Source("goto", auto=wp), now)
        if isinstance(cmd, C.WaypointsCmd):
            wp = Waypoints(tuple(cmd.points), cmd.cruise_speed_m_s or p.xy_cruise, cmd.acceptance_radius_m or p.acceptance_radius_m)
            return self._set_source(Mode.AUTO, Source("waypoints", auto=wp), now)
        if isinstance(cmd, C.Velocity):
            ttl = cmd.ttl_s if cmd.ttl_s is not None else self.cfg.failsafe.setpoint_ttl_s
            yaw_rate = cmd.yaw_rate_rad_s if cmd.yaw_rate_rad_s is not None else math.nan
            sp = OffboardSetpoint(vel_ned=np.array([cmd.vn, cmd.ve, cmd.vd]), yaw_rate_rad_s=yaw_rate)
            return self._set_source(Mode.OFFBOARD, Source("velocity", offboard=sp, expires_mono=now + ttl), now)
        if isinstance(cmd, C.FollowCmd):
            f = Follow(np.array([cmd.n, cmd.e, cmd.d]), np.array([cmd.vn, cmd.ve, cmd.vd]), np.array(cmd.offset_ned, dtype=float),
                       np.array(cmd.acc_ned if cmd.acc_ned is not None else (math.nan,) * 3, dtype=float))
            src = Source("follow", auto=f, expires_mono=now + self.cfg.failsafe.setpoint_ttl_s, follow_t_mono=now)
            return self._set_source(Mode.AUTO, src, now)
        return False, f"unsupported command {type(cmd).__name__}"

    def _engage(self, mode: Mode, source: Source | None, arm: bool, now: float) -> tuple[bool, Any]:
        st = S.step(self.sv, S.EngageRequest(mode, arm=arm), now)
        if st.error:  # the socket server logs the rejection
            return False, f"engage {mode.name}: {st.error}"
        if mode in S.STICK_MODES:
            self.sticks_virtual = False
            self.virtual_sticks = CENTRE
        self._apply(st, now)  # SetMode re-initialises the source (hold where we are)
        if source is not None:
            self.source = source
        return True, self.status()

    def _set_source(self, mode: Mode, source: Source, now: float) -> tuple[bool, Any]:
        prev_src = self.source
        self.source = source
        if self.sv.mode != mode:
            st = S.step(self.sv, S.EngageRequest(mode), now)
            if st.error:
                self.source = prev_src
                return False, st.error
            self._apply(st, now)
            self.source = source  # SetMode may have re-initialised it
        log.info("setpoint_source", mode=mode.name, kind=source.kind)
        return True, self.status()

    def _step_request(self, ev: S.Event, now: float) -> tuple[bool, Any]:
        st = S.step(self.sv, ev, now)
        if st.error:
            return False, st.error
        self._apply(st, now)
        return True, self.status()

    def _px4_command(self, kind: str) -> tuple[bool, Any]:
        if not self.vehicle.connected:
            return False, f"{kind}: no vehicle connected"

        async def go() -> None:
            try:
                await (self.vehicle.hold() if kind == "hold" else self.vehicle.land())
            except CommandError as e:
                log.warning("px4_command_failed", command=kind, result=e.result)

        self._spawn(go(), f"px4-{kind}")
        return True, self.status()
