"""The supervisor: who flies the vehicle, and what to do when something goes wrong.

A small pure state machine: ``step(sv, event, now_s) -> Step(sv, actions, error)``. No asyncio,
no I/O, no clock of its own (``now_s`` is passed in), so every transition is tested with a fake
clock. The service turns the returned actions into MAVSDK calls and feeds their results back as
events.

States: disconnected, standby (connected, not flying for us), engaging (setpoints streaming,
OFFBOARD requested, not yet confirmed by the heartbeat), engaged (in one of our modes),
failsafe (we handed the vehicle to PX4's Hold or Land because something failed), released
(we let go: release command, disarm, or someone else took the vehicle).

Rules that come from measured PX4/MAVSDK behaviour (../shared/notes):
- MAVSDK keeps re-sending the last setpoint at 20 Hz, and after an offboard-loss failsafe PX4
  returns to OFFBOARD by itself as soon as setpoints flow again. So whenever we are not
  commanding and the vehicle shows OFFBOARD while our stream exists, it is flying something
  stale of ours: hand it to Hold. A stall never ends with a silent re-take.
- A pilot (or PX4) that takes the vehicle out of OFFBOARD is never fought: we stop commanding
  at once and send no mode command at all (``offboard.stop()`` would switch to Hold). MAVSDK
  has no way to end its 20 Hz re-send without that mode command, so the stale stream goes on
  (PX4 ignores it outside OFFBOARD) until we engage again or hand an OFFBOARD vehicle to Hold.
- flight_mode comes from the 1 Hz heartbeat: confirmation timeouts are seconds, not ticks.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field, fields, replace
from typing import Any

from daemon.control.types import Mode


class State(enum.Enum):
    DISCONNECTED = "disconnected"
    STANDBY = "standby"
    ENGAGING = "engaging"
    ENGAGED = "engaged"
    FAILSAFE = "failsafe"
    RELEASED = "released"


# Flight modes as MAVSDK names them (telemetry.FlightMode member names).
OFFBOARD = "OFFBOARD"
HOLD = "HOLD"
LAND = "LAND"
NO_ARM_MODES = frozenset({"MISSION", "RETURN_TO_LAUNCH", "LAND"})  # action.arm() must not run here
PILOT_MODES = frozenset({"MANUAL", "ALTCTL", "POSCTL", "ACRO", "STABILIZED", "RATTITUDE"})
STICK_MODES = frozenset({Mode.MANUAL, Mode.ALTCTL, Mode.POSCTL})


# An uncounted estimate jump is judged against max(reset_jump_max_m, this): below it, the
# difference between |dpos - v dt| and zero is estimator noise (position noise, velocity error
# over the sample interval), not a jump, even with a small configured reset bound.
ESTIMATE_JUMP_FLOOR_M = 1.0


def _enabled(bound: float | None) -> bool:
    return bound is not None and math.isfinite(bound)


@dataclass(frozen=True)
class Limits:
    """Failsafe bounds (config ``failsafe`` section); None or inf disables a check."""

    position_stale_s: float | None = 0.3
    attitude_stale_s: float | None = 0.3
    reset_jump_max_m: float | None = 2.0
    loop_stall_s: float | None = 0.2
    tracking_error_max_m: float | None = 3.0
    tracking_error_time_s: float = 2.0
    tilt_max_deg: float | None = 60.0
    battery_land_pct: float | None = 15.0
    link_lost_s: float | None = 1.5
    link_latency_max_s: float | None = 0.15  # round trip measured with PING
    rc_lost_s: float | None = 0.5
    geofence_north_m: tuple[float, float] | None = None
    geofence_east_m: tuple[float, float] | None = None
    geofence_down_m: tuple[float, float] | None = None  # e.g. (-50, 1): max height 50 m
    engage_timeout_s: float = 3.0  # OFFBOARD must show in the (1 Hz) heartbeat within this
    fallback_confirm_s: float = 3.5  # Hold/Land must show in the heartbeat within this
    retake_retry_s: float = 2.0  # between Hold commands for a vehicle in OFFBOARD without us


@dataclass(frozen=True)
class Observation:
    """What the service measured this tick (the newest samples and their ages)."""

    connected: bool = True
    armed: bool = False
    flight_mode: str = "UNKNOWN"
    pos_ned: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    pos_valid: bool = False
    healthy: bool = False  # local position ok (PX4 health)
    pos_age_s: float = math.inf
    att_age_s: float = math.inf
    att_valid: bool = True  # the attitude sample is a rotation (finite unit quaternion)
    link_age_s: float = math.inf  # since the last heartbeat
    link_rtt_s: float = math.nan  # round trip, least of the last 3 PING answers (NaN: not measured)
    reset_jump_m: float = 0.0  # size of an estimator reset seen this tick
    estimate_jump_m: float = 0.0  # position change the velocity does not explain, without a reset counter change
    tilt_deg: float = 0.0
    tracking_error_m: float = math.nan  # |pos - pos_sp| when a position is tracked
    output_finite: bool = True  # the controller's last output
    setpoint_overdue_s: float = -math.inf  # > 0: the setpoint source outlived its TTL by this
    rc_available: bool = True
    rc_lost_for_s: float = 0.0
    sticks_from_rc: bool = False  # the stick mode is flown from the RC, not virtual sticks
    battery_pct: float = math.nan
    rc_mode: Mode | None = None  # mode selected by the RC mode-switch channel, if mapped
    streaming: bool = False  # our setpoint stream exists in MAVSDK (set_attitude was called)
    heartbeat_t_s: float = -math.inf  # when the heartbeat that gave flight_mode/armed arrived
    # PX4's own readiness (MAVSDK health from SYS_STATUS/HOME_POSITION) and, when it is not
    # ready, its reasons in its own words (events health report, else its status texts)
    armable: bool = True
    home_ok: bool = True
    arm_problems: tuple[str, ...] = ()
    health_reported: bool = True  # PX4 has sent its health (SYS_STATUS) since we connected
    vehicle_conflict: bool = False  # two autopilots with our system id on the link (clocks interleave)


@dataclass(frozen=True)
class Failsafe:
    reason: str
    value: float
    bound: float
    t_s: float
    action: str  # "hold" | "land"
    px4_mode: str | None = None  # what PX4 did afterwards (confirmed flight mode)
    confirmed_after_s: float | None = None

    def as_dict(self) -> dict[str, Any]:
        return {
            "reason": self.reason,
            "value": self.value,
            "bound": self.bound,
            "t_s": self.t_s,
            "action": self.action,
            "px4_mode": self.px4_mode,
            "confirmed_after_s": self.confirmed_after_s,
        }


@dataclass(frozen=True)
class Failure:
    """An engage that did not complete: why, and when (monotonic s)."""

    reason: str
    t_s: float

    def as_dict(self) -> dict[str, Any]:
        return {"reason": self.reason, "t_s": self.t_s}


# ---- events (inputs) ----
@dataclass(frozen=True)
class Tick:
    obs: Observation


@dataclass(frozen=True)
class EngageRequest:
    mode: Mode
    arm: bool = False  # the daemon may arm (takeoff)


@dataclass(frozen=True)
class ReleaseRequest:
    pass


@dataclass(frozen=True)
class OffboardStarted:
    ok: bool
    error: str = ""


@dataclass(frozen=True)
class ArmResult:
    ok: bool
    error: str = ""


@dataclass(frozen=True)
class FallbackResult:
    kind: str  # "hold" | "land"
    ok: bool
    error: str = ""


@dataclass(frozen=True)
class LoopStalled:
    stalled_s: float  # how long the control loop did not tick


@dataclass(frozen=True)
class ControllerFault:
    reason: str  # e.g. "controller_exception"
    detail: str = ""


Event = Tick | EngageRequest | ReleaseRequest | OffboardStarted | ArmResult | FallbackResult | LoopStalled | ControllerFault


# ---- actions (outputs) ----
@dataclass(frozen=True)
class ResetController:
    reason: str


@dataclass(frozen=True)
class Arm:
    pass


@dataclass(frozen=True)
class StartOffboard:
    pass


@dataclass(frozen=True)
class CommandFallback:
    """Stop offboard (MAVSDK then switches to Hold) and command ``kind`` ("hold" or "land")."""

    kind: str
    reason: str


@dataclass(frozen=True)
class SetMode:
    """Fly ``mode`` from now on (bumpless: the service re-initialises the setpoint source)."""

    old: Mode | None
    new: Mode


@dataclass(frozen=True)
class Log:
    event: str
    level: str = "info"
    fields: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Notify:
    """Tell the ground station (a MAVLink STATUSTEXT): severity is a MAV_SEVERITY name in lower
    case (critical, warning, notice, info); the service adds the prefix and rate-limits."""

    severity: str
    text: str


Action = ResetController | Arm | StartOffboard | CommandFallback | SetMode | Log | Notify


@dataclass(frozen=True)
class Supervisor:
    limits: Limits = Limits()
    state: State = State.DISCONNECTED
    mode: Mode | None = None
    since_s: float = 0.0
    armed: bool = False
    flight_mode: str = "UNKNOWN"
    arm_requested: bool = False
    offboard_requested: bool = False
    last_failsafe: Failsafe | None = None
    fallback_kind: str | None = None  # Hold/Land we are waiting to see confirmed
    fallback_since_s: float = 0.0
    tracking_bad_since_s: float | None = None
    last_retake_hold_s: float = -math.inf
    rc_mode: Mode | None = None
    released_by: str | None = None
    step_since_s: float = 0.0  # when the current engage step (arm / OFFBOARD) was requested
    offboard_acked_s: float | None = None  # OFFBOARD accepted; confirmed by a later heartbeat
    last_engage_failure: Failure | None = None
    obs: Observation | None = field(default=None, repr=False, compare=False)  # the last tick's

    @property
    def commanding(self) -> bool:
        """True while our controller output must go to the vehicle."""
        st = self.state  # asked ~10 times a tick: identity tests, not a tuple search with Enum ==
        return st is State.ENGAGING or st is State.ENGAGED

    def as_dict(self) -> dict[str, Any]:
        return {
            "state": self.state.value,
            "mode": self.mode.name if self.mode else None,
            "since_s": self.since_s,
            "released_by": self.released_by,
            "last_failsafe": self.last_failsafe.as_dict() if self.last_failsafe else None,
            "last_engage_failure": self.last_engage_failure.as_dict() if self.last_engage_failure else None,
        }


@dataclass(frozen=True)
class Step:
    sv: Supervisor
    actions: tuple[Action, ...] = ()
    error: str | None = None  # a refused request: the reason, for the client


_SV_FIELDS = frozenset(Supervisor.__dataclass_fields__)
_OBS_DEFAULTS = {f.name: f.default for f in fields(Observation)}


def _sv_replace(sv: Supervisor, **changes: Any) -> Supervisor:
    """``dataclasses.replace`` of the supervisor state without its per-field work (it is called
    on every tick: ~8 us against ~1 us; the result is an ordinary, equal-comparing Supervisor).
    An unknown field is an error, as with ``replace``."""
    if not changes.keys() <= _SV_FIELDS:
        raise TypeError(f"Supervisor has no field(s) {sorted(changes.keys() - _SV_FIELDS)}")
    new = object.__new__(Supervisor)
    d = new.__dict__
    d.update(sv.__dict__)
    d.update(changes)
    return new


def make_observation(**values: Any) -> Observation:
    """``Observation(**values)`` without the frozen dataclass ``__init__`` (28
    ``object.__setattr__`` calls, once per tick); missing fields take their defaults, an
    unknown field is an error. The result is an ordinary, equal-comparing Observation."""
    if not values.keys() <= _OBS_DEFAULTS.keys():
        raise TypeError(f"Observation has no field(s) {sorted(values.keys() - _OBS_DEFAULTS.keys())}")
    obs = object.__new__(Observation)
    d = obs.__dict__
    d.update(_OBS_DEFAULTS)
    d.update(values)
    return obs


def _goto(sv: Supervisor, state: State, now_s: float, actions: list[Action], **changes: Any) -> Supervisor:
    new = _sv_replace(sv, **changes)
    if state == sv.state:
        return new
    actions.append(Log("state_change", "info", {"from": sv.state.value, "to": state.value, "mode": new.mode.name if new.mode else None}))
    return _sv_replace(new, state=state, since_s=now_s)


def engage_refusal(sv: Supervisor, obs: Observation, arm: bool, limits: Limits) -> str | None:
    """Why an engage may not start now (None = it may)."""
    if not obs.connected:
        return "no vehicle connected"
    if obs.vehicle_conflict:  # before anything read from the vehicle: which one said it?
        return TWO_AUTOPILOTS
    if not obs.armed and not arm:
        return "vehicle is disarmed: arm it first (or use takeoff, which arms)"
    if not obs.armed and obs.flight_mode in NO_ARM_MODES:
        return f"will not arm in flight mode {obs.flight_mode}"
    if not obs.armed and not obs.armable:
        # PX4 would refuse the arm: say so now, in PX4's words, instead of accepting and failing
        if obs.arm_problems:
            return f"{PX4_NOT_READY}: {'; '.join(obs.arm_problems)}"
        if not obs.health_reported:
            # nothing is wrong that we know of: PX4 has not told us yet (right after connecting)
            return f"{PX4_HEALTH_UNKNOWN} (no SYS_STATUS since the daemon connected; in standby it comes at 1 Hz): try again in a few seconds"
        return f"{PX4_NOT_READY}: its pre-arm checks fail (SYS_STATUS)"
    if not obs.armed and not obs.home_ok:
        return f"{PX4_NOT_READY}: no home position yet"
    if not obs.pos_valid:
        return "position estimate invalid"
    if _enabled(limits.link_latency_max_s) and math.isfinite(obs.link_rtt_s) and obs.link_rtt_s > limits.link_latency_max_s:  # type: ignore[operator]
        return f"link round trip {obs.link_rtt_s * 1e3:.0f} ms above failsafe.link_latency_max_s {limits.link_latency_max_s * 1e3:.0f} ms"  # type: ignore[operator]
    if _enabled(limits.position_stale_s) and obs.pos_age_s > limits.position_stale_s:  # type: ignore[operator]
        return f"position sample stale ({obs.pos_age_s:.2f} s old)"
    if not obs.healthy:
        return "vehicle not healthy (local position not ok)"
    if not obs.att_valid:
        return "attitude estimate invalid"
    # The battery_low failsafe would land the vehicle right after: refuse up front instead of
    # arming (or taking over a flying vehicle) only to send it a Land.
    if _enabled(limits.battery_land_pct) and math.isfinite(obs.battery_pct) and obs.battery_pct < limits.battery_land_pct:  # type: ignore[operator]
        return f"battery {obs.battery_pct:.0f} % below failsafe.battery_land_pct {limits.battery_land_pct:g} %"
    for axis, i, rng in (("north", 0, limits.geofence_north_m), ("east", 1, limits.geofence_east_m), ("down", 2, limits.geofence_down_m)):
        if _outside(obs.pos_ned[i], rng) > 0.0:
            return f"outside the geofence ({axis} {obs.pos_ned[i]:.2f} m not in [{rng[0]}, {rng[1]}])"  # type: ignore[index]
    return None


TWO_AUTOPILOTS = ("two autopilots with this system id are on the link (their clocks interleave): "
                  "give each vehicle its own MAV_SYS_ID and port")
PX4_NOT_READY = "PX4 is not ready to arm"  # refusals starting with this come from the vehicle's side
PX4_HEALTH_UNKNOWN = "PX4's health has not been reported yet"  # not PX4's refusal: it has not spoken


def failsafe_text(reason: str, action: str) -> str:
    """The ground station's line for a failsafe, e.g. ``position stale -> Hold``."""
    return f"{reason.replace('_', ' ')} -> {action.capitalize()}"


def _engage_failed(sv: Supervisor, reason: str, gcs: str, now_s: float, actions: list[Action], **fields: Any) -> Supervisor:
    """Record an engage that did not complete and tell the log and the ground station (``gcs``:
    a short form, STATUSTEXT holds 50 characters; PX4 shows the pilot its own reasons)."""
    actions.append(Log("engage_failed", "warning", {"error": reason, **fields}))
    actions.append(Notify("warning", f"engage failed: {gcs}"))
    return _sv_replace(sv, last_engage_failure=Failure(reason, now_s))


def _outside(value: float, rng: tuple[float, float] | None) -> float:
    """Distance outside [lo, hi] (0 inside)."""
    if rng is None or not math.isfinite(value):
        return 0.0
    lo, hi = rng
    return max(lo - value, value - hi, 0.0)


def check_failsafes(sv: Supervisor, obs: Observation, now_s: float) -> tuple[Failsafe | None, float | None]:
    """The first failsafe trigger that fires, and the updated tracking-error timer."""
    lim = sv.limits
    tracking_since = sv.tracking_bad_since_s

    def fs(reason: str, value: float, bound: float, action: str = "hold") -> Failsafe:
        return Failsafe(reason, float(value), float(bound), now_s, action)

    if _enabled(lim.link_lost_s) and obs.link_age_s > lim.link_lost_s:  # type: ignore[operator]
        return fs("link_lost", obs.link_age_s, lim.link_lost_s), tracking_since  # type: ignore[arg-type]
    if obs.vehicle_conflict:
        # whose estimate, whose heartbeat? Neither can be flown on; Hold reaches both
        return fs("two_autopilots", 2.0, 1.0), tracking_since
    if not obs.pos_valid:
        return fs("estimate_invalid", 0.0, 1.0, "land"), tracking_since
    if _enabled(lim.link_latency_max_s) and math.isfinite(obs.link_rtt_s) and obs.link_rtt_s > lim.link_latency_max_s:  # type: ignore[operator]
        return fs("link_latency", obs.link_rtt_s, lim.link_latency_max_s), tracking_since  # type: ignore[arg-type]
    if _enabled(lim.position_stale_s) and obs.pos_age_s > lim.position_stale_s:  # type: ignore[operator]
        return fs("position_stale", obs.pos_age_s, lim.position_stale_s), tracking_since  # type: ignore[arg-type]
    if _enabled(lim.attitude_stale_s) and obs.att_age_s > lim.attitude_stale_s:  # type: ignore[operator]
        return fs("attitude_stale", obs.att_age_s, lim.attitude_stale_s), tracking_since  # type: ignore[arg-type]
    if not obs.att_valid:
        return fs("attitude_invalid", math.nan, 0.0), tracking_since
    if _enabled(lim.reset_jump_max_m) and obs.reset_jump_m > lim.reset_jump_max_m:  # type: ignore[operator]
        return fs("reset_jump", obs.reset_jump_m, lim.reset_jump_max_m), tracking_since  # type: ignore[arg-type]
    if _enabled(lim.reset_jump_max_m) and obs.estimate_jump_m > max(lim.reset_jump_max_m, ESTIMATE_JUMP_FLOOR_M):  # type: ignore[type-var]
        return fs("estimate_jump", obs.estimate_jump_m, max(lim.reset_jump_max_m, ESTIMATE_JUMP_FLOOR_M)), tracking_since  # type: ignore[type-var]
    if not obs.output_finite:
        return fs("controller_output_nonfinite", math.nan, 0.0), tracking_since
    if obs.setpoint_overdue_s > 0.0:
        return fs("setpoint_expired", obs.setpoint_overdue_s, 0.0), tracking_since
    for axis, i, rng in (("north", 0, lim.geofence_north_m), ("east", 1, lim.geofence_east_m), ("down", 2, lim.geofence_down_m)):
        out = _outside(obs.pos_ned[i], rng)
        if out > 0.0:
            return fs(f"geofence_{axis}", obs.pos_ned[i], rng[1] if obs.pos_ned[i] > rng[1] else rng[0]), tracking_since  # type: ignore[index]
    if _enabled(lim.tilt_max_deg) and obs.tilt_deg > lim.tilt_max_deg:  # type: ignore[operator]
        return fs("tilt", obs.tilt_deg, lim.tilt_max_deg), tracking_since  # type: ignore[arg-type]
    if sv.mode in STICK_MODES and obs.sticks_from_rc and _enabled(lim.rc_lost_s) and not obs.rc_available and obs.rc_lost_for_s > lim.rc_lost_s:  # type: ignore[operator]
        return fs("rc_lost", obs.rc_lost_for_s, lim.rc_lost_s), tracking_since  # type: ignore[arg-type]
    if _enabled(lim.battery_land_pct) and math.isfinite(obs.battery_pct) and obs.battery_pct < lim.battery_land_pct:  # type: ignore[operator]
        return fs("battery_low", obs.battery_pct, lim.battery_land_pct, "land"), tracking_since  # type: ignore[arg-type]
    if _enabled(lim.tracking_error_max_m) and sv.state == State.ENGAGED:
        if math.isfinite(obs.tracking_error_m) and obs.tracking_error_m > lim.tracking_error_max_m:  # type: ignore[operator]
            tracking_since = now_s if tracking_since is None else tracking_since
            if now_s - tracking_since >= lim.tracking_error_time_s:
                return fs("tracking_error", obs.tracking_error_m, lim.tracking_error_max_m), tracking_since  # type: ignore[arg-type]
        else:
            tracking_since = None
    return None, tracking_since


def _enter_failsafe(sv: Supervisor, f: Failsafe, obs_pos_valid: bool, now_s: float, actions: list[Action]) -> Supervisor:
    kind = f.action if obs_pos_valid else "land"  # PX4's Hold needs a position estimate
    f = replace(f, action=kind)
    actions.append(Log("failsafe", "warning", {"reason": f.reason, "value": f.value, "bound": f.bound, "action": kind, "mode": sv.mode.name if sv.mode else None}))
    actions.append(Notify("critical", failsafe_text(f.reason, kind)))
    actions.append(CommandFallback(kind, f.reason))
    actions.append(ResetController("failsafe"))
    return _goto(sv, State.FAILSAFE, now_s, actions, last_failsafe=f, fallback_kind=kind, fallback_since_s=now_s, offboard_requested=False, arm_requested=False, tracking_bad_since_s=None)


def _abandon_engage(flight_mode: str, reason: str, actions: list[Action]) -> None:
    """An engage that did not complete. If the vehicle is in OFFBOARD it flies our stream: hand
    it to Hold. Otherwise leave its mode alone: offboard.stop() would command Hold, against a
    pilot flying POSCTL, say. MAVSDK keeps re-sending our last setpoint at 20 Hz (measured: it
    does not stop on a non-OFFBOARD heartbeat); PX4 ignores it outside OFFBOARD, and should the
    vehicle enter OFFBOARD later without us, the idle rule below hands it to Hold."""
    if flight_mode == OFFBOARD:
        actions.append(CommandFallback("hold", reason))


def _who_took_over(mode: str) -> str:
    if mode in PILOT_MODES:
        return f"pilot ({mode}: mode switch or stick override)"
    return f"PX4 or a ground station ({mode})"


def step(sv: Supervisor, event: Event, now_s: float) -> Step:
    actions: list[Action] = []
    if isinstance(event, Tick):
        return _tick(sv, event.obs, now_s, actions)
    if isinstance(event, EngageRequest):
        return _engage(sv, event, now_s, actions)
    if isinstance(event, ReleaseRequest):
        if sv.state not in (State.ENGAGING, State.ENGAGED):
            return Step(sv, (), f"not engaged (state {sv.state.value})")
        actions.append(CommandFallback("hold", "release"))
        actions.append(ResetController("release"))
        actions.append(Notify("info", "released -> Hold"))
        sv = _goto(sv, State.RELEASED, now_s, actions, released_by="command", mode=None, offboard_requested=False, arm_requested=False, fallback_kind="hold", fallback_since_s=now_s)
        return Step(sv, tuple(actions))
    if isinstance(event, OffboardStarted):
        if sv.state != State.ENGAGING:
            return Step(sv)
        if not event.ok:
            sv = _engage_failed(sv, f"OFFBOARD refused by PX4: {event.error}", "OFFBOARD refused", now_s, actions, flight_mode=sv.flight_mode)
            _abandon_engage(sv.flight_mode, "engage_failed", actions)
            sv = _goto(sv, State.STANDBY, now_s, actions, offboard_requested=False, arm_requested=False, mode=None)
        else:
            sv = _sv_replace(sv, offboard_acked_s=now_s)
        return Step(sv, tuple(actions))
    if isinstance(event, ArmResult):
        if sv.state == State.ENGAGING and not event.ok:
            sv = _engage_failed(sv, f"arm refused by PX4: {event.error}", "arm refused", now_s, actions, flight_mode=sv.flight_mode)
            _abandon_engage(sv.flight_mode, "engage_failed", actions)
            sv = _goto(sv, State.STANDBY, now_s, actions, offboard_requested=False, arm_requested=False, mode=None)
        return Step(sv, tuple(actions))
    if isinstance(event, FallbackResult):
        if not event.ok and event.kind == "hold" and sv.state == State.FAILSAFE:
            # Hold refused (or no ack): Land is the one that needs nothing from us.
            actions.append(Log("fallback_refused", "error", {"kind": event.kind, "error": event.error, "next": "land"}))
            actions.append(CommandFallback("land", "hold_refused"))
            actions.append(Notify("critical", "Hold refused -> Land"))
            sv = _sv_replace(sv, fallback_kind="land", fallback_since_s=now_s)
            if sv.last_failsafe:
                sv = _sv_replace(sv, last_failsafe=replace(sv.last_failsafe, action="land"))
        elif not event.ok:
            actions.append(Log("fallback_refused", "error", {"kind": event.kind, "error": event.error}))
        return Step(sv, tuple(actions))
    if isinstance(event, LoopStalled):
        if not sv.commanding:
            actions.append(Log("loop_stalled", "warning", {"stalled_s": event.stalled_s, "state": sv.state.value}))
            return Step(sv, tuple(actions))
        f = Failsafe("loop_stalled", event.stalled_s, sv.limits.loop_stall_s or 0.0, now_s, "hold")
        return Step(_enter_failsafe(sv, f, True, now_s, actions), tuple(actions))
    if isinstance(event, ControllerFault):
        if not sv.commanding:
            return Step(sv)
        f = Failsafe(event.reason, math.nan, 0.0, now_s, "hold")
        return Step(_enter_failsafe(sv, f, True, now_s, actions), tuple(actions))
    raise TypeError(f"unknown event {event!r}")


def _engage(sv: Supervisor, ev: EngageRequest, now_s: float, actions: list[Action]) -> Step:
    if sv.state == State.ENGAGED or (sv.state == State.ENGAGING and sv.mode != ev.mode):
        if sv.mode != ev.mode:
            actions.append(SetMode(sv.mode, ev.mode))
            actions.append(Log("mode_change", "info", {"from": sv.mode.name if sv.mode else None, "to": ev.mode.name, "by": "command"}))
            sv = _sv_replace(sv, mode=ev.mode)
        return Step(sv, tuple(actions))
    if sv.state == State.ENGAGING:
        return Step(sv)
    if sv.state == State.DISCONNECTED:
        return Step(sv, (), "no vehicle connected")
    obs = sv.obs
    if obs is None:
        return Step(sv, (), "no telemetry yet")
    why = engage_refusal(sv, obs, ev.arm, sv.limits)
    if why:
        actions.append(Log("engage_refused", "warning", {"reason": why, "mode": ev.mode.name}))
        return Step(sv, tuple(actions), why)
    actions.append(ResetController("engage"))
    actions.append(SetMode(None, ev.mode))
    need_arm = not obs.armed
    if need_arm:
        actions.append(Arm())
    else:
        actions.append(StartOffboard())
    sv = _goto(sv, State.ENGAGING, now_s, actions, mode=ev.mode, arm_requested=need_arm, offboard_requested=not need_arm, released_by=None, fallback_kind=None, tracking_bad_since_s=None, step_since_s=now_s, offboard_acked_s=None)
    return Step(sv, tuple(actions))


def _tick(sv: Supervisor, obs: Observation, now_s: float, actions: list[Action]) -> Step:
    prev_armed = sv.armed
    # replace() only where something changed: a tick is ~1000 Python calls on a Pi's budget and
    # each replace of this 20-field state is ~25 of them; the last one (obs) is always needed.
    if sv.armed != obs.armed or sv.flight_mode != obs.flight_mode:
        sv = _sv_replace(sv, armed=obs.armed, flight_mode=obs.flight_mode)

    if not obs.connected:
        if sv.commanding:
            f = Failsafe("link_lost", obs.link_age_s, sv.limits.link_lost_s or 0.0, now_s, "hold")
            sv = _enter_failsafe(sv, f, obs.pos_valid, now_s, actions)
        if sv.state != State.DISCONNECTED:
            sv = _goto(sv, State.DISCONNECTED, now_s, actions, mode=None, offboard_requested=False, arm_requested=False)
        return Step(_sv_replace(sv, obs=obs), tuple(actions))
    if sv.state == State.DISCONNECTED:
        sv = _goto(sv, State.STANDBY, now_s, actions)

    if obs.armed and not prev_armed:
        actions.append(ResetController("arming_edge"))
        actions.append(Log("armed", "info", {}))

    if sv.state == State.ENGAGING:
        sv = _tick_engaging(sv, obs, now_s, actions, prev_armed)
    elif sv.state == State.ENGAGED:
        sv = _tick_engaged(sv, obs, now_s, actions, prev_armed)
    else:
        sv = _tick_idle(sv, obs, now_s, actions)
    return Step(_sv_replace(sv, rc_mode=obs.rc_mode, obs=obs), tuple(actions))


def _tick_engaging(sv: Supervisor, obs: Observation, now_s: float, actions: list[Action], prev_armed: bool) -> Supervisor:
    if sv.arm_requested and obs.armed:
        actions.append(StartOffboard())
        sv = _sv_replace(sv, arm_requested=False, offboard_requested=True, step_since_s=now_s)
    f, _ = check_failsafes(sv, obs, now_s)
    if f is not None and f.reason != "tracking_error":
        return _enter_failsafe(sv, f, obs.pos_valid, now_s, actions)
    # Only a heartbeat that arrived after PX4 acknowledged the switch confirms it: the one
    # before may still show OFFBOARD from an engagement that just ended (1 Hz heartbeat).
    acked = sv.offboard_acked_s
    if sv.offboard_requested and acked is not None and obs.heartbeat_t_s >= acked and obs.flight_mode == OFFBOARD and obs.armed:
        actions.append(Log("engaged", "info", {"mode": sv.mode.name if sv.mode else None, "after_s": now_s - sv.since_s}))
        actions.append(Notify("info", f"engaged {sv.mode.name if sv.mode else ''}".rstrip()))
        return _goto(sv, State.ENGAGED, now_s, actions, offboard_requested=False)
    if now_s - sv.step_since_s > sv.limits.engage_timeout_s:
        what = "not armed" if sv.arm_requested else "OFFBOARD not confirmed"
        what = f"{what} within {sv.limits.engage_timeout_s:g} s (flight mode {obs.flight_mode})"
        sv = _engage_failed(sv, what, what.split(" (")[0], now_s, actions, flight_mode=obs.flight_mode, armed=obs.armed)
        _abandon_engage(obs.flight_mode, "engage_timeout", actions)
        return _goto(sv, State.STANDBY, now_s, actions, offboard_requested=False, arm_requested=False, mode=None)
    return sv


def _tick_engaged(sv: Supervisor, obs: Observation, now_s: float, actions: list[Action], prev_armed: bool) -> Supervisor:
    if not obs.armed:
        actions.append(Log("released", "info", {"by": "disarm"}))
        actions.append(Notify("info", "released (disarmed)"))
        actions.append(CommandFallback("hold", "disarmed"))
        actions.append(ResetController("disarmed"))
        return _goto(sv, State.RELEASED, now_s, actions, released_by="disarm", mode=None, fallback_kind=None)
    if obs.flight_mode != OFFBOARD and obs.flight_mode != "UNKNOWN":
        who = _who_took_over(obs.flight_mode)
        # Never fight: no mode command, no setpoint from now on.
        actions.append(Log("vehicle_taken_over", "warning", {"flight_mode": obs.flight_mode, "by": who, "mode": sv.mode.name if sv.mode else None}))
        actions.append(Notify("notice", f"released: {obs.flight_mode} took over"))
        actions.append(ResetController("taken_over"))
        return _goto(sv, State.RELEASED, now_s, actions, released_by=who, mode=None)
    f, tracking = check_failsafes(sv, obs, now_s)
    if f is not None:
        return _enter_failsafe(sv, f, obs.pos_valid, now_s, actions)
    if tracking != sv.tracking_bad_since_s:
        sv = _sv_replace(sv, tracking_bad_since_s=tracking)
    # the switch acts when it is moved; its first reading (RC just came on) is only a baseline
    if obs.rc_mode is not None and sv.rc_mode is not None and obs.rc_mode != sv.rc_mode and obs.rc_mode != sv.mode:
        actions.append(SetMode(sv.mode, obs.rc_mode))
        actions.append(Log("mode_change", "info", {"from": sv.mode.name if sv.mode else None, "to": obs.rc_mode.name, "by": "rc_switch"}))
        sv = _sv_replace(sv, mode=obs.rc_mode)
    return sv


def _tick_idle(sv: Supervisor, obs: Observation, now_s: float, actions: list[Action]) -> Supervisor:
    # Confirm the fallback (or hand-back) we commanded, and record what PX4 did.
    if sv.fallback_kind is not None:
        want = HOLD if sv.fallback_kind == "hold" else LAND
        if obs.flight_mode == want or (sv.fallback_kind == "hold" and obs.flight_mode == LAND) or not obs.armed:
            after = now_s - sv.fallback_since_s
            actions.append(Log("fallback_confirmed", "info", {"kind": sv.fallback_kind, "flight_mode": obs.flight_mode, "armed": obs.armed, "after_s": after}))
            lf = sv.last_failsafe
            if sv.state == State.FAILSAFE and lf is not None and lf.px4_mode is None:
                lf = replace(lf, px4_mode=obs.flight_mode, confirmed_after_s=now_s - lf.t_s)
            sv = _sv_replace(sv, fallback_kind=None, last_failsafe=lf)
        elif now_s - sv.fallback_since_s > sv.limits.fallback_confirm_s:
            if sv.fallback_kind == "hold" and obs.flight_mode not in PILOT_MODES:
                actions.append(Log("fallback_unconfirmed", "error", {"kind": "hold", "flight_mode": obs.flight_mode, "next": "land"}))
                actions.append(CommandFallback("land", "hold_unconfirmed"))
                sv = _sv_replace(sv, fallback_kind="land", fallback_since_s=now_s)
            else:
                actions.append(Log("fallback_unconfirmed", "error", {"kind": sv.fallback_kind, "flight_mode": obs.flight_mode}))
                sv = _sv_replace(sv, fallback_kind=None)
    # Our stale stream flying the vehicle (PX4 re-entered OFFBOARD after offboard loss, or the
    # vehicle was switched to OFFBOARD while we are not commanding): hand it to Hold.
    if obs.flight_mode == OFFBOARD and obs.streaming and obs.armed and sv.fallback_kind is None:
        if now_s - sv.last_retake_hold_s >= sv.limits.retake_retry_s:
            actions.append(Log("offboard_without_daemon", "warning", {"state": sv.state.value, "action": "hold"}))
            actions.append(CommandFallback("hold" if obs.pos_valid else "land", "offboard_without_daemon"))
            sv = _sv_replace(sv, last_retake_hold_s=now_s)
    if not obs.armed and sv.state in (State.FAILSAFE, State.RELEASED) and sv.fallback_kind is None:
        sv = _goto(sv, State.STANDBY, now_s, actions, mode=None)
    return sv
