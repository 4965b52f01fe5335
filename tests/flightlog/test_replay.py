"""Replay: the flown gains reproduce the flown output exactly; other gains show differences;
the check fails when something the law depends on is not replayed."""

from __future__ import annotations

import dataclasses
import struct
import threading

import numpy as np
import pytest

from daemon.control.params import ControlParams
from daemon.flightlog import schema
from daemon.flightlog.reader import load_flight
from daemon.flightlog.recorder import FlightRecorder
from daemon.flightlog.replay import replay, summary
from .flightlog_helpers import AT_REAL, ToyController, fly, script_real

N = 240
N_REAL = 800


def test_replay_with_flown_gains_is_identical(flown_log):
    result = replay(load_flight(flown_log), controller_factory=ToyController)
    assert result.n_compared == N and result.same_params
    assert result.identical, summary(result)
    assert all(d.max_abs == 0.0 for d in result.diffs)  # bit for bit, in fact
    assert "determinism check passed" in summary(result)


def _real_log(tmp_path):
    from daemon.control.controller import PositionController

    rec = FlightRecorder(tmp_path / "real")
    params = ControlParams()
    outs = fly(rec, PositionController, params, n=N_REAL, vehicle="attitude", script_fn=script_real, at=AT_REAL,
               changed=dataclasses.replace(params, xy_vel_p_acc=2.2, hover_thrust=0.45))
    assert rec.close()
    (path,) = (tmp_path / "real").glob("*.ulg")
    return path, outs


def test_real_position_controller_flight_replays_exactly(tmp_path):
    path, outs = _real_log(tmp_path)
    flight = load_flight(path)
    vs = flight.topic("vehicle_state")
    assert vs["pos_ned"][:, 2].min() < -1.0  # it really took off: a closed loop, not a flat line
    assert len({o.takeoff_state for o in outs}) >= 3
    result = replay(flight)  # the default: daemon.control.controller.PositionController
    assert result.n_compared == N_REAL
    assert result.identical, summary(result)


def test_replay_with_changed_gains_reports_differences(flown_log):
    flight = load_flight(flown_log)
    other = dataclasses.replace(ControlParams(), xy_p=1.6)
    result = replay(flight, other, controller_factory=ToyController)
    assert not result.same_params and not result.identical
    by_name = {d.name: d for d in result.diffs}
    assert by_name["vel_sp_ned"].n_differ > 0 and by_name["vel_sp_ned"].max_abs > 0.01
    assert by_name["hover_thrust"].n_differ == 0  # not affected by MPC_XY_P in the toy law
    assert ("MPC_XY_P", pytest.approx(0.95), pytest.approx(1.6)) == result.param_diffs[0]
    text = summary(result, "profile other")
    assert result.ignored_param_changes == 1 and "1 gain change(s) made in flight were not applied" in text
    assert "MPC_XY_P" in text and "vel_sp_ned" in text and "open loop" in text
    assert "unchanged: " in text and "hover_thrust" in text.split("unchanged: ")[1]


def test_replay_with_the_flown_gains_given_as_a_profile_is_a_determinism_check(flown_log):
    result = replay(load_flight(flown_log), ControlParams(), controller_factory=ToyController)
    assert result.same_params and result.identical


class NoSetParams(ToyController):
    def set_params(self, params):
        pass


class NoReset(ToyController):
    def reset(self):  # only the one in __init__
        if not hasattr(self, "integ"):
            super().reset()


@pytest.mark.parametrize("factory", [NoSetParams, NoReset], ids=["gain-change-ignored", "reset-ignored"])
def test_determinism_check_fails_when_the_replay_misses_something(flown_log, factory):
    result = replay(load_flight(flown_log), controller_factory=factory)
    assert not result.identical
    first = min(d.first_seq for d in result.diffs if d.first_seq is not None)
    assert first == (130 if factory is NoSetParams else 170)
    assert "determinism check FAILED" in summary(result)


def tamper_output(path, seq: int, field: str = "thrust", delta: float = 1e-3) -> None:
    """Change one logged output value in place (the file stays a valid ULog)."""
    before = float(load_flight(path).topic("control_output")[field][seq])
    data = bytearray(path.read_bytes())
    fmt = schema.CONTROL_OUTPUT
    msg_id = [f.name for f in schema.TOPICS].index(fmt.name)
    head = struct.pack("<HBH", 2 + fmt.size, ord("D"), msg_id)
    off = -1
    for _ in range(seq + 1):
        off = data.index(head, off + 1)
    flat = list(fmt.struct.unpack_from(data, off + 5))
    k = 0  # index of `field` in the flat tuple of packed values
    for f in fmt.fields:
        if f.name == field:
            break
        k += f.count
    flat[k] += delta
    fmt.struct.pack_into(data, off + 5, *flat)
    path.write_bytes(bytes(data))
    assert float(load_flight(path).topic("control_output")[field][seq]) == pytest.approx(before + delta)


def test_a_tampered_output_fails_the_check_at_that_tick(flown_log):
    tamper_output(flown_log, 77)
    result = replay(load_flight(flown_log), controller_factory=ToyController)
    d = {x.name: x for x in result.diffs}["thrust"]
    assert not result.identical and d.n_differ == 1 and d.first_seq == 77
    assert d.max_abs == pytest.approx(1e-3)
    assert all(x.n_differ == 0 for x in result.diffs if x.name != "thrust")
    assert np.isfinite(result.replayed["thrust"]).all()


class GatedFile:
    """A real file whose writes wait while the gate is closed (a disk that stalls for a while)."""

    def __init__(self, path) -> None:
        self.fh = open(path, "xb")
        self.gate = threading.Event()
        self.gate.set()

    def write(self, b):
        self.gate.wait()
        return self.fh.write(b)

    def flush(self):
        self.fh.flush()

    def close(self):
        self.fh.close()


def test_ticks_dropped_by_a_stalled_writer_leave_a_gap_that_replay_reports(tmp_path):
    from daemon.control.types import VehicleState

    from .flightlog_helpers import script

    files = []
    rec = FlightRecorder(tmp_path, queue_max=20, opener=lambda p: files.append(GatedFile(p)) or files[-1])
    ctrl = ToyController(ControlParams())
    rec.start_flight(ControlParams())
    for i in range(240):
        if i == 60:
            assert rec.wait_idle(10.0)
            files[0].gate.clear()  # the disk stalls: the queue fills, ticks are dropped
        if i == 160:
            files[0].gate.set()
        if (i < 60 or i >= 160) and i % 10 == 0:
            assert rec.wait_idle(10.0)  # a test loop outruns any writer: pace it where the disk is fine
        s = VehicleState(t_s=i * 0.02, pos_ned=np.array([0.01 * i, 0.0, -1.0]), vel_ned=np.array([0.5, 0.0, 0.0]),
                         q_ned_frd=np.array([1.0, 0.0, 0.0, 0.0]), yaw_rad=0.0, armed=True)
        inp = script(i, i * 0.02)
        rec.record_tick(i * 0.02, s, inp, 0.02, ctrl.update(s, inp, 0.02))
    rec.end_flight()
    assert rec.close()
    dropped = rec.status().dropped
    assert dropped > 0
    (path,) = tmp_path.glob("*.ulg")
    result = replay(load_flight(path), controller_factory=ToyController)
    assert result.missing_ticks == dropped and result.n_ticks == 240 - dropped
    assert result.first_gap_seq is not None and 60 <= result.first_gap_seq < 160
    assert result.identical  # up to the gap; after it the toy's integrator has missed updates
    assert any(d.first_seq is not None and d.first_seq >= result.first_gap_seq for d in result.diffs)
    assert f"{dropped} ticks missing from the log" in summary(result)


AT_LATE = {"estimator_reset": 560, "gains": 620, "failsafe": 700, "controller_reset": 10_000, "poke": 650}


def _restart_in_air(c) -> None:
    """What the service does to restart the law in the air (app._restart_controller)."""
    c._pc.reset_integral()
    c._mode = None
    c._vel_prev = None


@pytest.mark.parametrize("give_controller", [True, False], ids=["state-stored", "no-state"])
def test_a_flight_engaged_in_the_air_replays_exactly_only_with_the_controller_state(tmp_path, give_controller):
    from daemon.control.controller import PositionController

    rec = FlightRecorder(tmp_path)
    params = ControlParams()
    fly(rec, PositionController, params, n=N_REAL, vehicle="attitude", script_fn=script_real, at=AT_LATE,
        changed=dataclasses.replace(params, xy_vel_p_acc=2.2), engage_at=500, give_controller=give_controller,
        poke=_restart_in_air)
    assert rec.close()
    (path,) = tmp_path.glob("*.ulg")
    flight = load_flight(path)
    assert flight.n_ticks == N_REAL - 500
    result = replay(flight)
    if give_controller:
        assert [k for k, _ in flight.actions[0]] == ["state"]
        assert [k for k, _ in flight.actions[650 - 500]] == ["state"]
        assert result.identical, summary(result)
    else:  # a fresh controller would spool up on the ground: nothing like what was flown
        assert not result.identical


def test_an_unreported_change_to_the_controller_fails_the_check(tmp_path):
    from daemon.control.controller import PositionController

    rec = FlightRecorder(tmp_path)
    fly(rec, PositionController, ControlParams(), n=N_REAL, vehicle="attitude", script_fn=script_real,
        at=AT_LATE, engage_at=500, give_controller=True, poke=_restart_in_air, log_poke=False)
    assert rec.close()
    (path,) = tmp_path.glob("*.ulg")
    result = replay(load_flight(path))
    assert not result.identical
    assert min(d.first_seq for d in result.diffs if d.first_seq is not None) == 650 - 500


def test_replay_with_other_gains_starts_from_the_flown_state(tmp_path):
    from daemon.control.controller import PositionController

    rec = FlightRecorder(tmp_path)
    fly(rec, PositionController, ControlParams(), n=N_REAL, vehicle="attitude", script_fn=script_real,
        at=AT_LATE, engage_at=500, give_controller=True)
    assert rec.close()
    (path,) = tmp_path.glob("*.ulg")
    result = replay(load_flight(path), dataclasses.replace(ControlParams(), xy_p=1.5))
    by = {d.name: d for d in result.diffs}
    assert by["vel_sp_ned"].n_differ > 0
    assert by["takeoff_state"].n_differ == 0  # still flying: the replay did not restart the takeoff


def test_a_log_from_another_law_version_says_so(flown_log, tmp_path):
    flight = load_flight(flown_log)
    assert flight.info["control_law_sha256"] == schema.law_fingerprint()
    assert replay(flight, controller_factory=ToyController).same_law is True
    flight.ulog.info["control_law_sha256"] = "0" * 64  # as if flown before the law was changed
    tamper_output(flown_log, 5)
    flight2 = load_flight(flown_log)
    flight2.ulog.info["control_law_sha256"] = "0" * 64
    result = replay(flight2, controller_factory=ToyController)
    assert result.same_law is False and not result.identical
    assert "another version of the control law" in summary(result)
