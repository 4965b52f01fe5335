"""The API types: names from API.md section 1, and the fast output constructor."""

import dataclasses
import math

import numpy as np
import pytest

from daemon.control import types as T


def test_api_names_exist():
    assert [m.name for m in T.Mode] == ["MANUAL", "ALTCTL", "POSCTL", "OFFBOARD", "AUTO"]
    s = T.VehicleState(0.0, np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]), 0.0, True)
    assert s.xy_reset_counter == 0 and s.z_reset_counter == 0
    o = T.OffboardSetpoint(np.zeros(3), np.full(3, math.nan), np.full(3, math.nan), math.nan, math.nan)
    assert o.idle is False
    T.ControlInput(T.Mode.AUTO, auto=T.Waypoints(((1.0, 2.0, -3.0, math.nan),), 2.0, 0.5))
    T.ControlInput(T.Mode.AUTO, auto=T.Follow(np.zeros(3), np.zeros(3), np.zeros(3)))
    names = [f.name for f in dataclasses.fields(T.ControlOutput)]
    for n in ("q_ned_frd", "roll_rad", "pitch_rad", "yaw_rad", "thrust", "thrust_ned", "acc_sp_ned", "vel_sp_ned",
              "pos_sp_ned", "term_p", "term_i", "term_d", "saturated_xy", "saturated_z", "hover_thrust",
              "input_valid", "failsafe_setpoint", "landed", "takeoff_state", "auto_done"):
        assert n in names


def test_make_output_is_a_frozen_control_output():
    names = [f.name for f in dataclasses.fields(T.ControlOutput)]
    vals = list(range(len(names)))
    a = T.make_output(*vals)
    b = T.ControlOutput(*vals)
    assert a == b and isinstance(a, T.ControlOutput)
    assert dataclasses.asdict(a) == dataclasses.asdict(b)
    assert dataclasses.replace(a, thrust=0.3).thrust == 0.3
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.thrust = 1.0  # type: ignore[misc]
    with pytest.raises(TypeError):
        T.make_output(1, 2)
