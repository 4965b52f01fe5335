"""Helpers for the flight-log tests: a scripted closed-loop flight recorded into a ULog.

The flight is flown by a controller (by default a small deterministic stand-in for the
position law, ``ToyController``; the real PositionController where it exists) against a
point-mass vehicle, through every kind of ControlInput, with an estimator reset, a gain
change and a controller reset on the way, so that replay has everything to reproduce.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Callable

import numpy as np
from daemon.control.params import ControlParams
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
)
from daemon.flightlog.recorder import FlightRecorder, TickTiming

G = 9.81


class ToyController:
    """Deterministic, stateful (integrator, previous velocity, arming edge): enough to make a
    replay that skips a reset, a gain change or an input differ."""

    def __init__(self, params: ControlParams) -> None:
        self.params = params
        self.reset()

    def set_params(self, params: ControlParams) -> None:
        self.params = params

    def reset(self) -> None:
        self.integ = np.zeros(3)
        self.prev_vel = None
        self.armed = False
        self.pos_sp = None

    def update(self, s: VehicleState, inp: ControlInput, dt_s: float) -> ControlOutput:
        p = self.params
        dt = min(max(dt_s, 0.002), 0.040)
        if s.armed and not self.armed:
            self.integ[:] = 0.0
            self.pos_sp = np.array(s.pos_ned, dtype=float)
        self.armed = s.armed
        if self.pos_sp is None:
            self.pos_sp = np.array(s.pos_ned, dtype=float)
        vel_ff = np.zeros(3)
        if inp.mode is Mode.OFFBOARD and inp.offboard is not None:
            sp = np.where(np.isnan(inp.offboard.pos_ned), s.pos_ned, inp.offboard.pos_ned)
            self.pos_sp = np.array(sp)
            vel_ff = np.nan_to_num(inp.offboard.vel_ned)
        elif inp.mode is Mode.POSCTL and inp.sticks is not None:
            vel_ff = np.array([inp.sticks.pitch, inp.sticks.roll, -(inp.sticks.throttle - 0.5) * 2])
            self.pos_sp = self.pos_sp + vel_ff * dt
        elif inp.mode is Mode.AUTO and isinstance(inp.auto, Takeoff):
            self.pos_sp = np.array([self.pos_sp[0], self.pos_sp[1], -inp.auto.alt_m])
        elif inp.mode is Mode.AUTO and isinstance(inp.auto, Waypoints):
            self.pos_sp = np.array(inp.auto.points_ned_yaw[-1][:3])
        elif inp.mode is Mode.AUTO and isinstance(inp.auto, Follow):
            self.pos_sp = inp.auto.target_pos_ned + inp.auto.offset_ned
            vel_ff = inp.auto.target_vel_ned
        elif inp.mode is Mode.AUTO and isinstance(inp.auto, Land):
            vel_ff = np.array([0.0, 0.0, p.land_speed])
            self.pos_sp = np.array([self.pos_sp[0], self.pos_sp[1], s.pos_ned[2]])
        kp = np.array([p.xy_p, p.xy_p, p.z_p])
        vel_sp = (self.pos_sp - s.pos_ned) * kp + vel_ff
        err = vel_sp - s.vel_ned
        kv = np.array([p.xy_vel_p_acc, p.xy_vel_p_acc, p.z_vel_p_acc])
        ki = np.array([p.xy_vel_i_acc, p.xy_vel_i_acc, p.z_vel_i_acc])
        kd = np.array([p.xy_vel_d_acc, p.xy_vel_d_acc, p.z_vel_d_acc])
        dvel = np.zeros(3) if self.prev_vel is None else (s.vel_ned - self.prev_vel) / dt
        self.prev_vel = np.array(s.vel_ned)
        term_p, term_d = kv * err, -kd * dvel
        self.integ = np.clip(self.integ + ki * err * dt, -3, 3)
        acc = np.clip(term_p + self.integ + term_d, -p.acc_hor_max, p.acc_hor_max)
        thrust_ned = (acc - np.array([0, 0, G])) * p.hover_thrust / G
        thrust = float(np.linalg.norm(thrust_ned))
        roll, pitch = float(np.arctan2(thrust_ned[1], -thrust_ned[2])), float(np.arctan2(-thrust_ned[0], -thrust_ned[2]))
        yaw = s.yaw_rad
        cr, sr, cp, sp_, cy, sy = (math.cos(roll / 2), math.sin(roll / 2), math.cos(pitch / 2), math.sin(pitch / 2),
                                   math.cos(yaw / 2), math.sin(yaw / 2))
        q = np.array([cr * cp * cy + sr * sp_ * sy, sr * cp * cy - cr * sp_ * sy,
                      cr * sp_ * cy + sr * cp * sy, cr * cp * sy - sr * sp_ * cy])
        return ControlOutput(
            q_ned_frd=q, roll_rad=roll, pitch_rad=pitch, yaw_rad=yaw, thrust=min(thrust, p.thr_max),
            thrust_ned=thrust_ned, acc_sp_ned=acc, vel_sp_ned=vel_sp, pos_sp_ned=np.array(self.pos_sp),
            term_p=term_p, term_i=self.integ.copy(), term_d=term_d,
            saturated_xy=bool(abs(acc[0]) >= p.acc_hor_max), saturated_z=False, hover_thrust=p.hover_thrust,
            input_valid=True, failsafe_setpoint=False, landed=not s.armed,
            takeoff_state="flight" if s.armed else "disarmed", auto_done=False,
        )


def script(i: int, t: float) -> ControlInput:
    """The scripted pilot: which ControlInput the service would give at tick i."""
    if i < 40:
        return ControlInput(Mode.AUTO, auto=TAKEOFF)
    if i < 80:
        return ControlInput(Mode.POSCTL, sticks=Sticks(0.2 * math.sin(t), 0.3, 0.0, 0.55))
    if i < 120:
        return ControlInput(Mode.OFFBOARD, offboard=OffboardSetpoint(
            pos_ned=np.array([2.0, 1.0, math.nan]), vel_ned=np.array([math.nan, math.nan, -0.2]),
            yaw_rad=0.3))
    if i < 160:
        return ControlInput(Mode.AUTO, auto=WAYPOINTS)
    if i < 200:
        return ControlInput(Mode.AUTO, auto=Follow(np.array([0.5 * (t - 1000.0), 0.0, -3.0]), np.array([1.0, 0.0, 0.0]),
                                                   np.array([-2.0, 0.0, 0.0])))
    return ControlInput(Mode.AUTO, auto=LAND)


TAKEOFF = Takeoff(3.0)
LAND = Land()
WAYPOINTS = Waypoints(((1.0, 1.0, -3.0, math.nan), (4.0, -1.0, -4.0, 0.5), (0.0, 0.0, -3.0, math.nan)), 2.0, 0.5)


# ticks at which fly() makes things happen
AT = {"estimator_reset": 100, "gains": 130, "failsafe": 150, "controller_reset": 170}


def script_real(i: int, t: float) -> ControlInput:
    """The pilot for the real law: its takeoff needs spool-up + ramp (~7 s at 50 Hz)."""
    if i < 450:
        return ControlInput(Mode.AUTO, auto=TAKEOFF)
    return script(40 + (i - 450) // 2, t)  # then every phase of script(), twice as long


AT_REAL = {"estimator_reset": 560, "gains": 620, "failsafe": 700, "controller_reset": 790}


def body_z(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    return np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])


def fly(recorder: FlightRecorder, factory: Callable[[ControlParams], Any], params: ControlParams,
        n: int = 240, dt: float = 0.02, changed: ControlParams | None = None,
        vehicle: str = "acc", script_fn: Callable[[int, float], ControlInput] | None = None,
        at: dict[str, int] | None = None, engage_at: int = 0, give_controller: bool = False,
        poke: Callable[[Any], None] | None = None, log_poke: bool = True) -> list[ControlOutput]:
    """Fly n ticks closed loop while recording; returns the outputs flown.

    vehicle "acc": a point mass doing the acceleration setpoint (for ToyController);
    "attitude": a point mass under the commanded attitude and collective thrust (hover
    thrust = params.hover_thrust), gravity, drag and a ground at z = 0 (for the real law).
    Recording starts at tick engage_at (the controller has been flying before: pass it to
    start_flight with give_controller); at["poke"] the service-like ``poke(ctrl)`` changes
    the controller behind the law's back, reported with controller_state if log_poke.
    """
    script_fn = script_fn or script
    at = {**AT, **(at or {})}
    ctrl = factory(params)
    pos, vel = np.zeros(3), np.zeros(3)
    q = np.array([1.0, 0.0, 0.0, 0.0])
    xy_reset = 0
    outs = []
    t0 = 1000.0
    for i in range(n):
        t = t0 + i * dt
        if i == engage_at:
            # before this the recorder has no file open and ignores every call
            recorder.start_flight(getattr(ctrl, "params", params), {"profile": "test", "vehicle": "pointmass"},
                                  ctrl if give_controller else None)
        if poke is not None and i == at.get("poke"):
            poke(ctrl)
            if log_poke:
                recorder.controller_state(t, ctrl)
        if i == at["estimator_reset"]:  # estimator reset: the estimate jumps, the counter changes
            pos = pos + np.array([0.5, -0.3, 0.0])
            xy_reset += 1
        if i == at["gains"] and changed is not None:
            ctrl.set_params(changed)
            recorder.params_changed(t, changed)
        if i == at["controller_reset"]:
            ctrl.reset()
            recorder.controller_reset(t)
        w, x, y, z = q
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        state = VehicleState(t_s=t - 0.004, pos_ned=pos.copy(), vel_ned=vel.copy(), q_ned_frd=q.copy(),
                             yaw_rad=yaw, armed=i >= 5, xy_reset_counter=xy_reset,
                             acc_ned=np.array([0.0, 0.0, math.nan]))
        inp = script_fn(i, t)
        jitter = 0.001 * (i % 3)
        out = ctrl.update(state, inp, dt + jitter)
        outs.append(out)
        recorder.record_tick(t, state, inp, dt + jitter, out,
                             TickTiming(jitter_s=jitter, state_age_s=0.004, compute_s=0.0003,
                                        pos_arrival_s=t - 0.003, att_arrival_s=t - 0.001),
                             vehicle_mode="OFFBOARD" if i < at["failsafe"] else "HOLD")
        if i == at["failsafe"]:
            recorder.event("failsafe", t, reason="position_stale", age_s=0.41)
            recorder.event("supervisor", t, state="hold", prev="engaged", reason="position_stale")
        if vehicle == "acc":
            acc = out.acc_sp_ned - 0.3 * vel if i >= 5 else np.zeros(3)
        else:
            q = np.array(out.q_ned_frd, dtype=float)
            thrust = out.thrust if i >= 5 else 0.0
            acc = -body_z(q) * thrust / params.hover_thrust * G + np.array([0.0, 0.0, G]) - 0.3 * vel
        vel = vel + acc * dt
        pos = pos + vel * dt
        if pos[2] > 0.0:  # the ground
            pos[2] = 0.0
            vel = np.where(np.arange(3) == 2, min(vel[2], 0.0), vel * 0.5)
    recorder.end_flight()
    assert recorder.wait_idle(10.0)
    return outs
