"""Whatever happens to a log file, reading it gives the data or a FlightLogError naming the
file: never another exception (struct.error, IndexError, UnicodeDecodeError, ...)."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from daemon.control.params import ControlParams
from daemon.flightlog.reader import FlightLogError, load_flight
from daemon.flightlog.recorder import FlightRecorder
from daemon.flightlog.replay import replay
from daemon.control.controller import PositionController

from .flightlog_helpers import fly


@pytest.fixture(scope="module")
def good_log(tmp_path_factory) -> bytes:
    d = tmp_path_factory.mktemp("good")
    rec = FlightRecorder(d)
    # the real law, with a stored controller state at the start and mid-file (a damaged state
    # must be caught when reading, not crash the law later)
    fly(rec, PositionController, ControlParams(), n=60, changed=ControlParams(xy_p=1.2), give_controller=True,
        at={"estimator_reset": 10, "gains": 20, "failsafe": 30, "controller_reset": 40, "poke": 50},
        poke=lambda c: None)
    assert rec.close()
    (path,) = d.glob("*.ulg")
    return path.read_bytes()


def _check(path, data: bytes) -> None:
    path.write_bytes(data)
    for allow in (False, True):
        try:
            flight = load_flight(path, allow_truncated=allow)
            replay(flight)
        except FlightLogError as exc:
            assert str(exc).startswith(str(path))
        except ValueError as exc:  # replay of a log whose gains info was damaged away
            assert str(path) in str(exc)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(flips=st.lists(st.tuples(st.floats(0, 1, exclude_max=True), st.integers(0, 255)), min_size=1, max_size=4))
def test_flipped_bytes(good_log, tmp_path, flips):
    data = bytearray(good_log)
    for where, value in flips:
        data[int(where * len(data))] = value
    _check(tmp_path / "flipped.ulg", bytes(data))


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cut=st.floats(0, 1))
def test_truncated_anywhere(good_log, tmp_path, cut):
    _check(tmp_path / "cut.ulg", good_log[: int(cut * len(good_log))])
