"""The tick's fast paths decide what the plain versions decided: the supervisor's replace and
Observation builder against dataclasses.replace / Observation(...), make_vehicle_state against
VehicleState(...), and App._control_input's cache (the same input while the source and mode
stay, a new one as soon as either changes; a followed target still extrapolated every tick)."""

from __future__ import annotations

import dataclasses
import math
import random

import numpy as np
import pytest

from daemon.config import loads
from daemon.control.types import ControlInput, Follow, Mode, OffboardSetpoint, Takeoff, VehicleState, make_vehicle_state
from daemon.service import supervisor as S
from daemon.service.app import App, Source


def test_sv_replace_is_dataclasses_replace():
    r = random.Random(1)
    sv = S.Supervisor(limits=S.Limits(tilt_max_deg=30.0))
    values = {"state": list(S.State), "mode": [None, *Mode], "since_s": [0.0, 1.5, math.inf], "armed": [True, False],
              "flight_mode": ["OFFBOARD", "HOLD"], "tracking_bad_since_s": [None, 3.0], "rc_mode": [None, Mode.POSCTL],
              "obs": [None, S.Observation(armed=True)], "offboard_acked_s": [None, 2.0]}
    for _ in range(500):
        ch = {k: r.choice(v) for k, v in values.items() if r.random() < 0.4}
        a, b = S._sv_replace(sv, **ch), dataclasses.replace(sv, **ch)
        assert a == b and vars(a) == vars(b) and type(a) is S.Supervisor
        assert a.commanding == b.commanding and a.as_dict() == b.as_dict()
        sv = a
    with pytest.raises(TypeError, match="no field"):
        S._sv_replace(sv, stat=S.State.ENGAGED)
    with pytest.raises(dataclasses.FrozenInstanceError):
        sv.armed = True  # type: ignore[misc]


def test_make_observation_is_the_dataclass():
    kw = dict(connected=True, armed=True, flight_mode="OFFBOARD", pos_ned=(1.0, 2.0, -3.0), pos_valid=True, tilt_deg=4.0,
              arm_problems=("x",), rc_mode=Mode.POSCTL, battery_pct=math.nan)
    a, b = S.make_observation(**kw), S.Observation(**kw)
    assert vars(a) == {k: v for k, v in vars(b).items()} and type(a) is S.Observation
    assert vars(S.make_observation()) == vars(S.Observation())  # the defaults
    with pytest.raises(TypeError, match="no field"):
        S.make_observation(pos_vaild=True)
    # the failsafe checks see the same observation
    sv = dataclasses.replace(S.Supervisor(limits=S.Limits(tilt_max_deg=3.0)), state=S.State.ENGAGED, mode=Mode.OFFBOARD)
    assert S.check_failsafes(sv, a, 1.0)[0] == S.check_failsafes(sv, b, 1.0)[0]


def test_make_vehicle_state_is_the_dataclass():
    pos, vel, q = np.array([1.0, 2.0, 3.0]), np.array([0.1, 0.2, 0.3]), np.array([1.0, 0.0, 0.0, 0.0])
    a = make_vehicle_state(1.5, pos, vel, q, 0.2, True, 3, 4)
    b = VehicleState(t_s=1.5, pos_ned=pos, vel_ned=vel, q_ned_frd=q, yaw_rad=0.2, armed=True, xy_reset_counter=3, z_reset_counter=4)
    assert type(a) is VehicleState and vars(a).keys() == vars(b).keys()
    for k in vars(b):
        x, y = getattr(a, k), getattr(b, k)
        assert (np.array_equal(x, y, equal_nan=True) if isinstance(y, np.ndarray) else x == y), k
    assert not a.acc_ned.flags.writeable  # the shared NaN acceleration cannot be written through
    acc = np.array([0.0, 0.0, 1.0])
    assert make_vehicle_state(1.5, pos, vel, q, 0.2, True, acc_ned=acc).acc_ned is acc


def _app(tmp_path) -> App:
    return App(loads("", "t.yaml"), None, socket_path=str(tmp_path / "s.sock"), env={})


def _state() -> VehicleState:
    return VehicleState(t_s=1.0, pos_ned=np.array([1.0, 2.0, -3.0]), vel_ned=np.zeros(3), q_ned_frd=np.array([1.0, 0.0, 0.0, 0.0]),
                        yaw_rad=0.0, armed=True)


def test_control_input_is_kept_while_source_and_mode_stay(tmp_path):
    app = _app(tmp_path)
    st = _state()
    app.sv = dataclasses.replace(app.sv, mode=Mode.OFFBOARD)
    app.source = Source("goto", offboard=OffboardSetpoint(pos_ned=np.array([5.0, 0.0, -3.0])))
    a = app._control_input(1.0, st)
    assert a == app._control_input(1.1, st) and app._control_input(1.2, st) is a
    # a new source (replaced, as every command does): a new input with the new setpoint
    app.source = Source("goto", offboard=OffboardSetpoint(pos_ned=np.array([6.0, 0.0, -3.0])))
    b = app._control_input(1.3, st)
    assert b is not a and b.offboard is app.source.offboard
    # a new mode with the same source object: the mode's input
    src = Source("takeoff", offboard=OffboardSetpoint(pos_ned=np.array([6.0, 0.0, -3.0])), auto=Takeoff(2.0))
    app.source = src
    app._control_input(1.4, st)
    app.sv = dataclasses.replace(app.sv, mode=Mode.AUTO)
    c = app._control_input(1.5, st)
    assert c.mode is Mode.AUTO and c.auto is src.auto and app._control_input(1.6, st) is c


def test_control_input_of_a_hold_source_without_a_position_is_replaced_once(tmp_path):
    app = _app(tmp_path)
    st = _state()
    app.sv = dataclasses.replace(app.sv, mode=Mode.OFFBOARD)
    bad = Source("hold", offboard=OffboardSetpoint(pos_ned=np.full(3, np.nan)))
    app.source = bad
    a = app._control_input(1.0, st)
    assert app.source is not bad and np.array_equal(a.offboard.pos_ned, st.pos_ned)  # hold where the vehicle is
    assert app._control_input(1.1, st) is a


def test_followed_target_is_extrapolated_on_every_tick(tmp_path):
    app = _app(tmp_path)
    st = _state()
    app.sv = dataclasses.replace(app.sv, mode=Mode.AUTO)
    task = Follow(target_pos_ned=np.array([0.0, 0.0, -3.0]), target_vel_ned=np.array([1.0, 0.0, 0.0]))
    app.source = Source("follow", auto=task, follow_t_mono=10.0)
    a, b = app._control_input(10.2, st), app._control_input(10.5, st)
    assert isinstance(a, ControlInput) and a.auto.target_pos_ned[0] == pytest.approx(0.2) and b.auto.target_pos_ned[0] == pytest.approx(0.5)
