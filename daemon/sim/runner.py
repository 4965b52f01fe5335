"""The simulated autopilot put together, and the real-time loop that runs it.

``Autopilot`` owns the pure vehicle (SimQuad), the parameter store, the commander and the MAVLink
links; ``step()`` advances everything by one physics step (4 ms). ``run_realtime`` paces steps to
the wall clock in one thread: each step reads the links, lets the commander decide, steps the
vehicle and sends whatever streams are due; between steps it serves the control channel. One
thread keeps it deterministic for a seed and free of locks. If the host stalls, up to
``MAX_CATCHUP_STEPS`` are run back to back; beyond that sim time slips (counted in ``slips``).
"""

from __future__ import annotations

import math
import random
import selectors
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from daemon.control.types import Sticks
from daemon.sim import link as ml
from daemon.sim.commander import Boot, Commander, VirtualRc
from daemon.sim.params import ParamStore

MAX_CATCHUP_STEPS = 25  # 100 ms of sim time run back to back after a host stall


@dataclass
class LoopStats:
    steps: int = 0
    slips: int = 0  # steps skipped because the host fell more than MAX_CATCHUP_STEPS behind
    slipped_s: float = 0.0
    busy_s: float = 0.0  # wall time spent working (not sleeping)
    started_wall: float = 0.0


class Autopilot:
    """Everything one simulated PX4 vehicle is; implements ``daemon.sim.link.Vehicle``."""

    def __init__(self, quad: Any, params: ParamStore, boot: Boot, rng: random.Random,
                 log: Callable[..., None] | None = None) -> None:
        self.quad = quad
        self.params = params
        self.rng = rng
        self.log = log or (lambda event, **kw: None)
        self.rc = VirtualRc()
        self.links: dict[str, ml.MavlinkLink] = {}
        self._step = 0
        self._tr_cache: tuple[int, Any] | None = None
        self.commander = Commander(quad, params, self.rc, boot, log=self.log, statustext=self.statustext,
                                   truth=self.tr)
        self.ref_lat_deg = 47.397743  # SIH_LOC_LAT0/LON0/H0 at full precision (meta.json)
        self.ref_lon_deg = 8.545594
        self.ref_alt_m = 489.4
        self._est_cache: tuple[int, ml.Est] | None = None
        self._tr_cache: tuple[int, Any] | None = None
        self._step = 0
        self._manual_control_t: float | None = None
        self.dt_s = float(getattr(quad, "dt_s", 0.004))
        params.on_change(self._param_changed)

    # -- link.Vehicle ----------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        return self._step * self.dt_s

    def est(self) -> ml.Est:
        if self._est_cache is None or self._est_cache[0] != self._step:
            self._est_cache = (self._step, ml.estimate_of(self.quad))
        return self._est_cache[1]

    def tr(self) -> Any:
        if self._tr_cache is None or self._tr_cache[0] != self._step:
            self._tr_cache = (self._step, self.quad.truth)
        return self._tr_cache[1]

    @property
    def battery_remaining(self) -> float:
        b = getattr(self.tr(), "battery_remaining", 1.0)
        return max(0.0, min(1.0, float(b)))

    @property
    def battery_voltage_v(self) -> float:
        v = getattr(self.tr(), "battery_voltage_v", None)
        if v is not None:
            return float(v)
        return 4 * (3.6 + 0.45 * self.battery_remaining)  # 4S between BAT1_V_EMPTY and V_CHARGED

    def statustext(self, severity: int, text: str) -> None:
        self.log("statustext", severity=severity, text=text)
        for lk in self.links.values():
            lk.send(lk.mav.statustext_encode(severity, text.encode()[:50]))

    def all_links(self) -> list[ml.MavlinkLink]:
        return list(self.links.values())

    def manual_control(self, msg: Any) -> None:
        """MANUAL_CONTROL from a MAVLink joystick (PX4's COM_RC_IN_MODE 1): drives the RC."""
        self._manual_control_t = self.t_s
        self.rc.connected = True
        self.rc.lost = False
        self.rc.sticks = Sticks(roll=_clip(msg.y / 1000.0), pitch=_clip(msg.x / 1000.0),
                                yaw=_clip(msg.r / 1000.0), throttle=max(0.0, min(1.0, msg.z / 1000.0)))

    # -- stepping ----------------------------------------------------------------------------
    def add_link(self, lk: ml.MavlinkLink) -> None:
        self.links[lk.name] = lk

    def step(self) -> None:
        t = self.t_s
        for lk in self.links.values():
            for msg in lk.receive():
                try:
                    ml.handle(self, lk, msg)
                except (ValueError, TypeError, AttributeError) as exc:
                    # one malformed message must not stop the vehicle; PX4 drops it too
                    self.log("message_dropped", link=lk.name, msg=msg.get_type(), error=str(exc))
        c = self.commander
        if self._manual_control_t is not None and t - self._manual_control_t > self.params.f("COM_RC_LOSS_T"):
            self.rc.lost = True
        e = self.est()
        c.estimate_ok = bool(e.pos_valid) and all(math.isfinite(float(x)) for x in e.pos_ned)
        # PX4 COM_LOW_BAT_ACT 3: land at the emergency level (BAT_EMERGEN_THR)
        c.battery_dead = self.battery_remaining <= self.params.f("BAT_EMERGEN_THR")
        c.ensure_home(t)
        if c.battery_dead and self.params.i("COM_LOW_BAT_ACT") in (2, 3):
            c.battery_emergency(t, self.battery_remaining)
        c.update(t)
        self.quad.step()
        self._step += 1
        for lk in self.links.values():
            ml.send_due(self, lk)
            lk.flush_delayed()

    def _param_changed(self, p: Any) -> None:
        # The onboard controllers read PX4 parameters too (MPC_*, MC_*): hand changes over.
        for attr in ("set_param", "set_params"):
            fn = getattr(self.quad, attr, None)
            if fn is not None:
                try:
                    fn(p.name, p.value) if attr == "set_param" else fn({p.name: p.value})
                except (KeyError, ValueError, TypeError):
                    pass
                break
        self.log("param_set", name=p.name, value=p.value)

    # -- ground truth ------------------------------------------------------------------------
    def truth(self) -> dict[str, Any]:
        tr = self.tr()
        c = self.commander
        e = self.est()
        q = [float(x) for x in tr.q_ned_frd]
        roll, pitch, yaw = ml.quat_to_euler(np.array(q))
        return {
            "t_s": round(self.t_s, 4),
            "pos_ned": _list(tr.pos_ned),
            "vel_ned": _list(tr.vel_ned),
            "q_ned_frd": q,
            "euler_deg": [math.degrees(roll), math.degrees(pitch), math.degrees(yaw)],
            "omega_frd": _list(tr.omega_frd),
            "acc_ned": _list(getattr(tr, "acc_ned", (0.0, 0.0, 0.0))),
            "thrust": float(getattr(tr, "thrust", 0.0) or 0.0),
            "motors": _list(getattr(tr, "motors", ())),
            "on_ground": bool(getattr(tr, "on_ground", False)),
            "crashed": bool(getattr(tr, "crashed", False)),
            "crash_reason": str(getattr(tr, "crash_reason", "")),
            "time_in_air_s": float(getattr(tr, "time_in_air_s", 0.0)),
            "landed": bool(c._landed()),
            "armed": c.armed,
            "mode": c.nav.name,
            "user_mode": c.user_nav.name,
            "custom_mode": c.nav.custom_mode,
            "failsafe": c.failsafe,
            "flying": c.flying,
            "home_ned": _list(c.home_ned) if c.home_ned is not None else None,
            "last_setpoint_t_s": c._sp_times[-1] if c._sp_times else None,
            "offboard_signal": c.offboard_signal(self.t_s),
            "estimate": {
                "t_s": e.t_s, "pos_ned": _list(e.pos_ned), "vel_ned": _list(e.vel_ned),
                "q_ned_frd": _list(e.q_ned_frd), "valid": e.pos_valid,
                "xy_reset_counter": e.xy_reset_counter, "z_reset_counter": e.z_reset_counter,
            },
            "battery_remaining": self.battery_remaining,
            "wind_ned": _list(getattr(tr, "wind_ned", (0.0, 0.0, 0.0))),
            "rc": {"connected": self.rc.connected, "lost": self.rc.lost,
                   "sticks": [self.rc.sticks.roll, self.rc.sticks.pitch, self.rc.sticks.yaw, self.rc.sticks.throttle],
                   "switch_slot": self.rc.switch_slot},
        }


def _list(v: Any) -> list[float]:
    return [float(x) for x in v]


def _clip(x: float) -> float:
    return max(-1.0, min(1.0, x))


def run_realtime(ap: Autopilot, sel: selectors.BaseSelector, on_ready: Callable[[], None],
                 should_stop: Callable[[], bool], stats: LoopStats, speed: float = 1.0) -> None:
    """Pace ``ap.step()`` to the wall clock; dispatch selector events (the control channel).

    Selector keys carry a callable in ``data``; it is called with the key's events."""
    dt = ap.dt_s / speed
    t0 = time.monotonic()
    stats.started_wall = t0
    on_ready()
    done = 0
    while not should_stop():
        now = time.monotonic()
        behind = int((now - t0) / dt) - done
        if behind > MAX_CATCHUP_STEPS:
            skipped = behind - MAX_CATCHUP_STEPS
            t0 += skipped * dt
            stats.slips += skipped
            stats.slipped_s += skipped * ap.dt_s
            behind = MAX_CATCHUP_STEPS
        w0 = time.monotonic()
        for _ in range(max(0, behind)):
            ap.step()
            done += 1
        stats.steps = done
        stats.busy_s += time.monotonic() - w0
        timeout = t0 + (done + 1) * dt - time.monotonic()
        for key, events in sel.select(timeout=max(0.0, timeout)):
            w1 = time.monotonic()
            key.data(key, events)
            stats.busy_s += time.monotonic() - w1
