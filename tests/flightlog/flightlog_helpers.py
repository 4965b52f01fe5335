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
        return ControlInput(Mode.AUTO, auto=Follow(np.array([t, 0.0, -3.0]), np.array([1.0, 0.0, 0.0]),
                                                   np.array([-2.0, 0.0, 0.0])))
    return ControlInput(Mode.AUTO, auto=LAND)


TAKEOFF = Takeoff(3.0)
LAND = Land()
WAYPOINTS = Waypoints(((1.0, 1.0, -3.0, math.nan), (4.0, -1.0, -4.0, 0.5), (0.0, 0.0, -3.0, math.nan)), 2.0, 0.5)


def fly(recorder: FlightRecorder, factory: Callable[[ControlParams], Any], params: ControlParams,
        n: int = 240, dt: float = 0.02, changed: ControlParams | None = None) -> list[ControlOutput]:
    """Fly n ticks closed loop (point mass) while recording; returns the outputs flown."""
    ctrl = factory(params)
    recorder.start_flight(params, {"profile": "test", "vehicle": "pointmass"})
    pos, vel = np.zeros(3), np.zeros(3)
    xy_reset = 0
    outs = []
    t0 = 1000.0
    for i in range(n):
        t = t0 + i * dt
        if i == 100:  # estimator reset: the estimate jumps, the counter changes
            pos = pos + np.array([0.5, -0.3, 0.0])
            xy_reset += 1
        if i == 130 and changed is not None:
            ctrl.set_params(changed)
            recorder.params_changed(t, changed)
        if i == 170:
            ctrl.reset()
            recorder.controller_reset(t)
        state = VehicleState(t_s=t - 0.004, pos_ned=pos.copy(), vel_ned=vel.copy(),
                             q_ned_frd=np.array([1.0, 0.0, 0.0, 0.0]), yaw_rad=0.0, armed=i >= 5,
                             xy_reset_counter=xy_reset, acc_ned=np.array([0.0, 0.0, math.nan]))
        inp = script(i, t)
        jitter = 0.001 * (i % 3)
        out = ctrl.update(state, inp, dt + jitter)
        outs.append(out)
        recorder.record_tick(t, state, inp, dt + jitter, out,
                             TickTiming(jitter_s=jitter, state_age_s=0.004, compute_s=0.0003,
                                        pos_arrival_s=t - 0.003, att_arrival_s=t - 0.001),
                             vehicle_mode="OFFBOARD" if i < 150 else "HOLD")
        if i == 150:
            recorder.event("failsafe", t, reason="position_stale", age_s=0.41)
            recorder.event("supervisor", t, state="hold", prev="engaged", reason="position_stale")
        # point mass: the acceleration setpoint is what the vehicle does (with some drag)
        acc = out.acc_sp_ned - 0.3 * vel if i >= 5 else np.zeros(3)
        vel = vel + acc * dt
        pos = pos + vel * dt
    recorder.end_flight()
    assert recorder.wait_idle(10.0)
    return outs
