"""AUTO tasks (the seed's ``control_auto``): takeoff, land, waypoints, follow-target.

Each task turns into a setpoint for the position law (NaN = axis not controlled) plus the
velocity limits to fly it with. A task is "new" when it differs in value from the previous
tick's task (or AUTO was just entered); its origin is the position where it began. Positions
remembered by a task are shifted by estimator resets (``AutoState.shift``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

from .control_math import Vec3
from .params import ControlParams
from .smoothing import ShapeLimits, ShapeState, shape_step, shift_shape_state
from .types import Follow, Land, Takeoff, Waypoints

NAN = math.nan
NAN3: Vec3 = (NAN, NAN, NAN)


class Setpoint(NamedTuple):
    """What the mode logic hands to the law (NED; NaN = not controlled). Immutable; a
    NamedTuple rather than a frozen dataclass because it is built several times per tick."""

    pos: Vec3 = NAN3
    vel: Vec3 = NAN3
    acc: Vec3 = NAN3
    yaw: float = NAN  # NaN = hold heading
    yaw_rate: float = NAN
    lim_xy: float = NAN  # velocity limits; NaN = the profile's
    lim_up: float = NAN
    lim_dn: float = NAN
    jerk: Vec3 = NAN3  # of a shaped reference (m/s^3; NaN: not shaped), for the attitude-lag lead


class AutoState(NamedTuple):
    key: object = None  # identity of the running task (by value)
    origin: Vec3 = NAN3
    index: int = 0
    done: bool = False
    shift: Vec3 = (0.0, 0.0, 0.0)  # sum of estimator reset jumps since the task began
    shape: ShapeState = ShapeState()  # the jerk-limited reference (OFB_SHAPE_AUTO)


def task_key(task: object) -> object:
    """Value identity of a task; Follow is stateless (a new target every tick is the same task)."""
    if isinstance(task, Takeoff):
        return ("takeoff", float(task.alt_m))
    if isinstance(task, Land):
        return ("land",)
    if isinstance(task, Waypoints):
        return ("wp", tuple(tuple(float(v) for v in pt) for pt in task.points_ned_yaw), float(task.cruise_speed_m_s), float(task.acceptance_radius_m))
    if isinstance(task, Follow):
        return ("follow",)
    return ("loiter",)


def _vec3(a: object) -> Vec3:
    try:
        v = [float(x) for x in a]  # type: ignore[union-attr]
    except (TypeError, ValueError):
        return NAN3
    return (v[0], v[1], v[2]) if len(v) == 3 else NAN3


def shape_limits(p: ControlParams, lim_xy: float = NAN) -> ShapeLimits:
    """The reference generator's limits: PX4's auto-mode acceleration and jerk (MPC_ACC_HOR,
    MPC_ACC_UP_MAX / MPC_ACC_DOWN_MAX, MPC_JERK_AUTO), speed limited by the task's (goto: cruise)."""
    vxy = lim_xy if math.isfinite(lim_xy) and lim_xy > 0 else p.xy_vel_max
    return ShapeLimits(min(vxy, p.xy_vel_max), p.z_vel_max_up, p.z_vel_max_dn, p.acc_hor, p.acc_up_max,
                       p.acc_down_max, p.jerk_auto)


def shaped(sp: Setpoint, s: AutoState, pos: Vec3, vel: Vec3, p: ControlParams, dt: float) -> tuple[Setpoint, AutoState]:
    """OFB_SHAPE_AUTO: fly the task's position target through the jerk-limited reference generator
    (daemon/control/smoothing.py), as PX4's auto modes do: a target that jumps is approached with
    limited speed, acceleration and jerk, a target that moves consistently passes unchanged. The
    reference starts where the vehicle is, at its velocity."""
    if p.shape_auto < 0.5 or not (dt > 0.0) or not all(math.isfinite(v) for v in sp.pos):
        return sp, s._replace(shape=ShapeState())
    st = s.shape
    if not all(math.isfinite(v) for v in st.pos) and all(math.isfinite(v) for v in pos):
        v0 = tuple(v if math.isfinite(v) else 0.0 for v in vel)
        st = ShapeState(pos, (v0[0], v0[1], v0[2]), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    out, st = shape_step(st, sp.pos, sp.vel, sp.acc, shape_limits(p, sp.lim_xy), dt)
    return sp._replace(pos=out.pos, vel=out.vel, acc=out.acc, jerk=out.jerk), s._replace(shape=st)


def auto_setpoint(
    task: object, s: AutoState, pos: Vec3, landed: bool, p: ControlParams, vel: Vec3 = NAN3, dt: float = 0.0
) -> tuple[Setpoint, AutoState]:
    """The setpoint of the running task and the updated task state (goto/waypoints and follow
    shaped by ``shaped`` when OFB_SHAPE_AUTO is on; ``vel``/``dt`` are for that)."""
    key = task_key(task)
    if key != s.key:
        s = AutoState(key=key, origin=pos, index=0, done=False)
    o = s.origin
    if isinstance(task, Takeoff):
        target_z = o[2] - float(task.alt_m)
        done = s.done or (math.isfinite(pos[2]) and abs(pos[2] - target_z) < p.acceptance_radius_m)
        sp = Setpoint(pos=(o[0], o[1], target_z), lim_up=min(p.tko_speed, p.z_vel_max_up))
        return sp, s._replace(done=done)
    if isinstance(task, Land):
        # descend where the task began at MPC_LAND_SPEED; done when our land detector says so
        sp = Setpoint(pos=(o[0], o[1], NAN), vel=(NAN, NAN, p.land_speed), lim_dn=p.land_speed)
        return sp, s._replace(done=s.done or landed)
    if isinstance(task, Waypoints):
        pts = task.points_ned_yaw
        if not pts:
            return Setpoint(pos=o), s._replace(done=True)
        i = min(s.index, len(pts) - 1)
        radius = float(task.acceptance_radius_m) if math.isfinite(task.acceptance_radius_m) and task.acceptance_radius_m > 0 else p.acceptance_radius_m
        done = s.done
        d = s.shift
        while True:
            t = pts[i]
            dist = math.dist(pos, (t[0] + d[0], t[1] + d[1], t[2] + d[2])) if all(map(math.isfinite, pos)) else math.inf
            if dist < radius:
                if i == len(pts) - 1:
                    done = True
                    break
                i += 1
                continue
            break
        t = pts[i]
        cruise = float(task.cruise_speed_m_s)
        lim_xy = cruise if math.isfinite(cruise) and cruise > 0 else p.xy_cruise
        sp = Setpoint(pos=(t[0] + d[0], t[1] + d[1], t[2] + d[2]), yaw=float(t[3]), lim_xy=lim_xy)
        sp, s = shaped(sp, s, pos, vel, p, dt)
        return sp, s._replace(index=i, done=done)
    if isinstance(task, Follow):
        tp, tv, off = _vec3(task.target_pos_ned), _vec3(task.target_vel_ned), _vec3(task.offset_ned)
        ta = _vec3(task.target_acc_ned)
        # position following (target + offset) with the target's velocity (and acceleration) fed forward
        sp = Setpoint(pos=(tp[0] + off[0], tp[1] + off[1], tp[2] + off[2]), vel=tv, acc=ta)
        return shaped(sp, s, pos, vel, p, dt)
    # no task: loiter where AUTO began
    return Setpoint(pos=o), s


def shift_auto_state(s: AutoState, delta: Vec3) -> AutoState:
    """Estimator reset: move the remembered origin with the frame."""
    o, d = s.origin, s.shift
    return s._replace(
        origin=(o[0] + delta[0], o[1] + delta[1], o[2] + delta[2]),
        shift=(d[0] + delta[0], d[1] + delta[1], d[2] + delta[2]),
        shape=shift_shape_state(s.shape, delta),
    )
