"""Fixtures for the flight-log tests (the scripted flight lives in flightlog_helpers)."""

from __future__ import annotations

from pathlib import Path

import pytest

from daemon.control.params import ControlParams
from daemon.flightlog.recorder import FlightRecorder
from .flightlog_helpers import ToyController, fly


@pytest.fixture
def flown_log(tmp_path: Path) -> Path:
    """A recorded scripted flight (ToyController, a gain change at tick 130)."""
    rec = FlightRecorder(tmp_path / "logs")
    fly(rec, ToyController, ControlParams(), changed=ControlParams(xy_vel_p_acc=2.5))
    assert rec.close()
    (path,) = sorted((tmp_path / "logs").glob("*.ulg"))
    return path
