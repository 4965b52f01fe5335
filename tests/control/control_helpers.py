"""Shared helpers of the control-law tests."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from daemon.control.controller import PositionController
from daemon.control.params import ControlParams
from daemon.control.types import ControlInput, Mode, OffboardSetpoint, Sticks, VehicleState

NAN = math.nan
CENTRE = Sticks(0.0, 0.0, 0.0, 0.5)
# No spool-up wait and no ramp: tests that are not about takeoff start flying at once; the
# hover-thrust estimator off so a test of one step sees only that step.
FAST = replace(ControlParams(), spoolup_time_s=0.0, tko_ramp_t_s=0.0, use_hte=0.0)  # HTE: own tests


def quat_yaw(yaw: float) -> np.ndarray:
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def state(pos=(0.0, 0.0, -10.0), vel=(0.0, 0.0, 0.0), yaw=0.0, armed=True, t=0.0, xy_reset=0, z_reset=0, acc=(NAN, NAN, NAN)) -> VehicleState:
    return VehicleState(
        t_s=t, pos_ned=np.array(pos, float), vel_ned=np.array(vel, float), q_ned_frd=quat_yaw(yaw),
        yaw_rad=yaw, armed=armed, xy_reset_counter=xy_reset, z_reset_counter=z_reset, acc_ned=np.array(acc, float),
    )


def ofb(pos=(NAN, NAN, NAN), vel=(NAN, NAN, NAN), acc=(NAN, NAN, NAN), yaw=NAN, yaw_rate=NAN, idle=False) -> ControlInput:
    return ControlInput(
        Mode.OFFBOARD,
        offboard=OffboardSetpoint(np.array(pos, float), np.array(vel, float), np.array(acc, float), yaw, yaw_rate, idle),
    )


def sticks(mode: Mode, roll=0.0, pitch=0.0, yaw=0.0, throttle=0.5) -> ControlInput:
    return ControlInput(mode, sticks=Sticks(roll, pitch, yaw, throttle))


def airborne(params: ControlParams = FAST, st: VehicleState | None = None, ticks: int = 5) -> PositionController:
    """A controller that is armed and in the 'flight' takeoff state, hovering at ``st``."""
    c = PositionController(params)
    st = st or state()
    pos = st.pos_ned.tolist()
    c.update(st, ofb(pos=(pos[0], pos[1], pos[2] - 1.0)), 0.01)  # a climb request takes off
    hold = ofb(pos=tuple(pos))
    for _ in range(ticks):
        out = c.update(st, hold, 0.01)
    assert out.takeoff_state == "flight", out.takeoff_state
    assert not out.landed
    return c


def tilt_of(q: np.ndarray) -> float:
    w, x, y, z = q
    bz = 1 - 2 * (x * x + y * y)
    return math.acos(max(-1.0, min(1.0, bz)))


def body_z(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    return np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])


def yaw_of(q: np.ndarray) -> float:
    w, x, y, z = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
