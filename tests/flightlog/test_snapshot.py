"""Controller snapshots: a restored controller continues exactly like the original; files
cannot make the reader instantiate anything outside daemon.control."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from daemon.control.controller import PositionController
from daemon.control.params import ControlParams
from daemon.control.types import ControlInput, Mode, OffboardSetpoint, Takeoff, VehicleState
from daemon.flightlog.snapshot import SnapshotError, decode, encode, restore, snapshot


def _state(i: int) -> VehicleState:
    return VehicleState(t_s=i * 0.02, pos_ned=np.array([0.01 * i, -0.02 * i, -min(3.0, 0.01 * i)]),
                        vel_ned=np.array([0.5, -1.0, -0.5 if i < 300 else 0.0]), q_ned_frd=np.array([1.0, 0.0, 0.0, 0.0]),
                        yaw_rad=0.1, armed=True)


def _inp(i: int) -> ControlInput:
    if i < 350:
        return ControlInput(Mode.AUTO, auto=Takeoff(3.0))
    return ControlInput(Mode.OFFBOARD, offboard=OffboardSetpoint(pos_ned=np.array([2.0, 1.0, -3.0]), yaw_rate_rad_s=0.2))


def test_a_restored_controller_continues_bit_for_bit():
    a = PositionController(ControlParams())
    for i in range(400):
        a.update(_state(i), _inp(i), 0.02)
    text = json.dumps(snapshot(a))  # as stored in a log
    b = PositionController(ControlParams(xy_p=3.0))  # whatever it was built with is replaced
    restore(b, text)
    for i in range(400, 600):
        oa, ob = a.update(_state(i), _inp(i), 0.02), b.update(_state(i), _inp(i), 0.02)
        for f in ("thrust", "roll_rad", "pitch_rad", "yaw_rad", "hover_thrust"):
            assert getattr(oa, f) == getattr(ob, f) or (math.isnan(getattr(oa, f)) and math.isnan(getattr(ob, f))), (i, f)
        np.testing.assert_array_equal(oa.term_i, ob.term_i)
    fresh = PositionController(ControlParams())
    o_fresh = fresh.update(_state(600), _inp(600), 0.02)
    assert o_fresh.takeoff_state != a.update(_state(600), _inp(600), 0.02).takeoff_state  # why snapshots exist


def test_roundtrip_of_supported_values():
    values = [None, True, 3, -2.5, math.inf, "x", (1.0, (2, 3)), [1, [2.0]], {"a": 1, 2: (3,)},
              np.array([[1.0, math.nan], [3.0, 4.0]]), np.float32(1.5), Mode.AUTO, frozenset({1, 2})]
    for v in values:
        back = decode(json.loads(json.dumps(encode(v))))
        if isinstance(v, np.ndarray):
            np.testing.assert_array_equal(back, v)
            assert back.dtype == v.dtype
        elif isinstance(v, float) and math.isnan(v):
            assert math.isnan(back)
        else:
            assert back == v and type(back) is type(v)


def test_classes_outside_daemon_control_are_refused():
    evil = {"class": "daemon.control.controller:PositionController",
            "state": {"d": [["_x", {"obj": "subprocess:Popen", "v": {}}]]}}
    with pytest.raises(SnapshotError, match="subprocess:Popen is not from daemon.control: refused"):
        restore(PositionController(ControlParams()), json.dumps(evil))
    with pytest.raises(SnapshotError, match="cannot snapshot"):
        encode(object())
    with pytest.raises(SnapshotError, match="is for"):
        restore(PositionController(ControlParams()), json.dumps({"class": "daemon.control.x:Y", "state": {"d": []}}))


def test_a_damaged_state_in_a_log_is_caught_when_reading(tmp_path):
    from daemon.flightlog.reader import FlightLogError, load_flight
    from daemon.flightlog.recorder import FlightRecorder

    rec = FlightRecorder(tmp_path)
    c = PositionController(ControlParams())
    for i in range(50):
        c.update(_state(i), _inp(i), 0.02)
    rec.start_flight(ControlParams(), controller=c)
    rec.record_tick(1.0, _state(50), _inp(50), 0.02, c.update(_state(50), _inp(50), 0.02))
    rec.end_flight()
    assert rec.close()
    (path,) = tmp_path.glob("*.ulg")
    assert load_flight(path).actions[0][0][0] == "state"
    data = path.read_bytes()
    i = data.index(b'"spoolup"') if b'"spoolup"' in data else data.index(b'"rampup"')
    path.write_bytes(data[:i + 1] + b"X" + data[i + 2:])  # one letter of a string in the state
    with pytest.raises(FlightLogError, match="offboardd_controller_state info: checksum mismatch"):
        load_flight(path)
