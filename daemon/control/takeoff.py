"""Takeoff handling (PX4 Takeoff.cpp): disarmed -> spool-up -> ready -> ramp-up -> flight.

Before the ramp-up the vehicle sits at idle thrust with its integrators held at zero (the
seed's PX4 issue 4498: integrating while armed on the ground). The ramp-up raises the upward
velocity limit from a value that makes the velocity loop ask for ~0 thrust (-g / Kp_z) to the
wanted climb rate over MPC_TKO_RAMP_T, so thrust grows smoothly from idle.
"""

from __future__ import annotations

from typing import NamedTuple

from .control_math import G

DISARMED, SPOOLUP, READY, RAMPUP, FLIGHT = "disarmed", "spoolup", "ready_for_takeoff", "rampup", "flight"
ORDER = {DISARMED: 0, SPOOLUP: 1, READY: 2, RAMPUP: 3, FLIGHT: 4}


class TakeoffStatus(NamedTuple):
    state: str = DISARMED
    armed_for_s: float = 0.0
    ramp_progress: float = 0.0


def before(s: TakeoffStatus, state: str) -> bool:
    return ORDER[s.state] < ORDER[state]


def ramp_initial_vz(z_vel_p_acc: float) -> float:
    """Upward velocity limit at the start of the ramp (negative = a downward demand)."""
    return -G / max(z_vel_p_acc, 0.01)


def takeoff_step(
    s: TakeoffStatus,
    armed: bool,
    landed: bool,
    want_takeoff: bool,
    skip: bool,
    dt: float,
    spoolup_time_s: float,
    ramp_time_s: float,
) -> TakeoffStatus:
    """One tick of the state machine (PX4 updateTakeoffState + the ramp progress of updateRamp)."""
    if not armed:
        return TakeoffStatus()
    armed_for = s.armed_for_s + dt
    st, prog = s.state, s.ramp_progress
    if st == DISARMED:
        st = SPOOLUP
    if st == SPOOLUP and armed_for >= spoolup_time_s:
        st = READY
    if st == READY and want_takeoff:
        st, prog = RAMPUP, 0.0
    if st == RAMPUP:
        prog = prog + dt / ramp_time_s if ramp_time_s > dt else 1.0
        if prog >= 1.0:
            st, prog = FLIGHT, 1.0
    elif st == FLIGHT and landed:
        st = READY
    if skip:  # modes without altitude control (MANUAL) fly the throttle directly
        st = FLIGHT
    return TakeoffStatus(st, armed_for, min(prog, 1.0))


def upward_velocity_limit(s: TakeoffStatus, desired_up: float, z_vel_p_acc: float) -> float:
    """PX4 updateRamp: the up limit before/through the ramp; ``desired_up`` once flying."""
    init = ramp_initial_vz(z_vel_p_acc)
    if before(s, RAMPUP):
        return init
    if s.state == RAMPUP and s.ramp_progress < 1.0:
        return init + s.ramp_progress * (desired_up - init)
    return desired_up
