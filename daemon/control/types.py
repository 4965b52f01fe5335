"""Inputs and outputs of the control law (API.md section 1).

Frames and units: NED (north, east, down) in metres, m/s, m/s^2; attitude as the quaternion
rotating FRD body vectors into NED, (w, x, y, z); angles in radians; thrust normalised 0..1.
NaN in a setpoint means "this axis is not controlled by this setpoint" (PX4's convention).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field, fields

import numpy as np

def _nan3() -> np.ndarray:
    return np.full(3, np.nan)


class Mode(enum.Enum):
    """Flight modes the law knows. Which loops run in each is decided in ``modes.py``."""

    MANUAL = "manual"  # sticks -> attitude, throttle -> thrust
    ALTCTL = "altctl"  # sticks -> attitude, throttle -> climb rate, altitude hold when centred
    POSCTL = "posctl"  # sticks -> velocity, position/altitude hold when centred
    OFFBOARD = "offboard"  # external position / velocity / acceleration / yaw setpoints
    AUTO = "auto"  # takeoff, land, waypoints, follow-target


@dataclass(frozen=True)
class VehicleState:
    """The estimate the law flies on. NaN per axis = that axis of the estimate is invalid."""

    t_s: float  # vehicle timestamp of the estimate, s
    pos_ned: np.ndarray  # (3,) m
    vel_ned: np.ndarray  # (3,) m/s
    q_ned_frd: np.ndarray  # (4,) w x y z
    yaw_rad: float
    armed: bool
    xy_reset_counter: int = 0  # estimator reset counters: a change shifts setpoints by the jump
    z_reset_counter: int = 0
    # Optional (added to API.md's fields): measured acceleration, NED, gravity removed (0 in
    # hover), m/s^2. Feeds the hover-thrust estimator; NaN -> the law differentiates velocity.
    acc_ned: np.ndarray = field(default_factory=_nan3)


@dataclass(frozen=True)
class Sticks:
    """RC sticks: roll/pitch/yaw in [-1, 1], throttle in [0, 1] (0.5 = centre = hold altitude)."""

    roll: float
    pitch: float
    yaw: float
    throttle: float


@dataclass(frozen=True)
class OffboardSetpoint:
    """External setpoint; any element may be NaN = not controlled. yaw NaN = hold heading."""

    pos_ned: np.ndarray = field(default_factory=_nan3)
    vel_ned: np.ndarray = field(default_factory=_nan3)
    acc_ned: np.ndarray = field(default_factory=_nan3)
    yaw_rad: float = math.nan
    yaw_rate_rad_s: float = math.nan
    idle: bool = False  # True -> zero attitude, idle thrust (PX4's offboard IDLE setpoint)


@dataclass(frozen=True)
class Takeoff:
    """Climb to alt_m above the position where the takeoff began, then hold."""

    alt_m: float


@dataclass(frozen=True)
class Land:
    """Descend at MPC_LAND_SPEED where we are, until landed."""


@dataclass(frozen=True)
class Waypoints:
    """Fly the points in order at cruise speed; yaw NaN = keep heading. One point = a goto."""

    points_ned_yaw: tuple[tuple[float, float, float, float], ...]
    cruise_speed_m_s: float
    acceptance_radius_m: float


@dataclass(frozen=True)
class Follow:
    """Follow a moving target: position target + offset, feed-forward of the target velocity
    and, when known, of its acceleration (NaN: none)."""

    target_pos_ned: np.ndarray
    target_vel_ned: np.ndarray
    offset_ned: np.ndarray = field(default_factory=lambda: np.zeros(3))
    target_acc_ned: np.ndarray = field(default_factory=_nan3)


AutoTask = Takeoff | Land | Waypoints | Follow


@dataclass(frozen=True)
class ControlInput:
    mode: Mode
    sticks: Sticks | None = None
    offboard: OffboardSetpoint | None = None
    auto: Takeoff | Land | Waypoints | Follow | None = None


@dataclass(frozen=True)
class ControlOutput:
    """Everything the vehicle needs (attitude + thrust) and everything a log needs."""

    q_ned_frd: np.ndarray  # (4,) attitude setpoint, w x y z
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    thrust: float  # collective, 0..1
    thrust_ned: np.ndarray  # (3,) normalised thrust vector (up is negative z)
    acc_sp_ned: np.ndarray  # (3,) acceleration setpoint flown, m/s^2
    vel_sp_ned: np.ndarray  # (3,) velocity setpoint, m/s
    pos_sp_ned: np.ndarray  # (3,) position setpoint, m (NaN where position is not controlled)
    term_p: np.ndarray  # (3,) P term of the velocity PID, m/s^2
    term_i: np.ndarray  # (3,) I term, m/s^2
    term_d: np.ndarray  # (3,) D term, m/s^2
    saturated_xy: bool
    saturated_z: bool
    hover_thrust: float  # hover thrust estimate flown
    input_valid: bool
    failsafe_setpoint: bool  # the law substituted its failsafe setpoint
    landed: bool  # its own land detector
    takeoff_state: str  # disarmed | spoolup | ready_for_takeoff | rampup | flight
    auto_done: bool  # takeoff altitude reached / last waypoint reached / landed
    yaw_rate_sp_rad_s: float = math.nan  # yaw rate feed-forward (NaN = none)


_OUTPUT_FIELDS = tuple(f.name for f in fields(ControlOutput))


def make_output(*values: object) -> ControlOutput:
    """Build a ControlOutput from its field values in declaration order, without the frozen
    dataclass ``__init__`` (21 ``object.__setattr__`` calls cost more than the control law's
    arithmetic at 250 Hz). The result is an ordinary, equal-comparing, frozen ControlOutput."""
    if len(values) != len(_OUTPUT_FIELDS):
        raise TypeError(f"make_output: {len(values)} values for {len(_OUTPUT_FIELDS)} fields")
    out = object.__new__(ControlOutput)
    out.__dict__.update(zip(_OUTPUT_FIELDS, values))
    return out


_STATE_FIELDS = tuple(f.name for f in fields(VehicleState))
_NAN3_RO = np.full(3, np.nan)
_NAN3_RO.flags.writeable = False  # shared by every state made without an acceleration


def make_vehicle_state(t_s: float, pos_ned: np.ndarray, vel_ned: np.ndarray, q_ned_frd: np.ndarray, yaw_rad: float, armed: bool,
                       xy_reset_counter: int = 0, z_reset_counter: int = 0, acc_ned: np.ndarray | None = None) -> VehicleState:
    """``VehicleState(...)`` without the frozen dataclass ``__init__`` (once per tick, like
    ``make_output``); no acceleration given: a shared read-only NaN vector. An ordinary,
    equal-comparing VehicleState."""
    st = object.__new__(VehicleState)
    st.__dict__.update(zip(_STATE_FIELDS, (t_s, pos_ned, vel_ned, q_ned_frd, yaw_rad, armed, xy_reset_counter, z_reset_counter,
                                           _NAN3_RO if acc_ned is None else acc_ned)))
    return st
