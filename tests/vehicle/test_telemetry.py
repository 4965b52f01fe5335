"""Pure helpers of the vehicle boundary."""

from __future__ import annotations

import math

import numpy as np
import pytest

from daemon.control.types import Mode
from daemon.vehicle import telemetry as tm
from daemon.vehicle.link import check_vehicle_params


def _odom(**kw):
    f = {"time_usec": 2_000_000, "child_frame_id": 1, "x": 1.0, "y": 2.0, "z": -3.0, "vx": 0.5, "vy": 0.0, "vz": 0.0,
         "q": [1.0, 0.0, 0.0, 0.0], "reset_counter": 3, "quality": 100}
    f.update(kw)
    return f


def test_decode_odometry_ned_and_body_velocity():
    o = tm.decode_odometry(_odom())
    assert o.t_s == 2.0 and o.reset_counter == 3 and o.quality == 100
    assert np.allclose(o.pos_ned, (1, 2, -3)) and np.allclose(o.vel_ned, (0.5, 0, 0))
    # body-frame velocity (child frame BODY_FRD) rotated by yaw 90 deg: forward = east
    c, s = math.cos(math.pi / 4), math.sin(math.pi / 4)
    o = tm.decode_odometry(_odom(child_frame_id=12, q=[c, 0.0, 0.0, s]))
    assert np.allclose(o.vel_ned, (0.0, 0.5, 0.0), atol=1e-9)


def test_decode_odometry_null_is_nan_and_bad_quaternion_dropped():
    o = tm.decode_odometry(_odom(x=None, q=[None, 0, 0, 0]))
    assert math.isnan(o.pos_ned[0]) and o.q_ned_frd is None


def test_latest_keeps_only_the_newest():
    slot: tm.Latest[int] = tm.Latest()
    assert slot.get() == (None, -math.inf)
    for i in range(150):
        slot.put(i, t_mono=float(i))
    assert slot.get() == (149, 149.0) and slot.count == 150 and slot.age(150.0) == 1.0


def test_tilt_and_yaw():
    assert tm.tilt_deg_of(np.array([1.0, 0, 0, 0])) == pytest.approx(0.0)
    a = math.radians(30)
    q = np.array([math.cos(a / 2), math.sin(a / 2), 0, 0])  # roll 30
    assert tm.tilt_deg_of(q) == pytest.approx(30.0)
    q = np.array([math.cos(a / 2), 0, 0, math.sin(a / 2)])  # yaw 30: no tilt
    assert tm.tilt_deg_of(q) == pytest.approx(0.0, abs=1e-9) and tm.yaw_of(q) == pytest.approx(a)


def _rc(ch, n=8, **kw):
    f = {"chancount": n, "rssi": 255}
    for i, v in enumerate(ch, 1):
        f[f"chan{i}_raw"] = v
    f.update(kw)
    return f


def test_sticks_from_rc_mapped_by_rc_map_params():
    rc = tm.rc_map_from_params({"RC_MAP_ROLL": 1, "RC_MAP_PITCH": 2, "RC_MAP_THROTTLE": 3, "RC_MAP_YAW": 4, "RC_MAP_FLTMODE": 5})
    assert rc.sticks_mapped and rc.mode_switch == 0  # PX4's mode switch is not ours
    s = tm.sticks_from_rc(_rc([2000, 1500, 1000, 1250]), rc)
    assert (s.roll, s.pitch, s.yaw, s.throttle) == (1.0, 0.0, -0.5, 0.0)
    s = tm.sticks_from_rc(_rc([1500, 1500, 2000, 1500]), rc)
    assert s.throttle == 1.0
    assert tm.sticks_from_rc(_rc([1500, 1500], n=2), rc) is None  # channel 3/4 missing
    assert tm.sticks_from_rc(_rc([1500] * 4), tm.RcMap()) is None  # unmapped


def test_mode_switch_from_config_channel():
    rc = tm.RcMap(mode_switch=6, switch_modes=(Mode.POSCTL, Mode.ALTCTL, Mode.MANUAL))
    assert tm.mode_from_rc(_rc([1500] * 5 + [1000]), rc) == Mode.POSCTL
    assert tm.mode_from_rc(_rc([1500] * 5 + [1500]), rc) == Mode.ALTCTL
    assert tm.mode_from_rc(_rc([1500] * 5 + [1900]), rc) == Mode.MANUAL
    assert tm.mode_from_rc(_rc([1500] * 5), tm.RcMap()) is None


def test_vehicle_param_warnings():
    w = dict(check_vehicle_params({"COM_OBL_RC_ACT": 0, "MPC_THR_HOVER": 0.7, "COM_OF_LOSS_T": 1.0, "COM_RC_OVERRIDE": 1}, 0.5))
    assert "px4_offboard_loss_action_not_hold" in w and w["px4_offboard_loss_action_not_hold"]["action"] == "Position"
    assert "profile_hover_thrust_far_from_vehicle" in w
    assert check_vehicle_params({"COM_OBL_RC_ACT": 5, "MPC_THR_HOVER": 0.5}, 0.5) == []


def test_unit_quaternion():
    assert np.allclose(tm.unit_quaternion([1.0, 0, 0, 0]), (1, 0, 0, 0))
    assert np.allclose(tm.unit_quaternion([1.02, 0, 0, 0]), (1, 0, 0, 0))  # renormalised
    assert tm.unit_quaternion([1.3, 0, 0, 0]) is None
    assert tm.unit_quaternion([math.nan, 0, 0, 1]) is None
    assert tm.unit_quaternion(None) is None and tm.unit_quaternion([1, 0, 0]) is None
