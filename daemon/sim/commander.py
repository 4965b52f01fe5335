"""PX4's commander, as far as a companion computer can see it: modes, arming, offboard, failsafes.

This is the decision layer between the wire (daemon/sim/link.py decodes MAVLink into calls here)
and the pure vehicle (daemon/sim/quad.py flies what we tell it: ``fly_attitude``, ``fly_hold``,
...). No I/O and no clock of its own: every call takes the sim time ``t_s``.

PX4 semantics kept (see ../shared/notes/px4-behaviour.md):
- nav state = the user's intention unless a failsafe overrides it; a failsafe whose cause goes
  away gives the intention back (after an offboard-loss failsafe PX4 returns to OFFBOARD by itself
  as soon as setpoints arrive again; after an explicit mode command it does not, because the
  intention changed).
- OFFBOARD is accepted only while setpoints arrive at >= 2 Hz; loss for COM_OF_LOSS_T runs
  COM_OBL_RC_ACT (5 Hold, 0 Position -> with no RC the emergency descend, reported as POSCTL).
- Arming is refused (TEMPORARILY_REJECTED) before the pre-arm checks pass, in LAND, in a manual
  mode without RC, in OFFBOARD without setpoints.
- Land detection disarms after COM_DISARM_LAND; an armed vehicle that does not take off within
  COM_DISARM_PRFLT is disarmed.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from daemon.control.types import Sticks
from daemon.sim.params import ParamStore

# MAV_RESULT values (kept numeric here so the commander does not import pymavlink)
ACCEPTED = 0
TEMPORARILY_REJECTED = 1
DENIED = 2
UNSUPPORTED = 3
FAILED = 4

# PX4 reaction latency from "last setpoint" to the nav-state change, on top of COM_OF_LOSS_T:
# offboard_loss.csv shows the failsafe at +1.057..1.071 s with COM_OF_LOSS_T = 1.0 s.
OFFBOARD_LOSS_LATENCY_S = 0.06
# Setpoints must arrive at >= 2 Hz for OFFBOARD to be accepted (PX4's "proof of life").
OFFBOARD_MIN_INTERVAL_S = 0.5


class Nav(enum.Enum):
    """PX4 nav states the sim can be in, with their (main_mode, sub_mode) custom-mode encoding."""

    MANUAL = (1, 0)
    ALTCTL = (2, 0)
    POSCTL = (3, 0)
    AUTO_TAKEOFF = (4, 2)
    AUTO_LOITER = (4, 3)
    AUTO_RTL = (4, 5)
    AUTO_LAND = (4, 6)
    ACRO = (5, 0)
    OFFBOARD = (6, 0)
    STABILIZED = (7, 0)

    @property
    def custom_mode(self) -> int:
        main, sub = self.value
        return (main << 16) | (sub << 24)

    @property
    def is_manual(self) -> bool:  # needs RC sticks to fly
        return self in (Nav.MANUAL, Nav.ALTCTL, Nav.POSCTL, Nav.ACRO, Nav.STABILIZED)

    @property
    def is_auto(self) -> bool:
        return self.value[0] == 4


def nav_from_custom(main: int, sub: int) -> Nav | None:
    if main == 4 and sub == 0:
        sub = 3  # "AUTO" without a sub mode: PX4 picks Loiter
    for n in Nav:
        if n.value == (main, sub) or (n.value[0] == main and main != 4 and sub in (0, n.value[1])):
            return n
    return None


# Names people and tests use (control channel, mode switch) -> nav state
MODE_NAMES: dict[str, Nav] = {
    "MANUAL": Nav.MANUAL,
    "STABILIZED": Nav.STABILIZED,
    "ACRO": Nav.ACRO,
    "ALTCTL": Nav.ALTCTL,
    "ALTITUDE": Nav.ALTCTL,
    "POSCTL": Nav.POSCTL,
    "POSITION": Nav.POSCTL,
    "HOLD": Nav.AUTO_LOITER,
    "LOITER": Nav.AUTO_LOITER,
    "TAKEOFF": Nav.AUTO_TAKEOFF,
    "LAND": Nav.AUTO_LAND,
    "RTL": Nav.AUTO_RTL,
    "RETURN": Nav.AUTO_RTL,
    "OFFBOARD": Nav.OFFBOARD,
}

# PX4's COM_FLTMODEn values -> nav state
FLTMODE_VALUES: dict[int, Nav] = {
    0: Nav.MANUAL,
    1: Nav.ALTCTL,
    2: Nav.POSCTL,
    4: Nav.AUTO_LOITER,
    5: Nav.AUTO_RTL,
    6: Nav.ACRO,
    7: Nav.OFFBOARD,
    8: Nav.STABILIZED,
    10: Nav.AUTO_TAKEOFF,
    11: Nav.AUTO_LAND,
}

# COM_OBL_RC_ACT values
OBL_ACTIONS = {0: "position", 1: "altitude", 2: "manual", 3: "return", 4: "land", 5: "hold", 6: "terminate", 7: "disarm"}
# NAV_RCL_ACT values
RCL_ACTIONS = {0: "none", 1: "hold", 2: "return", 3: "land", 5: "terminate", 6: "disarm"}


@dataclass
class VirtualRc:
    """The sim's radio transmitter: sticks, a six-position mode switch, on/off and loss.

    ``connected`` says the transmitter has been switched on (PX4 then knows an RC exists); ``lost``
    is a signal loss while it is on. PWM is 1000..2000 us like PX4's calibrated channels."""

    connected: bool = False
    lost: bool = False
    sticks: Sticks = field(default_factory=lambda: Sticks(0.0, 0.0, 0.0, 0.5))
    switch_slot: int = 1  # 1..6, PWM band of RC_MAP_FLTMODE
    switch_serial: int = 0  # bumped on every flip, so flipping to the same slot still counts

    @property
    def active(self) -> bool:
        return self.connected and not self.lost

    def channels(self, params: ParamStore) -> list[int]:
        pwm = [1500] * 18
        for i in range(8, 18):
            pwm[i] = 0  # PX4 reports unused channels as 0 / UINT16_MAX; chancount tells which
        s = self.sticks

        def put(pname: str, value: float) -> None:
            ch = params.i(pname)
            if 1 <= ch <= 18:
                pwm[ch - 1] = int(round(1500 + 500 * max(-1.0, min(1.0, value))))

        put("RC_MAP_ROLL", s.roll)
        put("RC_MAP_PITCH", s.pitch)
        put("RC_MAP_YAW", s.yaw)
        put("RC_MAP_THROTTLE", 2.0 * s.throttle - 1.0)
        ch = params.i("RC_MAP_FLTMODE")
        if 1 <= ch <= 18:
            pwm[ch - 1] = slot_pwm(self.switch_slot)
        return pwm


def slot_pwm(slot: int) -> int:
    """Centre of PX4's mode-slot band n (six equal bands over 1000..2000 us)."""
    return int(1000 + (slot - 0.5) * 1000 / 6)


@dataclass
class OffboardSetpoint:
    kind: str  # "attitude" | "position"
    t_s: float
    q_ned_frd: np.ndarray | None = None
    thrust: float | None = None
    body_rates: np.ndarray | None = None
    pos_ned: np.ndarray | None = None
    vel_ned: np.ndarray | None = None
    acc_ned: np.ndarray | None = None
    yaw_rad: float = math.nan
    yaw_rate_rad_s: float = math.nan


@dataclass
class Boot:
    """Start-up timing like PX4 SITL (t since process start)."""

    heartbeat_s: float = 1.2
    local_position_s: float = 1.7
    armable_s: float = 4.5

    @classmethod
    def instant(cls) -> "Boot":
        return cls(0.0, 0.0, 0.0)


class Commander:
    def __init__(self, quad: Any, params: ParamStore, rc: VirtualRc, boot: Boot,
                 log: Callable[..., None] | None = None,
                 statustext: Callable[[int, str], None] | None = None,
                 truth: Callable[[], Any] | None = None) -> None:
        self.quad = quad
        self._truth = truth or (lambda: quad.truth)
        self.params = params
        self.rc = rc
        self.boot = boot
        self._log = log or (lambda event, **kw: None)
        self._statustext = statustext or (lambda sev, text: None)
        self.armed = False
        self.user_nav = Nav.AUTO_LOITER  # PX4 SITL sits in Hold on the ground after boot
        self.failsafe: str | None = None  # reason: "offboard_lost" | "rc_lost"
        self.failsafe_nav: Nav | None = None
        self.flying: str = "idle"  # what the quad was last told to fly (for logs and truth)
        self.events: deque[dict[str, Any]] = deque(maxlen=2000)
        self.sp: OffboardSetpoint | None = None
        self._sp_times: deque[float] = deque(maxlen=4)
        self.home_ned: np.ndarray | None = None
        self.home_set_t_s: float = math.nan
        self.arm_t_s: float = math.nan
        self._took_off = False
        self._landed_since: float | None = None
        self._rc_lost_since: float | None = None
        self._last_switch_serial = rc.switch_serial
        self._crash_reported = False
        self.estimate_ok = True  # set by the runner from the estimator's validity flags
        self.battery_dead = False
        self._takeoff_target_d: float | None = None
        self._resume_sp_t: float | None = None  # first setpoint after an offboard-loss failsafe

    # ---------------------------------------------------------------- reported state
    @property
    def nav(self) -> Nav:
        return self.failsafe_nav if self.failsafe_nav is not None else self.user_nav

    def ready(self, t_s: float) -> bool:
        return t_s >= self.boot.armable_s and self.estimate_ok

    def position_valid(self, t_s: float) -> bool:
        return t_s >= self.boot.local_position_s and self.estimate_ok

    def system_status(self, t_s: float) -> int:
        # MAV_STATE: 0 UNINIT, 3 STANDBY, 4 ACTIVE, 5 CRITICAL
        if t_s < self.boot.armable_s:
            return 0
        if self.armed and self.failsafe:
            return 5
        return 4 if self.armed else 3

    def offboard_signal(self, t_s: float) -> bool:
        """PX4's offboard_control_signal: fresh within COM_OF_LOSS_T (+ PX4's reaction latency)."""
        if not self._sp_times:
            return False
        return t_s - self._sp_times[-1] <= self.params.f("COM_OF_LOSS_T") + OFFBOARD_LOSS_LATENCY_S

    def offboard_streaming(self, t_s: float) -> bool:
        """Setpoints arrive at >= 2 Hz: needed to switch into OFFBOARD or arm in it."""
        if len(self._sp_times) < 2:
            return False
        return (t_s - self._sp_times[-1] <= OFFBOARD_MIN_INTERVAL_S
                and self._sp_times[-1] - self._sp_times[-2] <= OFFBOARD_MIN_INTERVAL_S)

    def _event(self, t_s: float, event: str, **kw: Any) -> None:
        rec = {"t_s": round(t_s, 4), "event": event, **kw}
        self.events.append(rec)
        self._log(event, t_s=round(t_s, 4), **kw)

    # ---------------------------------------------------------------- commands
    def arm(self, t_s: float) -> int:
        if self.armed:
            return ACCEPTED
        reason = self._arm_refusal(t_s)
        if reason:
            self._event(t_s, "arm_rejected", reason=reason)
            self._statustext(3, f"Arming denied: {reason}")
            return TEMPORARILY_REJECTED
        self.armed = True
        self.arm_t_s = t_s
        self._took_off = False
        self._landed_since = None
        self.quad.set_armed(True)
        self._set_home(t_s)  # PX4 sets home again on arming
        self._event(t_s, "armed", nav=self.nav.name)
        self._apply_nav(t_s, entering=True)
        return ACCEPTED

    def _arm_refusal(self, t_s: float) -> str | None:
        if t_s < self.boot.armable_s:
            return "system not ready (pre-arm checks)"
        if not self.estimate_ok:
            return "no valid position estimate"
        if self.battery_dead:
            return "battery"
        if self.truth_crashed():
            return "vehicle crashed"
        nav = self.nav
        if nav == Nav.AUTO_LAND:
            return "not allowed in LAND"
        if nav == Nav.AUTO_RTL:
            return "not allowed in RTL"
        if nav.is_manual and not self.rc.active:
            return f"{nav.name} requires RC"
        if nav == Nav.OFFBOARD and not self.offboard_streaming(t_s):
            return "no offboard setpoints"
        return None

    def disarm(self, t_s: float, force: bool = False, reason: str = "command") -> int:
        if not self.armed:
            return ACCEPTED
        if not force and not self._landed():
            self._event(t_s, "disarm_rejected", reason="not landed")
            self._statustext(3, "Disarming denied: not landed")
            return TEMPORARILY_REJECTED
        self._do_disarm(t_s, reason)
        return ACCEPTED

    def _do_disarm(self, t_s: float, reason: str) -> None:
        self.armed = False
        self.quad.set_armed(False)
        self.flying = "idle"
        # A failsafe acts only while armed: the nav state goes back to the intention (PX4 shows
        # OFFBOARD on the ground after the offboard-loss descend disarmed).
        self._clear_failsafe(t_s, why="disarmed")
        if self.user_nav in (Nav.AUTO_LAND, Nav.AUTO_RTL, Nav.AUTO_TAKEOFF):
            self.user_nav = Nav.AUTO_LOITER  # "Disarmed by landing", nav_state back to Loiter
        self._event(t_s, "disarmed", reason=reason)
        self._statustext(6, f"Disarmed by {reason}")

    def terminate(self, t_s: float) -> int:
        """MAV_CMD_DO_FLIGHTTERMINATION: motors off now, wherever the vehicle is."""
        self._do_disarm(t_s, reason="flight termination")
        return ACCEPTED

    def battery_emergency(self, t_s: float, remaining: float) -> None:
        """COM_LOW_BAT_ACT at the emergency level: land (once; the runner checks the level)."""
        if self.armed and self.failsafe is None:
            self._event(t_s, "failsafe", reason="battery", action="land", remaining=round(remaining, 3))
            self._statustext(2, "Failsafe activated: battery emergency, landing")
            self._enter_failsafe(t_s, "battery", "land")

    def set_mode(self, t_s: float, nav: Nav, source: str = "command") -> int:
        """A mode request (DO_SET_MODE, the pilot's switch, stick override)."""
        if nav == Nav.OFFBOARD and not self.offboard_streaming(t_s):
            self._event(t_s, "mode_rejected", nav=nav.name, reason="no offboard setpoints at >= 2 Hz")
            self._statustext(4, "Switching to Offboard is currently not available")
            return TEMPORARILY_REJECTED
        # PX4 (UserModeIntention::change) takes any mode while disarmed and checks it at arming
        # (measured on real PX4 SITL: POSCTL with no manual control is taken on the ground, then
        # arming is refused; in flight it is refused): only an armed vehicle refuses a manual mode.
        if nav.is_manual and not self.rc.active and self.armed:
            self._event(t_s, "mode_rejected", nav=nav.name, reason="no RC")
            self._statustext(4, f"Switching to {nav.name} is currently not available")
            return TEMPORARILY_REJECTED
        if nav in (Nav.AUTO_LOITER, Nav.AUTO_RTL, Nav.AUTO_TAKEOFF, Nav.AUTO_LAND, Nav.OFFBOARD, Nav.POSCTL) \
                and not self.position_valid(t_s):
            self._event(t_s, "mode_rejected", nav=nav.name, reason="no position estimate")
            return TEMPORARILY_REJECTED
        previous = self.nav
        self.user_nav = nav
        # An explicit mode change ends a failsafe: the intention is now the new mode.
        if self.failsafe is not None:
            self._clear_failsafe(t_s, why=f"mode {nav.name} ({source})")
        if nav == Nav.AUTO_TAKEOFF:
            self._takeoff_target_d = None
        self._event(t_s, "mode", nav=nav.name, previous=previous.name, source=source)
        self._apply_nav(t_s, entering=True)
        return ACCEPTED

    def takeoff(self, t_s: float) -> int:
        return self.set_mode(t_s, Nav.AUTO_TAKEOFF)

    def land(self, t_s: float) -> int:
        return self.set_mode(t_s, Nav.AUTO_LAND)

    def rtl(self, t_s: float) -> int:
        return self.set_mode(t_s, Nav.AUTO_RTL)

    def hold(self, t_s: float) -> int:
        return self.set_mode(t_s, Nav.AUTO_LOITER)

    def offboard_setpoint(self, t_s: float, sp: OffboardSetpoint) -> None:
        if self.failsafe == "offboard_lost" and self._resume_sp_t is None:
            self._resume_sp_t = t_s
        self._sp_times.append(t_s)
        self.sp = sp
        if self.nav == Nav.OFFBOARD and self.armed:
            self._fly_setpoint()

    # ---------------------------------------------------------------- the periodic update
    def update(self, t_s: float) -> None:
        self._update_landed(t_s)
        if self.truth_crashed() and not self._crash_reported:
            self._crash_reported = True
            self._event(t_s, "crash", nav=self.nav.name)
            self._statustext(2, "Crash detected")
        self._update_rc(t_s)
        self._update_offboard(t_s)
        if not self.armed:
            return
        nav = self.nav
        if nav == Nav.AUTO_TAKEOFF and self.flying == "takeoff":
            self._check_takeoff_done(t_s)
        if nav.is_manual and self.rc.active:
            self.quad.fly_sticks(self.rc.sticks)
        self._update_auto_disarm(t_s)

    def _update_offboard(self, t_s: float) -> None:
        signal = self.offboard_signal(t_s)
        if self.user_nav != Nav.OFFBOARD or not self.armed:
            return
        if self.failsafe is None and not signal:
            last = self._sp_times[-1] if self._sp_times else math.nan
            action = OBL_ACTIONS.get(self.params.i("COM_OBL_RC_ACT"), "hold")
            self._event(t_s, "failsafe", reason="offboard_lost", action=action,
                        since_last_setpoint_s=round(t_s - last, 4))
            self._statustext(2, "Failsafe activated")
            self._enter_failsafe(t_s, "offboard_lost", action)
        elif self.failsafe == "offboard_lost" and signal:
            # PX4: the intention is still OFFBOARD, so it goes back by itself.
            first = self._resume_sp_t if self._resume_sp_t is not None else t_s
            self._clear_failsafe(t_s, why="offboard setpoints resumed",
                                 since_first_setpoint_s=round(t_s - first, 4))
            self._apply_nav(t_s, entering=True)

    def _update_rc(self, t_s: float) -> None:
        rc = self.rc
        if rc.connected and rc.lost:
            if self._rc_lost_since is None:
                self._rc_lost_since = t_s
            if (self.armed and self.failsafe is None
                    and t_s - self._rc_lost_since >= self.params.f("COM_RC_LOSS_T")
                    and not self._rc_loss_excepted()):
                action = RCL_ACTIONS.get(self.params.i("NAV_RCL_ACT"), "return")
                if action != "none" or self.nav.is_manual:
                    if action == "none":
                        action = "land"
                    self._event(t_s, "failsafe", reason="rc_lost", action=action)
                    self._statustext(2, "Failsafe activated: manual control lost")
                    self._enter_failsafe(t_s, "rc_lost", action)
            return
        self._rc_lost_since = None
        if self.failsafe == "rc_lost" and rc.active:
            self._clear_failsafe(t_s, why="RC regained")
            self._apply_nav(t_s, entering=True)
        if not rc.active:
            return
        # The pilot's mode switch acts on a change of position only.
        if rc.switch_serial != self._last_switch_serial:
            self._last_switch_serial = rc.switch_serial
            value = self.params.i(f"COM_FLTMODE{rc.switch_slot}")
            nav = FLTMODE_VALUES.get(value)
            if nav is not None:
                self.set_mode(t_s, nav, source="rc_switch")
        # Stick override (COM_RC_OVERRIDE bit 0: auto modes, bit 1: offboard).
        if self.armed:
            bits = self.params.i("COM_RC_OVERRIDE")
            nav = self.nav
            allowed = (nav.is_auto and bits & 1) or (nav == Nav.OFFBOARD and bits & 2)
            if allowed and self._sticks_moved():
                self._event(t_s, "rc_override", previous=nav.name)
                self.set_mode(t_s, Nav.POSCTL, source="stick_override")

    def _sticks_moved(self) -> bool:
        s = self.rc.sticks
        thr = self.params.f("COM_RC_STICK_OV") / 100.0
        return max(abs(s.roll), abs(s.pitch), abs(s.yaw), abs(2.0 * s.throttle - 1.0)) > thr

    def _rc_loss_excepted(self) -> bool:
        bits = self.params.i("COM_RCL_EXCEPT")  # bit 0 mission, 1 hold, 2 offboard
        nav = self.nav
        return bool((nav == Nav.AUTO_LOITER and bits & 2) or (nav == Nav.OFFBOARD and bits & 4))

    def _enter_failsafe(self, t_s: float, reason: str, action: str) -> None:
        self.failsafe = reason
        self._resume_sp_t = None
        if action in ("terminate", "disarm"):
            self._do_disarm(t_s, reason=f"failsafe ({reason})")
            return
        if action in ("position", "altitude", "manual"):
            nav = {"position": Nav.POSCTL, "altitude": Nav.ALTCTL, "manual": Nav.MANUAL}[action]
            self.failsafe_nav = nav
            if self.rc.active:
                self.quad.fly_sticks(self.rc.sticks)
                self.flying = "sticks"
            else:
                # No RC: the mode cannot run, flight_mode_manager's emergency descend flies it;
                # the reported mode stays the fallback mode (POSCTL for the default 0).
                self.quad.fly_descend()
                self.flying = "descend"
            return
        self.failsafe_nav = {"hold": Nav.AUTO_LOITER, "return": Nav.AUTO_RTL, "land": Nav.AUTO_LAND}[action]
        self._apply_nav(t_s, entering=True)

    def _clear_failsafe(self, t_s: float, why: str, **kw: Any) -> None:
        if self.failsafe is None:
            return
        self._resume_sp_t = None
        self._event(t_s, "failsafe_cleared", reason=self.failsafe, why=why, **kw)
        self.failsafe = None
        self.failsafe_nav = None

    def _apply_nav(self, t_s: float, entering: bool) -> None:
        """Tell the quad what to fly for the current nav state (on entry)."""
        if not self.armed:
            return
        nav = self.nav
        q = self.quad
        if nav == Nav.OFFBOARD:
            if self.sp is not None:
                self._fly_setpoint()
            else:
                q.fly_hold()
                self.flying = "hold"
        elif nav == Nav.AUTO_LOITER:
            q.fly_hold()
            self.flying = "hold"
        elif nav == Nav.AUTO_TAKEOFF:
            q.fly_takeoff(self.params.f("MIS_TAKEOFF_ALT"))
            self.flying = "takeoff"
            self._takeoff_target_d = self._est_pos()[2] - self.params.f("MIS_TAKEOFF_ALT")
        elif nav == Nav.AUTO_LAND:
            q.fly_land()
            self.flying = "land"
        elif nav == Nav.AUTO_RTL:
            home = self.home_ned if self.home_ned is not None else np.zeros(3)
            pos = self._est_pos()
            alt = self.params.f("RTL_RETURN_ALT")
            if math.hypot(pos[0] - home[0], pos[1] - home[1]) < self.params.f("RTL_MIN_DIST"):
                alt = max(0.0, float(home[2] - pos[2]))  # close to home: no climb (RTL_MIN_DIST)
            q.fly_rtl(home, alt)
            self.flying = "rtl"
        elif nav.is_manual:
            if self.rc.active:
                q.fly_sticks(self.rc.sticks)
                self.flying = "sticks"
            else:
                q.fly_descend()
                self.flying = "descend"

    def _fly_setpoint(self) -> None:
        sp = self.sp
        assert sp is not None
        try:
            if sp.kind == "attitude":
                self.quad.fly_attitude(sp.q_ned_frd, sp.thrust, sp.body_rates)
                self.flying = "offboard_attitude"
            else:
                self.quad.fly_position(sp.pos_ned, sp.vel_ned, sp.acc_ned, sp.yaw_rad, sp.yaw_rate_rad_s)
                self.flying = "offboard_position"
        except ValueError as exc:  # a setpoint the vehicle cannot fly: dropped, like PX4
            self._log("setpoint_rejected", error=str(exc))

    def _check_takeoff_done(self, t_s: float) -> None:
        # PX4 navigator: the takeoff item is reached within NAV_MC_ALT_RAD of its altitude; the
        # vehicle then loiters at the takeoff point (the quad keeps flying its takeoff target).
        if self._takeoff_target_d is None:
            return
        d = self._est_pos()[2]
        if d <= self._takeoff_target_d + self.params.f("NAV_MC_ALT_RAD"):
            self.user_nav = Nav.AUTO_LOITER
            self._event(t_s, "takeoff_done", nav="AUTO_LOITER")
            self._takeoff_target_d = None

    # ---------------------------------------------------------------- land detection
    def _landed(self) -> bool:
        try:
            return bool(self.quad.landed)
        except AttributeError:
            return bool(self._truth().on_ground)

    def truth_crashed(self) -> bool:
        return bool(getattr(self._truth(), "crashed", False))

    def _update_landed(self, t_s: float) -> None:
        landed = self._landed()
        if not landed:
            if self.armed and not self._took_off:
                self._took_off = True
                self._event(t_s, "takeoff_detected")
            self._landed_since = None
        elif self._landed_since is None:
            self._landed_since = t_s
            if self.armed and self._took_off:
                self._event(t_s, "landing_detected")

    def _update_auto_disarm(self, t_s: float) -> None:
        if self._landed_since is None:
            return
        landed_for = t_s - self._landed_since
        if self._took_off:
            delay = self.params.f("COM_DISARM_LAND")
            if delay > 0 and landed_for >= delay:
                self._do_disarm(t_s, reason="landing")
        else:
            delay = self.params.f("COM_DISARM_PRFLT")
            if delay > 0 and t_s - self.arm_t_s >= delay and landed_for >= delay:
                self._do_disarm(t_s, reason="auto preflight disarming")

    # ---------------------------------------------------------------- helpers
    def _est_pos(self) -> np.ndarray:
        from daemon.sim.link import estimate_of  # one place that knows the estimate's shape

        return estimate_of(self.quad).pos_ned

    def _set_home(self, t_s: float) -> None:
        self.home_ned = np.array(self._est_pos(), dtype=float)
        self.home_set_t_s = t_s
        self._event(t_s, "home_set", home_ned=[round(float(x), 3) for x in self.home_ned])

    def ensure_home(self, t_s: float) -> None:
        """PX4 sets home once the position is valid (and again on arming)."""
        if self.home_ned is None and self.position_valid(t_s):
            self._set_home(t_s)

    def landed_state(self, t_s: float) -> int:
        # MAV_LANDED_STATE: 0 undefined, 1 on ground, 2 in air, 3 takeoff, 4 landing
        if t_s < self.boot.local_position_s:
            return 0
        if self._landed() or not self.armed:
            return 1
        if self.nav == Nav.AUTO_TAKEOFF:
            return 3
        if self.nav == Nav.AUTO_LAND or self.flying in ("land", "descend"):
            return 4
        return 2
