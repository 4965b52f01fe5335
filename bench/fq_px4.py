"""Real PX4 SITL (SIH) for bench/flight_quality.py ``--vehicle px4``.

A ``Px4Vehicle`` looks to the flight programme like the simulated vehicle of bench/simtap.py
(``.control.truth()``, ``wait_for``, ``request``, ``.mavlink_url``), but every figure comes from a
real PX4 SITL instance started through daemon/px4sitl (a locked free instance):

- truth: SIH ground truth (HIL_STATE_QUATERNION on 19410+N) on PX4's simulation clock
  (HIL_ACTUATOR_CONTROLS.time_usec), NED about the take-off point with PX4's map projection;
- estimate: what the controller flying the vehicle sees (offboardd: the position in the daemon's
  reply to each ``follow``, i.e. what it logs; the baseline: PX4's LOCAL_POSITION_NED, the EKF2
  output mc_pos_control runs on);
- payload: PX4's own SIH_MASS parameter (SIH re-reads its parameters in flight), true hover thrust
  m g / (4 SIH_T_MAX); PX4's hover-thrust estimate from its uORB topic ``hover_thrust_estimate``.
- wind: SIH (this build) has no wind model (no SIH_WIND_* parameter), so the wind scenario is not
  flown on PX4.

The baseline pilot (``Px4BaselineDriver``) is a small companion program: it streams
SET_POSITION_TARGET_LOCAL_NED (position + velocity + acceleration, yaw held) in OFFBOARD at 50 Hz,
the same message MAVSDK's ``offboard.set_position_velocity_acceleration_ned`` sends, so PX4's own
mc_pos_control flies the trajectory with the same feed-forward offboardd gets.
"""

from __future__ import annotations

import contextlib
import math
import re
import threading
import time
from typing import Any, Callable

from daemon.px4sitl.launcher import Px4Sitl, start_px4

G = 9.80665
SIH_T_MAX_N = 5.0
PX4_PARAMS = {"COM_OBL_RC_ACT": 5}   # offboard loss -> Hold (the daemon insists on it too)


class Px4Control:
    """The ``sim.control`` face of a real PX4: truth + the flying controller's estimate."""

    def __init__(self, px4: Px4Sitl) -> None:
        self.px4 = px4
        self.estimate_fn: Callable[[], tuple[float, float, float]] = lambda: (math.nan, math.nan, math.nan)
        self.mass_kg = 1.0
        self._t_air0: float | None = None
        self.home_ned = (0.0, 0.0, 0.0)

    def truth(self) -> dict[str, Any]:
        tr = self.px4.truth.truth()
        est = self.estimate_fn()
        if tr.armed and tr.pos_ned[2] < -0.3 and self._t_air0 is None:
            self._t_air0 = tr.t_s
        return {"t_s": tr.t_s, "pos_ned": tr.pos_ned, "vel_ned": tr.vel_ned, "mode": tr.mode, "armed": tr.armed,
                "estimate": {"pos_ned": est, "q_ned_frd": tr.q_ned_frd},
                "crashed": bool(tr.tilt_deg > 80.0),
                "home_ned": self.home_ned, "time_in_air_s": (tr.t_s - self._t_air0) if self._t_air0 is not None else 0.0}

    def wait_for(self, pred: Callable[[dict[str, Any]], bool], sim_timeout_s: float) -> dict[str, Any]:
        t0 = self.truth()["t_s"]
        wall_end = time.monotonic() + 3 * sim_timeout_s + 30
        while True:
            tr = self.truth()
            if pred(tr):
                return tr
            if tr["t_s"] - t0 > sim_timeout_s or time.monotonic() > wall_end:
                raise TimeoutError(f"px4: condition not met within {sim_timeout_s} s sim; last mode {tr['mode']} "
                                   f"pos {[round(v, 2) for v in tr['pos_ned']]}{self.px4._tail_note()}")
            time.sleep(0.02)

    def inject(self, fault: str, **kw: Any) -> None:
        raise NotImplementedError(f"px4: SIH cannot inject {fault!r}")

    def request(self, what: str, **kw: Any) -> dict[str, Any]:
        if what == "bench_payload":
            self.mass_kg = 1.0 * float(kw["mass_factor"])
            self.px4.param_set("SIH_MASS", round(self.mass_kg, 4))
            return {}
        if what == "bench_hover":
            return {"true_hover_thrust": self.mass_kg * G / (4 * SIH_T_MAX_N)}
        raise NotImplementedError(f"px4: no {what!r}")


def px4_hover_thrust_estimate(px4: Px4Sitl) -> float:
    """PX4's mc_hover_thrust_estimator output (uORB hover_thrust_estimate), via PX4's shell."""
    with contextlib.suppress(Exception):
        out = px4.shell("listener", "hover_thrust_estimate", "-n", "1", timeout_s=5.0)
        m = re.search(r"\bhover_thrust: ([-0-9.eE+]+)", out)
        if m:
            return float(m.group(1))
    return math.nan


class Px4Vehicle:
    """A real PX4 SITL instance for one flight (context manager), the sim handle's shape."""

    def __init__(self) -> None:
        self.px4 = start_px4(params=PX4_PARAMS)
        self.mavlink_url = self.px4.mavsdk_url
        self.instance = self.px4.instance
        self.control = Px4Control(self.px4)
        self.px4.truth.set_reference()  # NED about the take-off point (the vehicle sits on it)

    def __enter__(self) -> "Px4Vehicle":
        return self

    def __exit__(self, *exc: object) -> None:
        self.px4.close()


class Px4BaselineDriver:
    """PX4's own position controller flies: SET_POSITION_TARGET_LOCAL_NED in OFFBOARD (pymavlink)."""

    name = "px4"

    def __init__(self, veh: Px4Vehicle) -> None:
        from pymavlink import mavutil

        self.veh = veh
        self.m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{veh.px4.ports.onboard}", source_system=245,
                                            source_component=191)
        self.sysid = veh.px4.ports.sysid
        self._stop = threading.Event()
        self.streaming = True
        self.yaw = 0.0
        self.est = (math.nan, math.nan, math.nan)
        self._lock = threading.Lock()
        if self.m.recv_match(type="HEARTBEAT", blocking=True, timeout=20) is None:
            raise RuntimeError("px4 baseline: no HEARTBEAT from PX4")
        self._rx = threading.Thread(target=self._drain, daemon=True, name="px4baseline-rx")
        self._rx.start()
        self._hte = math.nan
        self._hte_th = threading.Thread(target=self._poll_hte, daemon=True, name="px4baseline-hte")
        self._hte_th.start()
        veh.control.estimate_fn = lambda: self.est

    def _drain(self) -> None:
        last_hb = 0.0
        while not self._stop.is_set():
            msg = None
            with contextlib.suppress(Exception):
                msg = self.m.recv_match(blocking=True, timeout=0.05)
            if msg is not None:
                kind = msg.get_type()
                if kind == "LOCAL_POSITION_NED":
                    self.est = (msg.x, msg.y, msg.z)
                elif kind == "ATTITUDE":
                    self._att_yaw = msg.yaw
            if time.monotonic() - last_hb > 1.0:
                last_hb = time.monotonic()
                with contextlib.suppress(Exception):
                    self.m.mav.heartbeat_send(18, 8, 0, 0, 4)  # MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID

    def _cmd(self, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.m.mav.command_long_send(self.sysid, 1, command, 0, *p)

    def takeoff(self) -> None:
        c = self.veh.control
        for _ in range(10):
            self._cmd(400, 1.0)  # arm
            try:
                c.wait_for(lambda t: t["armed"], 2.0)
                break
            except TimeoutError:
                continue
        else:
            raise RuntimeError("px4 baseline: arming refused")
        self._cmd(22, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)  # NAV_TAKEOFF (MIS_TAKEOFF_ALT)
        c.wait_for(lambda t: t["mode"] == "AUTO_LOITER" and t["pos_ned"][2] < -2.0 and abs(t["vel_ned"][2]) < 0.2, 60.0)
        self.yaw = getattr(self, "_att_yaw", 0.0)
        p = self.est
        t_end = time.monotonic() + 1.2  # PX4 wants the stream before OFFBOARD
        while time.monotonic() < t_end:
            self.send(p, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
            time.sleep(0.02)
        for _ in range(30):
            self._cmd(176, 1.0, 6.0, 0.0)  # DO_SET_MODE custom main OFFBOARD
            for _ in range(5):
                self.send(p, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
                time.sleep(0.02)
            if c.truth()["mode"] == "OFFBOARD":
                break
            time.sleep(0.2)
        else:
            raise RuntimeError("px4 baseline: OFFBOARD not entered")

    def send(self, pos: Any, vel: Any, acc: Any) -> None:
        if self.streaming:
            mask = 0x800  # yaw rate ignored; position, velocity, acceleration and yaw used
            self.m.mav.set_position_target_local_ned_send(0, self.sysid, 1, 1, mask, pos[0], pos[1], pos[2], vel[0], vel[1],
                                                          vel[2], acc[0], acc[1], acc[2], self.yaw, 0.0)

    def _poll_hte(self) -> None:
        # PX4's shell answers in 0.1-2 s on a loaded host: never in the setpoint loop's way
        while not self._stop.wait(0.5):
            v = px4_hover_thrust_estimate(self.veh.px4)
            if math.isfinite(v):
                self._hte = v

    def hover_thrust_estimate(self) -> float:
        """PX4's latest hover-thrust estimate (polled every 0.5 s in the background)."""
        return self._hte

    def trigger_failsafe(self) -> None:
        self.streaming = False  # the companion stops: PX4's offboard loss (COM_OF_LOSS_T) -> Hold

    def close(self) -> None:
        self._stop.set()
        self._rx.join(1.0)
        self._hte_th.join(5.0)
        with contextlib.suppress(Exception):
            self.m.close()
