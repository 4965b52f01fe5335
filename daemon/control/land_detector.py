"""The law's own land detector.

The seed judged "landed" from the velocity averaged over a long window; PX4 today combines low
thrust, low vertical speed and no horizontal movement over a trigger time (LNDMC_TRIG_TIME).
Both are here: an exponentially averaged velocity (time constant = the trigger time) must be
small, the instantaneous speeds must be small, and the collective thrust must be low, all
continuously for LNDMC_TRIG_TIME. Leaving "landed" is immediate (any condition failing), so a
takeoff is never held back.
"""

from __future__ import annotations

import math
from typing import NamedTuple

# Low thrust: below 30 % of the way from MPC_THR_MIN to the hover thrust (PX4 MC land detector).
LOW_THRUST_FRACTION = 0.3


class LandDetectorState(NamedTuple):
    landed: bool = True
    vel_avg: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the seed's averaged velocity
    maybe_landed_s: float = 0.0


def land_detector_step(
    s: LandDetectorState,
    armed: bool,
    thrust: float,
    hover_thrust: float,
    thr_min: float,
    vel: tuple[float, float, float],
    dt: float,
    z_vel_max: float,
    xy_vel_max: float,
    trig_time_s: float,
) -> LandDetectorState:
    if not armed:
        return LandDetectorState()
    vx = vel[0] if math.isfinite(vel[0]) else 0.0
    vy = vel[1] if math.isfinite(vel[1]) else 0.0
    vz = vel[2] if math.isfinite(vel[2]) else 0.0
    a = dt / (trig_time_s + dt)
    ax, ay, az = s.vel_avg
    avg = (ax + a * (vx - ax), ay + a * (vy - ay), az + a * (vz - az))
    low_thrust = thrust <= thr_min + LOW_THRUST_FRACTION * max(hover_thrust - thr_min, 0.0)
    slow = (
        abs(vz) < z_vel_max
        and math.hypot(vx, vy) < xy_vel_max
        and abs(avg[2]) < z_vel_max
        and math.hypot(avg[0], avg[1]) < xy_vel_max
    )
    if low_thrust and slow:
        t = s.maybe_landed_s + dt
        return LandDetectorState(landed=s.landed or t >= trig_time_s, vel_avg=avg, maybe_landed_s=t)
    return LandDetectorState(landed=False, vel_avg=avg, maybe_landed_s=0.0)


# PX4's MC land detector: ground contact is "commanded down at >= 90 % of MPC_LAND_SPEED, yet
# no vertical and no horizontal movement", held for its ground-contact trigger time (350 ms
# times the MC detector's hysteresis factor 3, as daemon/sim/onboard.py's LandDetector); then
# PX4's position controller commands idle thrust (integrators reset) so that its maybe-landed
# and landed stages can follow, and its commander disarms COM_DISARM_LAND after landed.
GROUND_CONTACT_DESCEND_FRACTION = 0.9
GROUND_CONTACT_TRIGGER_S = 0.35 * 3


class GroundContactState(NamedTuple):
    contact: bool = False  # latched: once on the ground the landing only ends
    since_s: float = 0.0  # how long the conditions have held


def ground_contact_step(
    s: GroundContactState,
    vel_sp_down: float,
    vel: tuple[float, float, float],
    dt: float,
    land_speed: float,
    z_vel_max: float,
    xy_vel_max: float,
    trigger_s: float = GROUND_CONTACT_TRIGGER_S,
) -> GroundContactState:
    if s.contact:
        return s
    vx, vy, vz = vel
    descending = math.isfinite(vel_sp_down) and vel_sp_down >= GROUND_CONTACT_DESCEND_FRACTION * max(land_speed, 0.1)
    still = all(map(math.isfinite, vel)) and abs(vz) < z_vel_max and math.hypot(vx, vy) < xy_vel_max
    if not (descending and still):
        return GroundContactState()
    t = s.since_s + dt
    return GroundContactState(t >= trigger_s, t)
