"""The law against an in-process rigid-body quadrotor (control_quadsim.Quad): no MAVLink.

Judged by the model's ground truth with margins: a 5 m step converges within the limits, a
constant wind is held with zero steady-state error (the integrator), the hover-thrust estimate
follows a payload change to within 5 %, and the AUTO tasks and POSCTL sticks fly as meant.
"""

import math
from dataclasses import replace

import numpy as np
import pytest

from daemon.control.controller import PositionController
from daemon.control.params import ControlParams
from daemon.control.types import ControlInput, Follow, Land, Mode, OffboardSetpoint, Sticks, Takeoff, Waypoints

from control_quadsim import Quad, fly

NAN = math.nan


def hover_at(pos, params=None, quad=None, seconds=6.0):
    """Take off from the ground under the point and settle there (OFFBOARD position)."""
    p = params or ControlParams()
    quad = quad or Quad(pos=np.array([pos[0], pos[1], 0.0]))
    c = PositionController(p)
    fly(c, quad, ControlInput(Mode.OFFBOARD, offboard=OffboardSetpoint(pos_ned=np.array(pos, float))), seconds + p.spoolup_time_s + p.tko_ramp_t_s)
    assert np.linalg.norm(quad.pos - pos) < 0.3, quad.pos
    quad.max_tilt_seen = quad.max_speed_seen = 0.0
    return c, quad


def goto(pos):
    return ControlInput(Mode.OFFBOARD, offboard=OffboardSetpoint(pos_ned=np.array(pos, float)))


def test_converges_from_5m_step_within_limits():
    p = ControlParams()
    c, q = hover_at((0.0, 0.0, -10.0))
    target = np.array([5.0, 0.0, -10.0])
    errs, xs = [], []

    def record(qd, o):
        errs.append(np.linalg.norm(qd.pos - target))
        xs.append(qd.pos[0])

    outs = fly(c, q, goto(target), 12.0, on_step=record)
    assert errs[-1] < 0.05  # converged
    assert max(xs) < 5.0 + 0.5  # overshoot under 10 % (measured: 0.38 m with PX4 default gains)
    assert q.max_tilt_seen <= p.tilt_max_air_rad + 0.01
    assert q.max_speed_seen <= p.xy_vel_max
    hor_acc = max(np.linalg.norm(o.acc_sp_ned[:2]) for o in outs)
    assert hor_acc < 9.80665 * math.tan(p.tilt_max_air_rad) + 1e-6
    assert all(p.thr_min - 1e-9 <= o.thrust <= p.thr_max + 1e-9 for o in outs)
    assert max(errs[int(len(errs) * 0.6):]) < 0.1  # settled, stays settled


def test_converges_from_5m_vertical_step_within_speed_limits():
    p = ControlParams()
    c, q = hover_at((0.0, 0.0, -10.0))
    vz = []
    fly(c, q, goto((0.0, 0.0, -15.0)), 10.0, on_step=lambda qd, o: vz.append(qd.vel[2]))
    assert abs(q.pos[2] + 15.0) < 0.05
    assert min(vz) >= -p.z_vel_max_up - 0.1
    fly(c, q, goto((0.0, 0.0, -10.0)), 10.0, on_step=lambda qd, o: vz.append(qd.vel[2]))
    assert abs(q.pos[2] + 10.0) < 0.05
    assert max(vz) <= p.z_vel_max_dn + 0.1


@pytest.mark.parametrize("ki_on", [True, False])
def test_constant_wind_zero_steady_state_error(ki_on):
    p = replace(ControlParams(), use_hte=0.0) if ki_on else replace(ControlParams(), xy_vel_i_acc=0.0, use_hte=0.0)
    c, q = hover_at((0.0, 0.0, -10.0), params=p)
    q.wind = np.array([0.0, 4.0, 0.0])  # 4 m/s from the west, drag 0.3/s: 1.2 m/s^2 push east
    fly(c, q, goto((0.0, 0.0, -10.0)), 40.0)
    err = np.linalg.norm(q.pos - [0.0, 0.0, -10.0])
    if ki_on:
        assert err < 0.02
    else:
        assert err > 0.2  # the proportional loops alone leave an offset: it is the integrator


def test_hover_thrust_estimate_follows_payload_change():
    c, q = hover_at((0.0, 0.0, -10.0), seconds=15.0)
    out = c.update(q.state(), goto((0.0, 0.0, -10.0)), 0.01)
    assert out.hover_thrust == pytest.approx(q.hover_thrust, rel=0.05)
    q.payload(1.2)
    outs = fly(c, q, goto((0.0, 0.0, -10.0)), 40.0)
    assert outs[-1].hover_thrust == pytest.approx(q.hover_thrust, rel=0.05)
    assert abs(q.pos[2] + 10.0) < 0.05  # and still holds altitude


def test_auto_takeoff_waypoints_land():
    p = ControlParams()
    q = Quad()
    c = PositionController(p)
    outs = fly(c, q, ControlInput(Mode.AUTO, auto=Takeoff(3.0)), 15.0)
    assert outs[-1].auto_done and abs(q.pos[2] + 3.0) < 0.2
    wps = Waypoints(((4.0, 0.0, -3.0, NAN), (4.0, 4.0, -5.0, math.pi / 2)), cruise_speed_m_s=2.0, acceptance_radius_m=0.3)
    speeds = []
    outs = fly(c, q, ControlInput(Mode.AUTO, auto=wps), 20.0, on_step=lambda qd, o: speeds.append(np.linalg.norm(qd.vel[:2])))
    assert outs[-1].auto_done
    assert np.linalg.norm(q.pos - [4.0, 4.0, -5.0]) < 0.3
    assert max(speeds) < 2.0 + 0.2  # cruise speed
    assert abs(outs[-1].yaw_rad - math.pi / 2) < 0.05
    outs = fly(c, q, ControlInput(Mode.AUTO, auto=Land()), 25.0)
    assert outs[-1].landed and outs[-1].auto_done
    assert q.pos[2] == 0.0 and np.linalg.norm(q.pos[:2] - [4.0, 4.0]) < 0.3
    assert outs[-1].thrust < 0.05  # idle on the ground after landing


def test_follow_target_position_and_velocity():
    c, q = hover_at((0.0, 0.0, -5.0))
    t0 = q.t_s

    def target(quad):
        t = quad.t_s - t0
        return ControlInput(Mode.AUTO, auto=Follow(np.array([2.0 * t, 0.0, -5.0]), np.array([2.0, 0.0, 0.0]), np.array([-3.0, 0.0, 0.0])))

    fly(c, q, target, 20.0)
    t = q.t_s - t0
    assert np.linalg.norm(q.pos - [2.0 * t - 3.0, 0.0, -5.0]) < 0.3
    assert abs(q.vel[0] - 2.0) < 0.1


def _circle_error(drag_ff: float) -> float:
    """RMS tracking error on a 2 m/s, r = 5 m circle with pos + vel + acc feed-forward."""
    p = replace(ControlParams(), drag_lin_xy=drag_ff)
    c, q = hover_at((5.0, 0.0, -5.0), params=p, quad=Quad(drag=1.0, pos=np.array([5.0, 0.0, 0.0])))
    w, r = 2.0 / 5.0, 5.0
    t0 = q.t_s
    errs = []

    def sp(quad):
        t = quad.t_s - t0
        pos = np.array([r * math.cos(w * t), r * math.sin(w * t), -5.0])
        vel = np.array([-r * w * math.sin(w * t), r * w * math.cos(w * t), 0.0])
        acc = np.array([-r * w * w * math.cos(w * t), -r * w * w * math.sin(w * t), 0.0])
        if t > 10.0:
            errs.append(np.linalg.norm(quad.pos - pos))
        return ControlInput(Mode.OFFBOARD, offboard=OffboardSetpoint(pos, vel, acc))

    fly(c, q, sp, 25.0)
    return float(np.sqrt(np.mean(np.square(errs))))


def test_drag_feed_forward_tracks_circle():
    with_ff, without = _circle_error(1.0), _circle_error(0.0)
    assert with_ff < 0.1
    assert without > 3 * with_ff  # the drag the feed-forward ignores shows up as lag


def test_posctl_sticks_fly_then_hold():
    p = ControlParams()
    c, q = hover_at((0.0, 0.0, -5.0))
    fly(c, q, ControlInput(Mode.POSCTL, sticks=Sticks(0.0, 1.0, 0.0, 0.5)), 4.0)
    assert q.vel[0] > 4.0 and q.max_speed_seen <= p.vel_manual + 0.1
    outs = fly(c, q, ControlInput(Mode.POSCTL, sticks=Sticks(0.0, 0.0, 0.0, 0.5)), 12.0)
    assert np.linalg.norm(q.vel) < 0.05
    stop = q.pos.copy()
    fly(c, q, ControlInput(Mode.POSCTL, sticks=Sticks(0.0, 0.0, 0.0, 0.5)), 5.0)
    assert np.linalg.norm(q.pos - stop) < 0.05  # position hold engaged
    assert abs(q.pos[2] + 5.0) < 0.1  # altitude held throughout
    assert math.isfinite(outs[-1].pos_sp_ned[0])
