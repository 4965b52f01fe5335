"""FlightRecorder: what it writes (read back by pyulog and by our reader), that it never
blocks the control loop, that a failing disk is reported once, rotation by count and size."""

from __future__ import annotations

import errno
import threading
from pathlib import Path

import numpy as np
import pytest
import pyulog  # test extra ('.[test]'): missing it fails the suite

from daemon.control.params import ControlParams, to_px4
from daemon.flightlog.reader import load_flight
from daemon.flightlog.recorder import FlightRecorder, TickTiming

from .flightlog_helpers import ToyController, VehicleState, fly, script


N = 240  # ticks flown by conftest.fly


class FakeLog:
    """Collects structlog-style calls: log.error("event", **fields)."""

    def __init__(self) -> None:
        self.events: list[tuple[str, str, dict]] = []

    def __getattr__(self, level):
        return lambda event, **kw: self.events.append((level, event, kw))

    def named(self, event: str) -> list[dict]:
        return [kw for _, e, kw in self.events if e == event]


def test_pyulog_reads_the_flight_with_expected_topics_and_counts(flown_log):
    u = pyulog.ULog(str(flown_log))
    assert not u.file_corruption
    counts = {d.name: len(d.data["timestamp"]) for d in u.data_list}
    assert counts == {"vehicle_state": N, "control_input": N, "control_output": N, "loop_timing": N,
                      "auto_waypoint": 3, "control_reset": 1}
    vs = u.get_dataset("vehicle_state").data
    assert np.all(np.diff(vs["timestamp"]) == 20_000)  # tick times, us
    assert list(vs["seq"][:3]) == [0, 1, 2]
    assert vs["xy_reset_counter"][99] == 0 and vs["xy_reset_counter"][100] == 1
    assert vs["armed"][4] == 0 and vs["armed"][5] == 1
    assert vs["pos_arrival_s"][0] == pytest.approx(1000.0 - 0.003)
    co = u.get_dataset("control_output").data
    for key in ("thrust", "hover_thrust", "term_p[0]", "term_i[2]", "term_d[1]", "saturated_xy", "pos_sp_ned[2]"):
        assert key in co
    lt = u.get_dataset("loop_timing").data
    assert lt["jitter_s"][1] == pytest.approx(0.001) and lt["state_age_s"][0] == pytest.approx(0.004)
    # gains: PX4 names as ULog parameters, the change in flight as a changed parameter
    assert u.initial_parameters["MPC_XY_VEL_P_ACC"] == pytest.approx(1.8, abs=1e-6)
    assert set(u.initial_parameters) == set(to_px4(ControlParams()))
    changed = {name: v for _, name, v in u.changed_parameters}
    assert changed["MPC_XY_VEL_P_ACC"] == pytest.approx(2.5)
    texts = [(m.log_level_str(), m.message) for m in u.logged_messages]
    assert ("WARNING", "failsafe reason=position_stale age_s=0.41") in texts
    assert ("INFO", "supervisor state=hold prev=engaged reason=position_stale") in texts
    assert ("INFO", "vehicle_mode mode=HOLD prev=OFFBOARD") in texts
    assert u.msg_info_dict["sys_name"] == "offboardd"
    assert u.msg_info_dict["profile"] == "test"


def test_our_reader_agrees_with_pyulog(flown_log):
    u = pyulog.ULog(str(flown_log))
    flight = load_flight(flown_log)
    for ds in u.data_list:
        topic = flight.topic(ds.name)
        for key, column in ds.data.items():
            name, _, idx = key.partition("[")
            got = topic[name] if not idx else topic[name][:, int(idx[:-1])]
            np.testing.assert_array_equal(np.asarray(got, dtype=column.dtype), column, err_msg=f"{ds.name}.{key}")
    assert flight.params == ControlParams()
    assert flight.param_changes == {130: ControlParams(xy_vel_p_acc=2.5)}
    assert flight.resets == {170}
    assert [e.kind for e in flight.events if e.level == 4] == ["failsafe"]
    assert flight.events[[e.kind for e in flight.events].index("failsafe")].fields == {
        "reason": "position_stale", "age_s": "0.41"}


def test_ticks_rebuild_the_inputs_exactly(tmp_path):
    rec = FlightRecorder(tmp_path)
    fly(rec, ToyController, ControlParams(), n=220)
    rec.close()
    (path,) = tmp_path.glob("*.ulg")
    ticks = list(load_flight(path).ticks())
    assert len(ticks) == 220
    for i, tick in enumerate(ticks):
        want = script(i, 1000.0 + i * 0.02)
        got = tick.inputs
        assert got.mode is want.mode
        for slot in ("sticks", "offboard", "auto"):
            a, b = getattr(got, slot), getattr(want, slot)
            assert (a is None) == (b is None), (i, slot)
            if a is not None:
                assert type(a) is type(b)
                for k, v in vars(b).items():
                    np.testing.assert_array_equal(np.asarray(getattr(a, k), dtype=float), np.asarray(v, dtype=float),
                                                  err_msg=f"{i} {slot}.{k}")
    # one object per task: the takeoff task is the same object on every tick it was given
    assert ticks[0].inputs.auto is ticks[39].inputs.auto
    assert ticks[120].inputs.auto is ticks[159].inputs.auto
    assert ticks[160].inputs.auto is not ticks[161].inputs.auto  # Follow was a new object each tick


class StalledFile:
    """A file whose write blocks until released: a hung disk / NFS mount."""

    def __init__(self) -> None:
        self.release = threading.Event()
        self.entered = threading.Event()
        self.data = bytearray()

    def write(self, b):
        self.entered.set()
        self.release.wait()
        self.data += b
        return len(b)

    def flush(self):
        pass

    def close(self):
        pass


def _tick(rec, i, params=ControlParams(), ctrl=None):
    state = VehicleState(t_s=i * 0.02, pos_ned=np.zeros(3), vel_ned=np.zeros(3),
                         q_ned_frd=np.array([1.0, 0, 0, 0]), yaw_rad=0.0, armed=True)
    inp = script(i % 200, i * 0.02)
    ctrl = ctrl or ToyController(params)
    rec.record_tick(i * 0.02, state, inp, 0.02, ctrl.update(state, inp, 0.02), TickTiming())


def test_record_tick_never_blocks_on_a_stalled_disk(tmp_path):
    stalled = StalledFile()
    log = FakeLog()
    rec = FlightRecorder(tmp_path, opener=lambda p: stalled, queue_max=50, log=log)
    rec.start_flight(ControlParams())
    assert stalled.entered.wait(10.0)  # the writer thread is now stuck inside write()
    ctrl = ToyController(ControlParams())
    for i in range(500):  # would hang here (test timeout) if record_tick waited for the disk
        _tick(rec, i, ctrl=ctrl)
    assert rec.status().dropped == 500 - 50  # the queue bound held; the rest were counted, not waited for
    assert len(log.named("flight_log_overrun")) == 1  # reported once
    for i in range(500):  # events have a looser bound (2 x queue_max), but a bound
        rec.event("supervisor", i * 0.02, state="engaged")
    assert rec.status().queued == 100 and rec.status().dropped == 450 + 450
    stalled.release.set()
    assert rec.wait_idle(10.0)
    rec.end_flight()
    assert rec.close(10.0)


class FullDisk:
    def __init__(self, fail_after: int) -> None:
        self.left = fail_after
        self.writes = 0

    def write(self, b):
        self.writes += 1
        if self.writes > self.left:
            raise OSError(errno.ENOSPC, "No space left on device")
        return len(b)

    def flush(self):
        pass

    def close(self):
        pass


def test_a_full_disk_is_reported_once_and_logging_stops(tmp_path):
    log = FakeLog()
    files = []
    rec = FlightRecorder(tmp_path, opener=lambda p: files.append(FullDisk(5)) or files[-1], log=log)
    rec.start_flight(ControlParams())
    ctrl = ToyController(ControlParams())
    for i in range(100):
        _tick(rec, i, ctrl=ctrl)
    assert rec.wait_idle(10.0)
    for i in range(100, 200):  # after the failure: still returns, nothing more is written
        _tick(rec, i, ctrl=ctrl)
    assert rec.wait_idle(10.0)
    failed = log.named("flight_log_failed")
    assert len(failed) == 1 and "No space left" in failed[0]["error"] and failed[0]["during"] == "write"
    assert rec.status().failed
    assert files[0].writes == 6  # header + 4 ticks ok, the 6th write failed, none after
    assert rec.status().dropped >= 100
    # the next flight tries again (a rotation may have freed space) and reports again if it fails
    rec.end_flight()
    rec.start_flight(ControlParams())
    _tick(rec, 0)
    assert rec.wait_idle(10.0)
    assert len(files) == 2 and not rec.status().failed
    assert rec.close()


def test_an_unwritable_directory_is_reported_once(tmp_path):
    log = FakeLog()
    blocker = tmp_path / "file"
    blocker.write_text("x")
    rec = FlightRecorder(blocker / "logs", log=log)  # a path under a regular file: mkdir fails
    rec.start_flight(ControlParams())
    for i in range(20):
        _tick(rec, i)
    assert rec.wait_idle(10.0)
    assert len(log.named("flight_log_failed")) == 1 and log.named("flight_log_failed")[0]["during"] == "open"
    assert rec.close()


def test_a_bad_record_is_reported_once_and_does_not_raise(tmp_path):
    log = FakeLog()
    rec = FlightRecorder(tmp_path, log=log)
    rec.start_flight(ControlParams())
    bad = VehicleState(t_s=0.0, pos_ned=np.zeros(2), vel_ned=np.zeros(3), q_ned_frd=np.zeros(4), yaw_rad=0.0, armed=True)
    for i in range(5):
        rec.record_tick(i * 0.02, bad, None, 0.02, None)
    assert len(log.named("flight_log_bad_record")) == 1
    assert rec.status().dropped == 5
    assert rec.close()


def _fake_logs(d: Path, n: int, size: int) -> list[Path]:
    d.mkdir(parents=True, exist_ok=True)
    paths = [d / f"offboardd-20260101-0000{i:02d}-001.ulg" for i in range(n)]
    for p in paths:
        p.write_bytes(b"\0" * size)
    return paths


def test_rotation_by_count_keeps_the_newest_and_leaves_other_files(tmp_path):
    old = _fake_logs(tmp_path, 5, 100)
    other = tmp_path / "notes.txt"
    other.write_text("not a log")
    rec = FlightRecorder(tmp_path, max_files=3)
    fly(rec, ToyController, ControlParams(), n=20)
    rec.close()
    left = sorted(p.name for p in tmp_path.glob("offboardd-*.ulg"))
    assert len(left) == 3
    assert left[:2] == [old[3].name, old[4].name]  # the two newest old ones survive
    assert other.exists()


def test_rotation_by_total_size_deletes_oldest_while_the_file_grows(tmp_path):
    old = _fake_logs(tmp_path, 4, 100_000)
    rec = FlightRecorder(tmp_path, max_total_bytes=450_000)
    # opening: 4 x 100 kB fit; the flight's file (~200 kB) pushes out the oldest ones
    fly(rec, ToyController, ControlParams(), n=250)
    rec.close()
    remaining = [p for p in old if p.exists()]
    total = sum(p.stat().st_size for p in tmp_path.glob("offboardd-*.ulg"))
    assert len(remaining) < 4 and remaining == old[len(old) - len(remaining):]  # oldest went first
    assert total <= 450_000 + 450_000 // 16  # checked every max_total_bytes / 16 of growth


def test_a_file_larger_than_the_total_stops_with_a_warning(tmp_path):
    log = FakeLog()
    rec = FlightRecorder(tmp_path, max_total_bytes=40_000, log=log)
    fly(rec, ToyController, ControlParams(), n=200)
    rec.close()
    assert len(log.named("flight_log_size_limit")) == 1
    (path,) = tmp_path.glob("*.ulg")
    flight = load_flight(path)  # what was written is a valid log (cut at a message boundary)
    assert 0 < flight.n_ticks < 200


def test_standby_ticks_go_to_a_standby_file(tmp_path):
    rec = FlightRecorder(tmp_path, log_standby=True)
    for i in range(10):
        _tick(rec, i)
    fly(rec, ToyController, ControlParams(), n=10)
    for i in range(5):
        _tick(rec, 100 + i)
    rec.close()
    names = sorted(p.name for p in tmp_path.glob("*.ulg"))
    assert len(names) == 3 and names[0].endswith("-standby.ulg") and names[2].endswith("-standby.ulg")
    kinds = [load_flight(tmp_path / n).info["log_kind"] for n in names]
    assert kinds == ["standby", "flight", "standby"]
    assert [load_flight(tmp_path / n).n_ticks for n in names] == [10, 10, 5]


def test_without_standby_logging_ticks_outside_a_flight_are_not_written(tmp_path):
    rec = FlightRecorder(tmp_path)
    for i in range(10):
        _tick(rec, i)
    rec.close()
    assert list(tmp_path.glob("*.ulg")) == []


def test_input_components_are_numbered_by_object_and_value():
    from daemon.control.types import ControlInput, Mode, OffboardSetpoint, Takeoff
    from daemon.flightlog.schema import CONTROL_INPUT, InputEncoder

    enc = InputEncoder()

    def seqs(inp):
        row, _ = enc.encode(0, 0, 0.02, inp)
        idx, out = 0, {}  # the row is flat (arrays expanded): find the fields by counting
        for f in CONTROL_INPUT.fields:
            out[f.name] = row[idx]
            idx += f.count
        return out["auto_seq"], out["offboard_seq"]

    t1 = Takeoff(3.0)
    a1, _ = seqs(ControlInput(Mode.AUTO, auto=t1))
    assert seqs(ControlInput(Mode.AUTO, auto=t1))[0] == a1  # same object: same task
    a2, _ = seqs(ControlInput(Mode.AUTO, auto=Takeoff(3.0)))
    assert a2 != a1  # a new (equal) object: a new task, as the service gave it
    sp = OffboardSetpoint(pos_ned=np.array([1.0, 2.0, -3.0]))
    _, o1 = seqs(ControlInput(Mode.OFFBOARD, offboard=sp))
    assert seqs(ControlInput(Mode.OFFBOARD, offboard=sp))[1] == o1
    sp.pos_ned[0] = 5.0  # mutated in place: its values changed, so it is a new setpoint
    assert seqs(ControlInput(Mode.OFFBOARD, offboard=sp))[1] != o1
    assert seqs(ControlInput(Mode.MANUAL)) == (0, 0)  # None = 0


def test_metadata_of_any_shape_is_logged_as_info(tmp_path):
    rec = FlightRecorder(tmp_path)
    rec.start_flight(ControlParams(), {"vehicle uuid": "abc-1", "boot_us": 2**40, "rate_hz": 50.0, "armed": True,
                                       "9lives": 9})
    _tick(rec, 0)
    rec.end_flight()
    assert rec.close()
    (path,) = tmp_path.glob("*.ulg")
    u = pyulog.ULog(str(path))
    info = u.msg_info_dict
    assert info["vehicle_uuid"] == "abc-1" and info["boot_us"] == 2**40 and info["rate_hz"] == 50.0
    assert info["armed"] == "True" and info["_9lives"] == 9
    assert load_flight(path).info["boot_us"] == 2**40


def test_a_taken_file_name_is_not_overwritten(tmp_path, monkeypatch):
    import daemon.flightlog.recorder as recorder_mod

    class Frozen(recorder_mod._dt.datetime):
        @classmethod
        def now(cls, tz=None):
            return recorder_mod._dt.datetime(2026, 1, 2, 3, 4, 5, tzinfo=tz)

    monkeypatch.setattr(recorder_mod._dt, "datetime", Frozen)
    taken = tmp_path / "offboardd-20260102-030405-001.ulg"
    taken.write_bytes(b"an earlier run's log")
    rec = FlightRecorder(tmp_path)  # a restart within the same second: the counter starts at 001 again
    fly(rec, ToyController, ControlParams(), n=5)
    rec.close()
    assert taken.read_bytes() == b"an earlier run's log"
    assert load_flight(tmp_path / "offboardd-20260102-030405-002.ulg").n_ticks == 5


def test_from_log_config(tmp_path):
    import dataclasses as dc

    from daemon.config import load_config
    from daemon.flightlog.recorder import from_log_config

    cfg = load_config(None)
    assert from_log_config(cfg.log) is None  # no directory configured: no flight logs
    rec = from_log_config(dc.replace(cfg.log, flight_log_dir=str(tmp_path), flight_log_keep=0))
    try:
        assert rec is not None and rec.directory == tmp_path and rec.max_files > 10**9 and not rec.log_standby
    finally:
        rec.close()


def test_an_event_may_carry_fields_named_kind_and_t_mono_s(tmp_path):
    """The supervisor's fallback_confirmed / fallback_refused / fallback_unconfirmed carry a
    field ``kind`` (hold or land): recording one must neither raise (it once did, in the control
    tick: tick_failed, and the tick's remaining actions lost) nor lose the field."""
    rec = FlightRecorder(tmp_path)
    fly(rec, ToyController, ControlParams(), n=20, at={"poke": 10}, log_poke=False,
        poke=lambda ctrl: rec.event("fallback_confirmed", 1000.2, kind="hold", t_mono_s="x", flight_mode="AUTO_LOITER"))
    assert rec.close()
    (path,) = sorted(tmp_path.glob("offboardd-*.ulg"))
    evs = [e for e in load_flight(path).events if e.kind == "fallback_confirmed"]
    assert len(evs) == 1
    assert evs[0].fields == {"kind": "hold", "t_mono_s": "x", "flight_mode": "AUTO_LOITER"}
